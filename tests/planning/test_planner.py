"""The grasp planner end to end on simulated frames, judged by the simulator's truth.

Truth: each object's pose and shape from truth.json, as an analytic signed distance; the hand's
collision capsules at the planned joints (HandModel.hand_shape, itself checked against
pybullet's FK), sampled densely. Planned contacts on surfaces the camera saw must lie within
3 mm of the true surface; contacts on the unseen side lie on the conservative envelope and must
not be inside the object; no hand capsule may penetrate the object by more than 1 mm, at the
grasp or at the pre-shape. Then every typed failure: empty scene, out of reach, worker crash,
worker hang, deadline expiry, bad input."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from config import GraspdSettings, load_settings
from planning.finger_jobs import warm_worker
from planning.grasp_types import (
    GraspPlan,
    NoFeasibleGrasp,
    NoObjectModel,
    OutOfReach,
    PlanningTimeout,
    PlanRequest,
)
from planning.planner import GraspPlanner
from planning.pool import WorkerPool
from service.eval.truth import hand_penetration, object_sdf
from service.perceive_cli import hand_shape_for
from sim import snapshot
from sim.scene import SceneRequest, build_scene
from tests.planning import pool_jobs

SEEN_CONTACT_TOL_M = 0.003
PENETRATION_TOL_M = 0.001


@pytest.fixture(scope="module")
def settings() -> GraspdSettings:
    return load_settings(env={})


@pytest.fixture(scope="module")
def planner(settings: GraspdSettings) -> GraspPlanner:
    return make_planner(settings)


def make_planner(settings: GraspdSettings, roomy: bool = False, **kw) -> GraspPlanner:
    """The planner as configured; `roomy`: with 10x the finger and hand budgets, for tests of
    a fault that a loaded machine must not turn into a planning timeout."""
    ps = settings.for_planning()
    if roomy:
        budgets = dataclasses.replace(ps.budgets, finger_plan_ms=400.0, hand_plan_ms=800.0)
        ps = dataclasses.replace(ps, budgets=budgets)
    return GraspPlanner(
        ps,
        leaf_size=settings.perception.bvh_leaf_size,
        point_radius_m=settings.perception.voxel_size_m / 2,
        **kw,
    )


def perceive_shot(settings: GraspdSettings, objects=("cylinder",), camera="front", **kw):
    from perception.pipeline import perceive

    world, _ = build_scene(settings, SceneRequest(objects=objects, **kw), "tiny")
    with world:
        shot = snapshot.take(world, camera)
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    return perceive(shot.frame, settings.for_perception(), hand).scene, shot.truth


def check_against_truth(
    planner: GraspPlanner, plan: GraspPlan, obj: dict, *, every_contact: bool = False
) -> None:
    """Seen contacts (every contact with `every_contact`) within 3 mm of the true surface,
    unseen ones not inside it; the hand nowhere more than 1 mm inside the object."""
    touching = [fp for fp in plan.fingers.values() if fp.touching]
    assert plan.fingers["thumb"].touching and len(touching) >= 3
    for fp in touching:
        d = float(object_sdf(fp.contact_hand, obj)[0])
        if fp.seen or every_contact:
            assert abs(d) <= SEEN_CONTACT_TOL_M, (fp.finger, d)
        else:
            assert d >= -PENETRATION_TOL_M, (fp.finger, d)
        assert np.linalg.norm(fp.normal_hand) == pytest.approx(1.0, abs=1e-6)
    for q in (plan.q_grasp, plan.q_preshape):
        assert hand_penetration(planner.model, q, plan.hand_T_grasp, obj) >= -PENETRATION_TOL_M


@pytest.mark.parametrize("camera", ["front", "wrist", "top", "fixed"])
@pytest.mark.parametrize("obj", ["cylinder", "block"])
def test_paper_objects_from_each_camera_against_truth(
    settings: GraspdSettings, planner: GraspPlanner, obj: str, camera: str
) -> None:
    scene, truth = perceive_shot(settings, (obj,), camera)
    plan = planner.plan(scene, planner.model.neutral())
    assert plan.ok, plan.reason
    # A cylinder's fit is a measurement of its whole surface, unseen back included; a box
    # seen face-on has an unseen depth (the envelope), so only its seen contacts are held
    # to the 3 mm.
    check_against_truth(planner, plan, truth["objects"][0], every_contact=obj == "cylinder")
    assert np.allclose(plan.hand_T_grasp, np.eye(4))  # the wrist is fixed


@pytest.mark.parametrize("yaw", [-1.8, -2.4])
def test_the_advice_for_a_free_form_object_is_told_from_its_completed_middle(
    settings: GraspdSettings, planner: GraspPlanner, yaw: float
) -> None:
    """The duck (no primitive fits it) 8 cm from the palm, at rest, showing the camera its
    near half: the out_of_reach offset's depth and run along the fingers are the
    simulator's within 4 mm, from the middle of its mirror-completed cloud
    (`planning.completion.completed_extent`). The box of the seen points alone is 10 mm
    toward the camera, and told the person that much too little. (Its height is the table's
    business: the hand can go down 1 cm.) At other yaws the resting duck turns a side to the
    camera (seen and true middles within 4 mm) or rolls within reach."""
    scene, truth = perceive_shot(
        settings, ("duck.obj@0.0337",), offset_m=(0.0, -0.08, 0.0), yaw_rad=yaw
    )
    assert scene.target is not None and scene.target.primitive_hand.kind == "none"
    result = planner.plan(scene, planner.model.neutral(), PlanRequest(wrist="fixed"))
    assert isinstance(result, OutOfReach), result
    nominal = np.asarray(settings.workspace.nominal_grasp_centre_m)
    true_offset = np.asarray(truth["objects"][0]["centre_hand"]) - nominal
    told = np.asarray(result.offset_m)
    assert np.allclose(told[[0, 2]], true_offset[[0, 2]], atol=0.004), (told, true_offset)
    seen_offset = np.asarray(scene.target.centre_hand) - nominal
    assert seen_offset[0] - true_offset[0] > 0.006


def test_trajectories_stay_in_limits_and_end_on_the_targets(
    settings: GraspdSettings, planner: GraspPlanner
) -> None:
    scene, _ = perceive_shot(settings)
    plan = planner.plan(scene, planner.model.neutral())
    assert plan.ok
    limits = settings.actuators
    for traj, start, end in (
        (plan.preshape_trajectory, plan.q_start, plan.q_preshape),
        (plan.close_trajectory, plan.q_preshape, plan.q_grasp),
    ):
        _, q, v, a = traj.sample_grid(0.001)
        assert np.allclose(q[0], start, atol=1e-9) and np.allclose(q[-1], end, atol=1e-9)
        assert np.all(np.abs(v) <= limits.max_velocity_rad_s * (1 + 1e-6))
        assert np.all(np.abs(a) <= limits.max_acceleration_rad_s2 * (1 + 1e-6))
        assert np.all(q >= planner.model.lower_act - 1e-9)
        assert np.all(q <= planner.model.upper_act + 1e-9)
    # The thumb path starts at the start joints and ends at the pre-shape.
    assert np.allclose(plan.thumb_path[0], plan.q_start) and np.allclose(
        plan.thumb_path[-1], plan.q_preshape
    )


def test_a_planned_wrist_reaches_an_offset_object(
    settings: GraspdSettings, planner: GraspPlanner
) -> None:
    # 6 cm along the fingers (world x) and 3 cm away from the palm (world -y = hand +x).
    scene, truth = perceive_shot(settings, offset_m=(0.06, -0.03, 0.0))
    obj = truth["objects"][0]
    fixed = planner.plan(scene, planner.model.neutral(), PlanRequest(wrist="fixed"))
    assert isinstance(fixed, OutOfReach)
    # The offset is where the object's centre is from where the hand wants it.
    true_offset = np.asarray(obj["centre_hand"]) - np.asarray(
        settings.workspace.nominal_grasp_centre_m
    )
    assert np.allclose(fixed.offset_m, true_offset, atol=0.004), (fixed.offset_m, true_offset)
    assert "move the hand" in fixed.reason

    plan = planner.plan(scene, planner.model.neutral(), PlanRequest(wrist="planned"))
    assert plan.ok, plan.reason
    assert np.allclose(plan.hand_T_grasp[:3, 3], true_offset, atol=0.004)
    assert np.allclose(plan.wrist_path[0], np.eye(4))
    assert np.allclose(plan.wrist_path[-1], plan.hand_T_grasp)
    check_against_truth(planner, plan, obj)
    # Along the approach (the hand in its pre-shape) nothing touches the object.
    for T in plan.wrist_path:
        assert hand_penetration(planner.model, plan.q_preshape, T, obj) >= 0.0


# Three block trials of the committed run (block/front/none #14, #35, #39: no plan, "every set
# conflicted"). The palm, which a fixed wrist does not move, met the conservative box: its
# unseen back, grown and at a yaw, reached past the palm's front. The object cannot be where
# the hand already is, and a link that does not move cannot push it.
@pytest.mark.parametrize("seed", [14, 35, 39])
def test_a_fixed_hand_is_not_in_conflict_with_the_unseen_side_it_already_occupies(
    settings: GraspdSettings, planner: GraspPlanner, seed: int
) -> None:
    from perception.pipeline import perceive
    from service.eval.trial import TrialSpec, scene_layout

    spec = TrialSpec("block", "front", seed=seed, offset_range_m=0.01, yaw_range_deg=15.0)
    world, _ = build_scene(settings, scene_layout(settings, spec), "egl")
    with world:
        world.step(2)
        shot = snapshot.take(world, "front")
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    scene = perceive(shot.frame, settings.for_perception(), hand).scene
    q0 = planner.model.neutral()
    plan = planner.plan(scene, q0, PlanRequest(wrist="fixed"))
    assert plan.ok, plan.reason
    check_against_truth(planner, plan, shot.truth["objects"][0])
    for f, fp in plan.fingers.items():
        if not fp.touching:  # an open finger stays open
            idx = list(planner.model.fingers[f].actuated_index)
            assert np.allclose(plan.q_grasp[idx], q0[idx]), f


# Two block trials of the committed run that were not lifted (block/front/none #5, #15): the
# grasp closed, then the block tipped and slid 3-4 cm out of it during the lift. The thumb
# chosen sat 2-3 cm below the fingers, so the grip's centre of pressure was below the block's
# centre: the block stood on the grip like an inverted pendulum.
@pytest.mark.parametrize("seed", [5, 15])
def test_the_grip_of_a_fixed_hand_hangs_the_block_from_above_its_centre(
    settings: GraspdSettings, planner: GraspPlanner, seed: int
) -> None:
    from perception.pipeline import perceive
    from service.eval.trial import TrialSpec, build_trial_world

    spec = TrialSpec("block", "front", seed=seed, offset_range_m=0.01, yaw_range_deg=15.0)
    world, _, _ = build_trial_world(settings, spec, "egl")
    with world:
        world.step(2)
        shot = snapshot.take(world, "front")
        up_hand = world.wrist_pose()[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the world's up
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    scene = perceive(shot.frame, settings.for_perception(), hand).scene
    plan = planner.plan(scene, planner.model.neutral(), PlanRequest(wrist="fixed"))
    assert plan.ok, plan.reason
    obj = shot.truth["objects"][0]
    check_against_truth(planner, plan, obj)
    curl = [fp.contact_hand for f, fp in plan.fingers.items() if f != "thumb" and fp.touching]
    grip = 0.5 * (np.asarray(plan.fingers["thumb"].contact_hand) + np.mean(curl, axis=0))
    assert (grip - np.asarray(obj["centre_hand"])) @ up_hand >= 0.0


def test_the_thumb_is_not_planned_on_a_short_boxs_top_edge_against_two_fingers(
    settings: GraspdSettings, planner: GraspPlanner
) -> None:
    """cube_small (a 5 cm cube) as the extended set's trial seed 8 lays it out, seen through
    the noise model. The thumb closes from above; index and middle pass over the cube, so
    only the ring and pinky oppose it. The planner put the thumb on the cube's top edge (0 mm
    under its top), and the squeeze pushed the cube out of the grip: dropped in every run.
    Truth: the cube rests on the table, so its top lies twice its centre's height above it.
    Any plan has its thumb at least `rim_depth_m` (less a voxel of noise) under that top, or
    `top_edge_thumb_min_fingers` curl fingers touching."""
    from perception.pipeline import perceive
    from service.eval.trial import TrialSpec, build_trial_world

    spec = TrialSpec("cube_small.urdf", "front", offset_range_m=0.01, yaw_range_deg=180.0, seed=8)
    world, _, _ = build_trial_world(settings, spec, "egl")
    with world:
        shot = snapshot.take(world, "front", noise=True, seed=8)
        R, base = world.wrist_pose()[:3, :3], world.wrist_pose()[:3, 3]
    up_hand = R.T @ np.array([0.0, 0.0, 1.0])  # the world's up; the table top is z = 0

    def height(p) -> float:
        return float(up_hand @ np.asarray(p) + base[2])

    top = 2.0 * height(shot.truth["objects"][0]["centre_hand"])
    assert top == pytest.approx(0.05, abs=1e-3)
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    scene = perceive(shot.frame, settings.for_perception(), hand).scene
    plan = planner.plan(scene, planner.model.neutral(), PlanRequest(wrist="fixed"))
    if not plan.ok:
        return  # no grasp from here: the person is told to move, and nothing moves
    g = settings.planning.grasp
    curl = [f for f, fp in plan.fingers.items() if f != "thumb" and fp.touching]
    under = top - height(plan.fingers["thumb"].contact_hand)
    assert under >= g.rim_depth_m - settings.perception.voxel_size_m or len(curl) >= (
        g.top_edge_thumb_min_fingers
    ), (under, curl)


def test_an_empty_table_is_no_object_model(settings: GraspdSettings, planner: GraspPlanner) -> None:
    scene, _ = perceive_shot(settings, offset_m=(0.0, -0.6, 0.0))  # the object far away
    result = planner.plan(scene, planner.model.neutral())
    assert isinstance(result, NoObjectModel)
    assert result.perception_failure is not None and "nothing to grasp" in result.reason
    assert planner.plan(None, planner.model.neutral()).code == "no_object_model"


def test_relaxation_two_takes_the_shape_based_fallback(
    settings: GraspdSettings, planner: GraspPlanner
) -> None:
    scene, truth = perceive_shot(settings)
    plan = planner.plan(scene, planner.model.neutral(), PlanRequest(relaxation=2))
    assert plan.ok and plan.mode == "fallback_power"
    assert all(fp.source in ("fallback", "open") for fp in plan.fingers.values())
    check_against_truth(planner, plan, truth["objects"][0])


def test_the_fallback_of_a_free_form_mesh_closes_on_its_points(
    settings: GraspdSettings, planner: GraspPlanner
) -> None:
    """No primitive fits a free-form mesh (the duck): the shape-based fallback used to raise
    ("no surface for a primitive of kind 'none'"); it closes on the measured points instead."""
    scene, _ = perceive_shot(settings, ("duck.obj@0.0337",), "front")
    assert scene.found and scene.target.primitive_hand.kind == "none"
    result = planner.plan(scene, planner.model.neutral(), PlanRequest(relaxation=2))
    assert result.ok or result.code in ("no_feasible_grasp", "planning_timeout", "out_of_reach")


def test_bad_input_is_refused(planner: GraspPlanner) -> None:
    q = planner.model.neutral()
    with pytest.raises(ValueError, match="finite"):
        planner.plan(None, np.full(7, np.nan))
    with pytest.raises(ValueError, match="7"):
        planner.plan(None, q[:5])
    with pytest.raises(ValueError, match="limits"):
        planner.plan(None, q + 5.0)
    with pytest.raises(ValueError, match="wrist"):
        PlanRequest(wrist="sideways")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="relaxation"):
        PlanRequest(relaxation=3)


class JumpingClock:
    """A clock that advances `step_s` at every reading: any budget runs out at once."""

    def __init__(self, step_s: float) -> None:
        self.t, self.step = 0.0, step_s

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def test_no_opposed_thumb_is_said_so_not_a_conflict(
    settings: GraspdSettings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every thumb contact turned to face the way the curl fingers' contacts face (by
    construction none opposes them: -n_thumb . n_fingers = -1), and the fallback finding no
    thumb touch to try: no finger's job failed, so the answer must name what did, with the
    count of thumb contacts, not a conflict among sets that were never checked (it said
    "every set conflicted")."""
    from planning import planner as planner_mod
    from planning.fallback import FallbackGrasp

    scene, _ = perceive_shot(settings)
    planner = make_planner(settings, roomy=True)
    run_fingers = planner._run_fingers
    counted: list[int] = []

    def turned(base_job, deadline, meanwhile):
        outcomes, failed = run_fingers(base_job, deadline, meanwhile)
        curl = [o.candidates[0].stop.normal_hand for f, o in outcomes.items() if f != "thumb"]
        facing = np.mean(curl, axis=0) / np.linalg.norm(np.mean(curl, axis=0))
        thumb = outcomes["thumb"]
        assert thumb.candidates and len(curl) >= 2  # the cylinder in front: all touch
        cands = tuple(
            dataclasses.replace(c, stop=dataclasses.replace(c.stop, normal_hand=facing))
            for c in thumb.candidates
        )
        counted.append(len(cands))
        outcomes["thumb"] = dataclasses.replace(thumb, candidates=cands)
        return outcomes, failed

    def no_thumb(state, base_job, problem, *args, **kw):
        note = ("thumb: no touch opposes the fingers' contacts",)
        return FallbackGrasp("fallback_power", {}, note, (), problem)

    monkeypatch.setattr(planner, "_run_fingers", turned)
    monkeypatch.setattr(planner_mod, "fallback_grasp", no_thumb)
    result = planner.plan(scene, planner.model.neutral())
    assert isinstance(result, NoFeasibleGrasp), result
    assert not result.finger_reasons
    assert f"selection: none of the thumb's {counted[0]} contacts opposes" in result.reason
    assert "fallback: thumb: no touch opposes the fingers' contacts" in result.reason
    assert "conflicted" not in result.reason


