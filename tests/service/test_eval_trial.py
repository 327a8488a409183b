"""Seeded grasp trials in the lock-step simulator (`service.eval.trial`): a regression guard
of each kind of the evaluation (not the benchmark: `graspd bench grasp` is), and the judge on
outcomes staged in the physics (the object dropped, the hand on the table, the object slid
3 cm in the hand), checked against the simulator's own record of where things ended."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from config import load_settings
from config.o7 import ACTUATED_JOINTS
from service.eval.judge import tilt_deg
from service.eval.matrix import cells
from service.eval.trial import TrialSpec, build_trial_world, run_trial

SETTINGS = load_settings(env={})
LIFT = SETTINGS.eval.lift_m


def _rose_m(result) -> float:
    """How far the target's frame rose above where it stood (the world's table top is z = 0;
    catalogue objects stand with their frame at half their height)."""
    return float(result.final_world_T_obj[2][3])


def _assert_held(result, standing_z: float, tipped: bool = False) -> None:
    """`tipped`: the object is known to tip in the grip, and then its centre may end higher
    than the lift alone would put it; only the bound from below holds."""
    assert result.success, (result.failure, result.detail, result.events)
    # Independent of the judge: the simulator says the object is up in the air by the lift.
    rose = _rose_m(result) - standing_z
    assert rose >= LIFT - SETTINGS.eval.slip_bound_m, rose
    if not tipped:
        assert rose <= LIFT + SETTINGS.eval.slip_bound_m, rose
    assert result.slip_mm is not None and result.slip_mm < 20.0
    assert result.timings_ms["first_frame_to_first_command"] > 0
    assert result.knocked_over is None


# It is held now, tipped in the grip: 42 deg with point contacts, its frame 116.5 mm up after
# the 100 mm lift; with the soft pads (`sim.finger_spinning_friction_m`) 52 deg and 124 mm,
# having shifted 19 mm in the hand during the lift.
HANGING_BLOCK = TrialSpec(
    "block", "front", seed=15, offset_range_m=0.01, yaw_range_deg=15.0, shake=False
)


@pytest.mark.parametrize(
    "spec, standing_z",
    [
        # Table 1: the paper's cylinder (12 cm tall) from the front camera, wrist fixed.
        (TrialSpec("cylinder", "front", seed=0, offset_range_m=0.01, yaw_range_deg=15.0), 0.06),
        # Table 2's protocol: the fixed camera, an offset of up to 0.12 m, wrist planned, noise.
        (
            TrialSpec(
                "cylinder",
                "fixed",
                seed=1,
                offset_range_m=0.12,
                noise="realsense",
                wrist="planned",
                shake=False,
            ),
            0.06,
        ),
        # Table 1's block from the front: the committed run's trial #15 was not lifted (its
        # thumb below the fingers: the block tipped out of the grip, `hanging_first`).
        (HANGING_BLOCK, 0.055),
        # The paper's lift protocol: 0.5 kg.
        (TrialSpec("cylinder", "front", seed=2, mass_kg=0.5, shake=False), 0.06),
        # Clutter: two more objects around the block (11 cm tall). Seed 1: seed 0's grasp
        # was marginal (contacts 37 mm off the contact centroid), and one plan, to the
        # millimetre, lifted it with 0.2 or 7.7 mm of shift as RANSAC's run-to-run
        # differences moved perception by a hair; with 7.7 mm the block tipped 41 deg and
        # its frame rose 23.5 mm against the lift's 10 cm +/- 2. Seed 3 (the test's seed until
        # the clutter was set down clear of the hand) now tips in the grip the same way: its
        # frame rose 123 mm.
        (
            TrialSpec(
                "block",
                "front",
                seed=1,
                offset_range_m=0.01,
                yaw_range_deg=15.0,
                noise="realsense",
                clutter=2,
                shake=False,
            ),
            0.055,
        ),
    ],
    ids=[
        "table1-cylinder-front",
        "table2-fixed-offset",
        "table1-block-front-hangs",
        "heavy-0.5kg",
        "clutter-block",
    ],
)
def test_seeded_trials_of_each_kind_succeed(spec: TrialSpec, standing_z: float) -> None:
    result, _ = run_trial(SETTINGS, spec)
    _assert_held(result, standing_z, tipped=spec == HANGING_BLOCK)
    if spec.shake:
        assert result.grade == "shaken"
    if spec.wrist == "planned":
        assert result.plan["wrist"] == "planned"
    # Scored on the frame the executed plan used, however long the grasp took after it.
    assert result.segmentation is not None and result.segmentation["iou"] > 0.9


def _extended_spec(obj: str, seed: int) -> TrialSpec:
    """The extended set's trial `seed` of `obj`, as `graspd bench grasp` builds it."""
    (cell,) = [c for c in cells(SETTINGS, extended_objects=(obj,)) if c.table == "extended"]
    return dataclasses.replace(cell.spec, seed=seed)


@pytest.mark.parametrize(
    "obj, seed",
    [
        # One of each kind the extended set holds beyond the catalogue, noise on, at any yaw,
        # each held (and shaken) in every run of it so far: pybullet_data's 5 cm cube,
        ("cube_small.urdf", 0),
        # a random_urdfs bar 3 cm across stood on end (15 cm tall), planned at relaxation 0,
        ("random_urdfs/606/606.urdf^+y", 1),
        # and a random_urdfs mesh scaled to a hand's size (no primitive explains it).
        ("random_urdfs/629/629.obj@0.00846", 0),
    ],
    ids=["pybullet-cube-small", "random-urdf-bar", "random-urdf-mesh"],
)
def test_seeded_trials_of_the_extended_set_succeed(obj: str, seed: int) -> None:
    spec = _extended_spec(obj, seed)
    # Where the object's frame stands before the grasp, by the simulator (meshes and URDFs
    # have their frames anywhere in them, not at half their height).
    world, placed, _ = build_trial_world(SETTINGS, spec, "tiny")
    with world:
        standing_z = float(world.object_pose(placed[0])[2, 3])
    result, _ = run_trial(SETTINGS, spec)
    _assert_held(result, standing_z)
    assert result.grade == "shaken"
    assert result.segmentation is not None and result.segmentation["iou"] > 0.9
    # The record says what the plan stood on: pybullet_data's cube is a box.
    if obj == "cube_small.urdf":
        assert result.plan["model"] == "box"
    assert set(result.plan["seen"]) <= set(result.plan["fingers"])


def test_the_small_sphere_is_squeezed_across_not_pressed_onto_the_table() -> None:
    """The extended set's small sphere (6 cm), noise on. Its thumb planned high on the sphere
    (0.42-0.52 of the radius above the centre) pressed it onto the table, and the lift left it
    there (4 of 10 in the committed run); the thumbs that squeeze across go first now
    (`pressing_last`). Truth: the sphere's centre and radius from the simulator."""
    spec = TrialSpec(
        "sphere_small.urdf",
        "front",
        seed=1,
        offset_range_m=0.01,
        yaw_range_deg=180.0,
        noise="realsense",
        shake=False,
    )
    # 10x the planning budgets: in `make test` a loaded machine once made this a planning
    # timeout and then no plan; the thumb's contact is the same with either budget (0.255).
    roomy = load_settings(
        env={}, overrides=["budgets.finger_plan_ms=400", "budgets.hand_plan_ms=800"]
    )
    result, _ = run_trial(roomy, spec)
    _assert_held(result, 0.03)
    world, placed, _ = build_trial_world(roomy, spec)
    try:
        centre_world = world.object_pose(placed[0])[:3, 3]
        hand_T_world = np.linalg.inv(world.wrist_pose())
        centre = hand_T_world[:3, :3] @ centre_world + hand_T_world[:3, 3]
        up = hand_T_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    finally:
        world.close()
    d = np.asarray(result.plan["contacts_hand"]["thumb"]) - centre
    assert np.linalg.norm(d) == pytest.approx(0.03, abs=0.005)  # on the sphere
    assert float(d @ up) / np.linalg.norm(d) < 0.35, "the thumb's contact lies high on the sphere"


def test_an_object_let_go_during_the_hold_is_judged_dropped() -> None:
    def let_go(world, phase: str, t: float) -> None:
        if phase == "hold" and t > 0.5:  # the person's hand opens: zero force, open targets
            world.set_force_limits([0.0] * 5)
            world.command_hand(world.lower_act)

    spec = TrialSpec("cylinder", "front", seed=0, shake=False)
    result, _ = run_trial(SETTINGS, spec, disturb=let_go)
    assert (result.success, result.failure) == (False, "dropped")
    assert _rose_m(result) < 0.07  # the simulator: it fell back toward the table