def test_the_selection_searches_no_thumb_whose_direct_segment_is_free(
    settings: GraspdSettings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The thumb's job returns its candidates as a job whose sweep spent the budget does:
    without paths, their direct segments unchecked. The selection must check those in one
    batch before it searches any: every candidate it still searches (`path_for`) has a
    blocked direct segment (`thumb_path` with no time for RRT* finds none), and the plan's
    thumb path is a direct segment or a search's. One by one, the first candidate's search
    could spend what was left of the budget before a free one was reached."""
    from planning import planner as planner_mod
    from planning.finger_jobs import run_finger_job, thumb_path

    def late_thumb(state, job, clock=None):
        out = run_finger_job(state, job, clock)
        if job.finger != "thumb":
            return out
        bare = tuple(
            dataclasses.replace(c, path=None, direct_checked=False) for c in out.candidates
        )
        return dataclasses.replace(out, candidates=bare)

    searched = []
    path_for = planner_mod.path_for

    def recording(state, job, cand, budget_s, clock=time.perf_counter):
        direct, _ = thumb_path(
            state.model,
            state.probes["thumb"],
            state.world_for(job.problem),
            job.q_start,
            cand.q_preshape,
            job.params.rrt,
            0.0,
            job.seed,
            clear_m=job.params.touch_tolerance_m,
        )
        searched.append(direct)
        return path_for(state, job, cand, budget_s, clock)

    monkeypatch.setattr(planner_mod, "path_for", recording)
    scene, _ = perceive_shot(settings)
    planner = make_planner(settings, roomy=True, job_fn=late_thumb)
    plan = planner.plan(scene, planner.model.neutral())
    assert isinstance(plan, GraspPlan), plan
    assert all(direct is None for direct in searched), searched
    assert plan.thumb_path is not None and len(plan.thumb_path) >= 2


def test_a_spent_budget_is_a_planning_timeout(settings: GraspdSettings) -> None:
    scene, _ = perceive_shot(settings)
    planner = make_planner(settings, clock=JumpingClock(1.0))
    result = planner.plan(scene, planner.model.neutral())
    assert isinstance(result, PlanningTimeout)
    assert result.stage == "fingers" and result.elapsed_ms > result.budget_ms


@pytest.mark.parametrize("relaxation", [0, 1])
def test_a_replan_has_the_longer_budget_its_larger_thumb_grid_needs(
    settings: GraspdSettings, relaxation: int
) -> None:
    """Each finger's job and the plan get the configured budgets, times
    `budgets.relaxed_plan_scale` at relaxation 1 (hand-computed from the config). (Relaxation
    2 shares the rule, but plans the shape-based fallback first, which needs no budget.)"""
    from planning.finger_jobs import run_finger_job

    b = settings.budgets
    scale = b.relaxed_plan_scale if relaxation >= 1 else 1.0
    assert scale > 1.0 or relaxation == 0  # the default config does give replans more
    budgets = []

    def recording(state, job, clock=None):
        budgets.append((job.finger, job.budget_s))
        return run_finger_job(state, job, clock)

    scene, _ = perceive_shot(settings)
    planner = make_planner(settings, job_fn=recording, clock=JumpingClock(1.0))
    result = planner.plan(scene, planner.model.neutral(), PlanRequest(relaxation=relaxation))
    assert isinstance(result, PlanningTimeout)
    assert result.budget_ms == pytest.approx(b.hand_plan_ms * scale)
    finger_s = b.finger_plan_ms * scale / 1e3
    assert budgets and all(t == pytest.approx(finger_s) for _, t in budgets)


@pytest.fixture(scope="module")
def pool(settings: GraspdSettings):
    with WorkerPool(
        2, warm_worker, (settings.hand.urdf, settings.hand.side), start_timeout_s=120.0
    ) as p:
        p.warm_up()
        yield p


def test_a_crashed_worker_falls_back_for_its_finger(
    settings: GraspdSettings, pool: WorkerPool
) -> None:
    scene, truth = perceive_shot(settings)
    # Generous budgets (10x): on a loaded machine (a fresh-clone CI run) a late job of another
    # finger fell back too, which is the planner working, not what this test is about.
    planner = make_planner(settings, roomy=True, pool=pool, job_fn=pool_jobs.finger_job_crashing)
    before = pool.stats.replaced
    plan = planner.plan(scene, planner.model.neutral())
    assert plan.ok, plan.reason
    assert plan.fingers["index"].source == "fallback"
    assert any("index" in n and "crashed" in n for n in plan.notes), plan.notes
    sources = {f: plan.fingers[f].source for f in ("thumb", "middle", "ring")}
    assert set(sources.values()) == {"sweep"}, (sources, plan.notes)
    assert pool.stats.replaced == before + 1  # the dead worker was replaced
    check_against_truth(planner, plan, truth["objects"][0])


def test_a_failed_job_on_a_shapeless_object_falls_back_to_the_completed_points(
    settings: GraspdSettings,
) -> None:
    """No primitive fits the bunny (kind "none"), so the failed finger is re-planned against
    the measured points and their mirror image, as the whole-hand fallback does: a finger's
    failure on a free-form mesh is not a planning error (it was one: a stall during a closing
    left the fingers hiding a cylinder, and the replan died on "no surface for a primitive")."""
    from planning.finger_jobs import FingerJob, FingerOutcome, WorkerState, run_finger_job

    def index_raises(state: WorkerState, job: FingerJob, clock=time.perf_counter) -> FingerOutcome:
        if job.finger == "index":
            raise RuntimeError("a bug in the index finger's job")
        return run_finger_job(state, job, clock)

    scene, truth = perceive_shot(settings, objects=("bunny.obj@0.039",))
    assert scene.target.primitive_hand.kind == "none"
    # Generous budgets (10x): a loaded machine must not make this a planning timeout.
    planner = make_planner(settings, roomy=True, job_fn=index_raises)
    plan = planner.plan(scene, planner.model.neutral())
    assert plan.ok, plan.reason
    assert any("index" in n and "raised" in n for n in plan.notes), plan.notes
    assert plan.fingers["index"].source in ("fallback", "open")
    # No planned contact inside the mesh: the true mesh (pybullet_data's file at the spec's
    # scale, posed by the simulator's truth) measured by open3d's signed distance.
    obj = truth["objects"][0]
    contacts = np.array([fp.contact_hand for fp in plan.fingers.values() if fp.touching])
    assert len(contacts) >= 2
    sdf = mesh_sdf(obj["shape"]["path"], 0.039, np.asarray(obj["hand_T_obj"]), contacts)
    assert np.all(sdf >= -SEEN_CONTACT_TOL_M), sdf
    assert np.all(sdf <= 0.02), sdf  # and on the object, not in the air beside it


def mesh_sdf(path: str, scale: float, hand_T_obj: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of hand-frame points to a scaled mesh file."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(path)
    mesh.scale(scale, center=np.zeros(3))
    mesh.transform(hand_T_obj)
    rays = o3d.t.geometry.RaycastingScene()
    rays.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    query = o3d.core.Tensor(points.astype(np.float32))
    return rays.compute_signed_distance(query).numpy().astype(np.float64)


def test_a_hung_worker_costs_only_its_finger_which_falls_back(
    settings: GraspdSettings, pool: WorkerPool
) -> None:
    scene, truth = perceive_shot(settings)
    # Generous budgets (10x the configured ones): a hang must end at the deadline, not later.
    planner = make_planner(settings, roomy=True, pool=pool, job_fn=pool_jobs.finger_job_hanging)
    plan = planner.plan(scene, planner.model.neutral())
    assert plan.ok, plan.reason
    assert plan.fingers["thumb"].source == "fallback"
    assert any("thumb" in n and "timeout" in n for n in plan.notes), plan.notes
    check_against_truth(planner, plan, truth["objects"][0])
    # The hung worker was given up on, not waited for; once past the pool's hang grace (1 s
    # by default) it is replaced, and the pool serves with two workers again.
    replaced = pool.stats.replaced
    time.sleep(1.2)
    pool.poll()
    assert pool.stats.replaced == replaced + 1
    assert len(pool.worker_pids()) == 2