def test_an_object_slid_3_cm_down_the_hand_is_judged_slipped() -> None:
    moved = []

    def slide(world, phase: str, t: float) -> None:
        if phase == "hold" and t > 1.0 and not moved:
            # 3 cm down along the cylinder's own axis: the fingers keep their grip on its side.
            obj = world.objects[0]
            pose = world.object_pose(obj)
            pose[2, 3] -= 0.03
            world.place_object(obj, pose)
            moved.append(t)

    spec = TrialSpec("cylinder", "front", seed=0, shake=False)
    result, _ = run_trial(SETTINGS, spec, disturb=slide)
    assert moved
    assert (result.success, result.failure) == (False, "slipped")
    # The staged 3 cm, plus the few millimetres the fingers re-settle by on the moved object.
    assert result.slip_mm == pytest.approx(30.0, abs=8.0)


def test_a_hand_driven_onto_the_table_is_judged_a_table_collision() -> None:
    pushed = []

    def lower(world, phase: str, t: float) -> None:
        if phase == "grasp" and not pushed:
            pose = world.wrist_pose()
            pose[2, 3] -= 0.05  # the hand base is 6 cm above the table, its edge 3 cm
            world.command_wrist(pose)
            pushed.append(t)

    spec = TrialSpec("cylinder", "front", seed=0, shake=False)
    result, _ = run_trial(SETTINGS, spec, disturb=lower)
    assert (result.success, result.failure) == (False, "table_collision")


def test_bad_specs_are_refused_before_any_world_is_built() -> None:
    for kwargs in (
        {"camera": "side"},
        {"noise": "gaussian"},
        {"wrist": "free"},
        {"seed": -1},
        {"offset_range_m": float("nan")},
        {"mass_kg": 0.0},
        {"clutter": 9},
    ):
        with pytest.raises(ValueError):
            TrialSpec(**kwargs)
    with pytest.raises(ValueError, match="unknown object"):
        run_trial(SETTINGS, TrialSpec("no-such-object"))


def test_the_trial_drives_the_hand_only_within_its_joint_limits() -> None:
    """The commanded joints recorded by the control loop stay inside the URDF's limits
    (the loop's own clamp is the code under test; the limits come from the URDF)."""
    from service.perceive_cli import hand_model

    model = hand_model(SETTINGS)
    seen: list[np.ndarray] = []

    def record(world, phase: str, t: float) -> None:
        seen.append(world.targets)

    run_trial(SETTINGS, TrialSpec("cylinder", "top", seed=3, shake=False), disturb=record)
    q = np.array(seen)
    assert q.shape[1] == len(ACTUATED_JOINTS)
    assert np.all(q >= model.lower_act - 1e-9) and np.all(q <= model.upper_act + 1e-9)


def test_a_person_who_moves_the_hand_as_told_out_of_reach_then_holds_it() -> None:
    """Out of the fingers' reach (8 cm off), the answer tells the person how to move the hand.
    The truth: the seeded layout's offset of the object from the nominal grasp centre; the
    move told must be that offset (the table keeps the height), and after it the grasp holds.
    Without the move (`guided_moves` 0) the verdict is the first answer."""
    import dataclasses

    spec = TrialSpec("cylinder", "front", seed=0, offset_range_m=0.09, shake=False)
    result, _ = run_trial(SETTINGS, spec)
    _assert_held(result, 0.06)
    assert any(e.startswith("out_of_reach") for e in result.events)
    (move,) = result.guided_moves_mm
    offset_mm = np.array([*result.offset_m, 0.0]) * 1e3
    assert np.linalg.norm(offset_mm) > 60.0  # beyond the reach without moving
    assert np.allclose(move, offset_mm, atol=6.0), (move, offset_mm)

    unguided = dataclasses.replace(
        SETTINGS, eval=dataclasses.replace(SETTINGS.eval, guided_moves=0)
    )
    result, _ = run_trial(unguided, spec)
    assert not result.success and result.failure == "out_of_reach"
    assert result.guided_moves_mm == []


def _close_halfway(trial) -> None:
    """Stage a failed closing's end: the fingers driven halfway closed, as a plain target."""
    trial.control.begin(trial.world.hand_state())
    trial.control.set_target((trial.model.lower_act + trial.model.upper_act) / 2)
    for _ in range(1500):
        trial._step("grasp", 0.0)


def test_the_guided_person_opens_the_hand_before_moving_it() -> None:
    """A failed closing leaves fingers resting on the object; moved like that, the hand
    dragged random_urdfs/394 6 cm along. Staged: the fingers half closed, then the advice.
    The person releases first (only `release` opens the hand): by the simulator's joint
    readings the fingers are open when the move starts, and the supervisor said released."""
    from service.eval.trial import _Trial, build_trial_world

    at_move: list[np.ndarray] = []

    def watch(world, phase: str, t: float) -> None:
        if phase == "guide" and not at_move:
            at_move.append(np.array(world.hand_state().positions_rad))

    spec = TrialSpec("cylinder", "front")
    world, placed, _ = build_trial_world(SETTINGS, spec, "tiny")
    with world:
        trial = _Trial(SETTINGS, spec, world, placed, watch, False)
        _close_halfway(trial)
        closed = np.array(world.hand_state().positions_rad)
        assert np.all(closed[3:] - trial.model.lower_act[3:] > 0.2)  # the curl fingers closed
        trial._move_as_told({"offset_m": (-0.03, 0.0, 0.0)})
    assert at_move and np.allclose(at_move[0], trial.sup.open_q, atol=0.05), at_move
    assert [e["event"] for e in trial.rec.events][-2:] == ["release", "released"]


def _staged_answers(trial, answers: list[dict | None], seen: list[dict]) -> None:
    """The trial's grasp requests answered from a script instead of the planner: each request
    records the simulator's hand (joints, wrist pose) when it was made, then ends with the next
    answer (an `out_of_reach` event, or None: holding)."""
    from service.eval.judge import GraspOutcome

    def once() -> GraspOutcome:
        seen.append(
            {
                "q": np.array(trial.world.hand_state().positions_rad),
                "wrist": trial.world.wrist_pose().copy(),
            }
        )
        answer = answers.pop(0)
        if answer is None:
            return GraspOutcome(True)
        trial.rec.terminal = {"event": "out_of_reach", **answer}
        return trial._failed(trial.rec.terminal)

    trial._grasp_once = once


@pytest.mark.parametrize("reasks", [1, 0])
def test_advice_given_with_the_fingers_on_the_object_is_asked_again_open_handed(reasks) -> None:
    """After a failed closing the advice was measured on an object the fingers rested on (and
    pushed, and hid): of 17 moves on such advice in the 9c238b0 run, 1 ended held. Staged: the
    fingers half closed, the first answer `release_first` with one offset, the second (asked
    with the hand open) another. The person releases and asks again before moving: by the
    simulator, the second request finds the fingers open and the wrist where it was, and the
    hand then moves by the second answer's offset, not the first's; no move is spent on it.
    With `guided_reasks` 0 the person moves on the first answer."""
    from service.eval.trial import _Trial, build_trial_world

    settings = dataclasses.replace(
        SETTINGS, eval=dataclasses.replace(SETTINGS.eval, guided_moves=1, guided_reasks=reasks)
    )
    spec = TrialSpec("cylinder", "front")
    first = {"offset_m": [0.0, 0.0, -0.04], "release_first": True}
    second = {"offset_m": [-0.03, 0.0, 0.0], "release_first": False}
    world, placed, _ = build_trial_world(settings, spec, "tiny")
    with world:
        trial = _Trial(settings, spec, world, placed, None, False)
        _close_halfway(trial)
        start = world.wrist_pose().copy()
        seen: list[dict] = []
        _staged_answers(trial, [first, second, None] if reasks else [first, None], seen)
        outcome = trial.grasp()
        end = world.wrist_pose()
    assert outcome.held
    moved = end[:3, 3] - start[:3, 3]
    if reasks:
        assert len(seen) == 3 and trial.rec.reasks == 1
        assert np.allclose(seen[1]["wrist"], start, atol=1e-3)  # asked again where it was
        assert np.allclose(seen[1]["q"], trial.sup.open_q, atol=0.05)  # ... with the hand open
        told = second["offset_m"]
    else:
        assert len(seen) == 2 and trial.rec.reasks == 0
        told = first["offset_m"]
    assert np.allclose(moved, start[:3, :3] @ told, atol=2e-3), moved
    assert len(trial.rec.guided_moves) == 1


def test_the_guided_person_moves_as_told_but_never_into_the_table() -> None:
    """The person's move, staged without a planner: told to go 3 cm along the palm's normal,
    the hand goes there (the simulator's own wrist pose is the truth); told to go 20 cm down,
    it stops `guided_table_clearance_m` above the table (pybullet's closest points of the
    hand's and the table's shapes are the truth), neither nearer nor, going by the links'
    loose bounding boxes, 3 mm higher."""
    import pybullet as pb

    from service.eval.trial import _Trial, build_trial_world

    e = SETTINGS.eval
    world, placed, _ = build_trial_world(SETTINGS, TrialSpec("cylinder", "front"), "tiny")
    with world:
        trial = _Trial(SETTINGS, TrialSpec("cylinder", "front"), world, placed, None, False)
        trial.control.begin(world.hand_state())
        before = world.wrist_pose()
        trial._move_as_told({"offset_m": (-0.03, 0.0, 0.0)})  # away from the object
        moved = world.wrist_pose()[:3, 3] - before[:3, 3]
        assert np.allclose(moved, before[:3, :3] @ [-0.03, 0.0, 0.0], atol=2e-3), moved
        # Hand +y is world down in the handshake pose: this advice points into the table.
        assert before[:3, :3][2, 1] == pytest.approx(-1.0)
        trial._move_as_told({"offset_m": (0.0, 0.2, 0.0)})
        assert not world.hand_touches_table()

        def near(distance: float) -> bool:
            return bool(
                pb.getClosestPoints(world.hand, world.table, distance, physicsClientId=world.client)
            )

        assert not near(e.guided_table_clearance_m - 1e-3)
        assert near(e.guided_table_clearance_m + 1e-3)
        assert trial.rec.table_contact_s is None
        assert len(trial.rec.guided_moves) == 2


def test_an_object_no_draw_keeps_clear_of_the_hand_is_set_down_farther_off() -> None:
    """wide_block at the nominal centre with no offset or yaw to draw stands 1 mm from the
    hand, so every re-draw is the same. The person sets it down farther from the palm
    instead, by as few LAYOUT_PUSH_M steps as keep it clear: by pybullet's closest points
    of the hand's and the block's shapes, it keeps `eval.clearance_m` off the hand, one step
    less does not, and it moved along the palm's normal only."""
    import pybullet as pb

    from service.eval.trial import LAYOUT_PUSH_M, build_trial_world
    from sim.scene import build_scene

    spec = TrialSpec("wide_block", "front", offset_range_m=0.0, yaw_range_deg=0.0)
    clearance = SETTINGS.eval.clearance_m

    def gap(world, body) -> float:
        near = pb.getClosestPoints(world.hand, body, 0.1, physicsClientId=world.client)
        return min(p[8] for p in near)

    world, placed, request = build_trial_world(SETTINGS, spec, "tiny")
    with world:
        assert gap(world, placed[0].body) >= clearance
    x, y, _ = request.offset_m
    assert x == 0.0 and y < 0.0  # the left hand's palm faces world -y
    steps = round(-y / LAYOUT_PUSH_M)
    assert steps >= 1 and -y == pytest.approx(steps * LAYOUT_PUSH_M)
    closer = dataclasses.replace(request, offset_m=(0.0, y + LAYOUT_PUSH_M, 0.0))
    world, placed = build_scene(SETTINGS, closer, "tiny")
    with world:
        assert gap(world, placed[0].body) < clearance


@pytest.mark.parametrize("obj, k, seed", [("cylinder", 2, 0), ("block", 2, 1)])
def test_a_clutter_layout_is_handed_over_with_every_object_at_rest_on_the_table(
    obj: str, k: int, seed: int
) -> None:
    """In the layouts 2762e03 took for these trials a clutter sphere fell off the table (in
    cylinder clutter2 #0 both did: 17 and 71 m under it at the end of the 8 s settling),
    knocked off by the hand it had been set down in (until b511492). The
    trial draws again until every object comes to rest on the table. The truth: each object's
    lowest point by pybullet's bounding box is on the table top, and the world runs on a
    second with none of them moving."""
    import pybullet as pb

    spec = TrialSpec(
        obj,
        "front",
        seed=seed,
        offset_range_m=0.01,
        yaw_range_deg=15.0,
        noise="realsense",
        clutter=k,
    )
    world, placed, _ = build_trial_world(SETTINGS, spec, "tiny")
    with world:
        assert len(placed) == k + 1 and world.settled is not None and world.settled.at_rest
        top = pb.getAABB(world.table, physicsClientId=world.client)[1][2]
        before = [world.object_pose(p)[:3, 3].copy() for p in placed]
        for p in placed:
            bottom = pb.getAABB(p.body, physicsClientId=world.client)[0][2]
            assert abs(bottom - top) < 2e-3, (p.spec, bottom - top)
        world.step(round(1.0 / world.dt))
        for p, b in zip(placed, before, strict=True):
            assert np.linalg.norm(world.object_pose(p)[:3, 3] - b) < 5e-4, p.spec


def test_a_layout_whose_target_touched_the_hand_while_it_settled_is_drawn_again() -> None:
    """wide_block #1 of the extended set: one of its draws set the block down touching the
    hand, which pushed it clear; the trial took that layout (the block no longer where the
    layout put it) until the settling recorded the touch. The truth, by the simulator: at
    the hand-over the block's bounding box centre is over the layout's offset from the
    nominal grasp centre (within 1 mm), the fingers are at their commands and nothing
    touches the hand."""
    import pybullet as pb

    spec = _extended_spec("wide_block", 1)
    world, placed, request = build_trial_world(SETTINGS, spec, "tiny")
    with world:
        assert world.settled is not None and not world.settled.hand_touched
        lo, hi = (np.array(v) for v in pb.getAABB(placed[0].body, physicsClientId=world.client))
        want = np.array(world.nominal_grasp_centre_world()[:2]) + request.offset_m[:2]
        assert np.linalg.norm((lo[:2] + hi[:2]) / 2 - want) < 1e-3
        assert np.abs(world.hand_state().positions_rad - world.targets).max() < 0.01
        assert not pb.getContactPoints(world.hand, placed[0].body, physicsClientId=world.client)


def test_an_object_knocked_over_before_it_was_held_fails_as_knocked_over() -> None:
    """Staged: as the grasp starts, the cylinder is laid on its side 35 cm farther off, out of
    the workspace (as if the hand had swept it away). The trial fails as knocked_over, in the
    grasp, tipped by the staged 90 deg (the simulator's pose: an independent record), and the
    detail keeps what failed after it. (The held trials above have no knock on record:
    `_assert_held`.)"""
    staged = []

    def sweep(world, phase: str, t: float) -> None:
        if phase == "grasp" and t > 0.02 and not staged:
            obj = world.objects[0]
            pose = world.object_pose(obj)
            lay = np.eye(4)
            lay[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # 90 deg about x
            lay[:3, 3] = pose[:3, 3] + [0.35, 0.0, 0.0]
            lay[2, 3] = 0.0305  # its radius (3 cm) above the table
            world.place_object(obj, lay)
            staged.append(t)

    spec = TrialSpec("cylinder", "front", seed=0, shake=False)
    result, _ = run_trial(SETTINGS, spec, disturb=sweep)
    assert staged
    assert (result.success, result.failure) == (False, "knocked_over"), result.detail
    knock = result.knocked_over
    assert knock["phase"] == "grasp" and knock["t_s"] < 0.2
    assert knock["tilt_deg"] == pytest.approx(90.0, abs=5.0)
    assert "; then " in result.detail
    final_up = np.asarray(result.final_world_T_obj)[:3, 2]  # the cylinder's axis, up at rest
    assert abs(final_up[2]) < 0.2  # still lying, by the simulator


def test_an_object_turned_in_the_closing_fingers_is_not_knocked_over() -> None:
    """Table 1's block from the front, seed 4: the closing fingers lift and turn it past
    45 deg (by the simulator's pose, while it touches the hand), and it is held. Turned in the
    hand is not knocked over: 4353a2a counted it so."""
    rest = []
    tilts = []

    def watch(world, phase: str, t: float) -> None:
        obj = world.objects[0]
        pose = world.object_pose(obj)[:3, :3]
        if not rest:
            rest.append(pose.copy())
        if phase == "grasp" and world.hand_touches(obj.body):
            tilts.append(tilt_deg(rest[0], pose))

    spec = TrialSpec("block", "front", seed=4, offset_range_m=0.01, yaw_range_deg=15.0)
    result, _ = run_trial(SETTINGS, dataclasses.replace(spec, shake=False), disturb=watch)
    assert max(tilts) > SETTINGS.eval.knocked_over_deg
    assert result.success, (result.failure, result.detail)
    assert result.knocked_over is None
    # Up in the air, by the simulator (held turned, its frame stands higher than upright).
    assert _rose_m(result) > 0.055 + LIFT / 2
