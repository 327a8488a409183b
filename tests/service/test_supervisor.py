"""The supervisor's modes and watchdog on hand-made inputs: the safety rules (only release
opens; grasp refused while holding; faults hold), the replanning policy (relaxation 1 then 2,
at most max_replans), late plans and a moving object replanned, out of reach not retried."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from config import load_settings
from planning.grasp_types import NoFeasibleGrasp, OutOfReach, PlanningTimeout
from service.api import ApiError, limits_from, parse_command
from service.control.grip import GripOutput
from service.control.loop import ControlEvent, EventKind
from service.supervisor import Mode, Supervisor

SETTINGS = load_settings(env={})
SUP = SETTINGS.supervisor
LO, HI = np.zeros(7), np.full(7, 1.3)
LIMITS = limits_from(SETTINGS, LO, HI)
MS = 1_000_000


def command(verb: str, **body):
    return parse_command(verb, json.dumps({"v": 1, **body}), LIMITS)


def scene(centre=(0.05, 0.0, 0.14), stamp_ns=None, seed=None):
    """A perceived scene as the supervisor sees it; the stamp defaults to its arrival."""
    out = SimpleNamespace(target=SimpleNamespace(centre_hand=np.array(centre)), seed_pixel=seed)
    if stamp_ns is not None:
        out.stamp_ns = stamp_ns
    return out


def plan(wrist="fixed"):
    fingers = {
        f: SimpleNamespace(touching=f != "pinky", contact_hand=np.zeros(3))
        for f in ("thumb", "index", "middle", "ring", "pinky")
    }
    return SimpleNamespace(
        ok=True,
        mode="planned",
        wrist=wrist,
        timings_ms={"total": 30.0},
        thumb_path=np.zeros((2, 7)),
        q_grasp=np.full(7, 0.5),
        wrist_path=np.tile(np.eye(4), (3, 1, 1)),
        fingers=fingers,
    )


def kinds(actions) -> list[str]:
    return [a.kind for a in actions]


def sup() -> Supervisor:
    return Supervisor(SUP, LO.copy())


def event(kind: EventKind, detail: str = "") -> ControlEvent:
    return ControlEvent(kind, 0, detail)


def to_planning(s: Supervisor, t: int = 0):
    s.on_scene(scene(), t)
    reply, acts = s.on_command(command("grasp", id="g1", force="firm"), t + MS)
    assert reply["mode"] == "planning" and s.mode == Mode.PLANNING
    (p,) = [a for a in acts if a.kind == "plan"]
    return p.data


def test_a_grasp_runs_through_every_mode_to_holding() -> None:
    s = sup()
    data = to_planning(s)
    assert data["relaxation"] == 0 and data["wrist"] == "fixed"
    acts = s.on_plan(data["attempt"], plan(), 2 * MS)
    assert s.mode == Mode.APPROACHING and "follow" in kinds(acts)
    acts = s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    (grip,) = [a for a in acts if a.kind == "grip"]
    _, fingers, force, _ = grip.data
    assert "pinky" not in fingers and force == SETTINGS.grip.levels_n["firm"]
    assert s.mode == Mode.CLOSING
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), ("thumb: contact 3 N",), False), 4 * MS)
    assert s.mode == Mode.CLOSING
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), True), 5 * MS)
    assert s.mode == Mode.HOLDING and s.command_id == "g1"


def test_a_stale_scene_waits_for_the_next_one() -> None:
    s = sup()
    s.on_scene(scene(), 0)
    late = int(SUP.scene_fresh_ms * MS) + 1
    reply, acts = s.on_command(command("grasp"), late)
    assert reply["mode"] == "perceiving" and "plan" not in kinds(acts)
    assert "plan" in kinds(s.on_scene(scene(), late + MS))


def test_holding_refuses_grasp_and_preshape_and_only_release_opens() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), True), 4 * MS)
    for verb, body in (("grasp", {}), ("preshape", {"actuated_rad": {"index_mcp_pitch": 0.1}})):
        with pytest.raises(ApiError) as err:
            s.on_command(command(verb, **body), 5 * MS)
        assert err.value.code == "wrong_state"
        assert s.mode == Mode.HOLDING
    _, acts = s.on_command(command("stop"), 6 * MS)
    assert s.mode == Mode.HOLDING and "open" not in kinds(acts)  # stop keeps the grip
    _, acts = s.on_command(command("release"), 7 * MS)
    assert "open" in kinds(acts) and s.mode == Mode.RELEASING
    s.on_control(event(EventKind.TARGET_REACHED), 8 * MS)
    assert s.mode == Mode.IDLE


def test_failed_plans_are_retried_with_more_relaxation_on_new_scenes_then_given_up() -> None:
    s = sup()
    data = to_planning(s)
    relaxations = [data["relaxation"]]
    failure = NoFeasibleGrasp("nothing fits")
    for k in range(SUP.max_replans):
        t = (2 + 2 * k) * MS
        acts = s.on_plan(data["attempt"], failure, t)
        # The scene it failed on is not tried again: the next one is.
        assert "plan" not in kinds(acts) and s.mode == Mode.PERCEIVING
        (p,) = [a for a in s.on_scene(scene(), t + MS) if a.kind == "plan"]
        data = p.data
        relaxations.append(data["relaxation"])
    assert relaxations == [0, 1, 2, 2][: SUP.max_replans + 1]
    acts = s.on_plan(data["attempt"], failure, 20 * MS)
    assert s.mode == Mode.IDLE and "hold" in kinds(acts) and "open" not in kinds(acts)
    (gave_up,) = [a.data for a in acts if a.kind == "event" and a.data["event"] == "gave_up"]
    assert gave_up["id"] == "g1"  # a waiting client hears the end of its own grasp


def test_a_grasp_given_up_after_its_fingers_moved_says_to_release_first() -> None:
    """A grasp that gives up with its fingers where a halted approach left them (they may
    rest on the object) says `release_first`, as the out-of-reach advice does; one that gave
    up before any finger moved, and one asked after a release, do not. Nothing opens."""
    failure = NoFeasibleGrasp("nothing fits")

    def give_up(s: Supervisor, data: dict, t: int, moved: bool) -> dict:
        for k in range(SUP.max_replans + 1):
            if moved and k == 0:  # the first plan's approach starts and halts on a touch
                s.on_plan(data["attempt"], plan(), t)
                acts = s.on_control(event(EventKind.UNEXPECTED_CONTACT, "thumb"), t + MS)
            else:
                acts = s.on_plan(data["attempt"], failure, t)
            if k < SUP.max_replans:
                (p,) = [a for a in [*acts, *s.on_scene(scene(), t + 2 * MS)] if a.kind == "plan"]
                data = p.data
            t += 3 * MS
        assert s.mode == Mode.IDLE and "open" not in kinds(acts)
        (e,) = [a.data for a in acts if a.kind == "event" and a.data["event"] == "gave_up"]
        return e

    s = sup()
    assert give_up(s, to_planning(s), 2 * MS, moved=False)["release_first"] is False
    s = sup()
    assert give_up(s, to_planning(s), 2 * MS, moved=True)["release_first"] is True
    s.on_command(command("release"), 40 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 41 * MS)
    assert s.mode == Mode.IDLE
    assert give_up(s, to_planning(s, 42 * MS), 44 * MS, moved=False)["release_first"] is False


def test_out_of_reach_is_reported_with_the_offset_not_retried() -> None:
    s = sup()
    data = to_planning(s)
    acts = s.on_plan(data["attempt"], OutOfReach("move", offset_m=(0.03, 0.0, 0.05)), 2 * MS)
    assert s.mode == Mode.IDLE and "plan" not in kinds(acts)
    (e,) = [a.data for a in acts if a.kind == "event"]
    assert e["event"] == "out_of_reach" and e["offset_m"] == [0.03, 0.0, 0.05]


def test_out_of_reach_says_to_release_first_once_the_fingers_have_moved() -> None:
    """Only `release` opens the hand. After an approach that halted on the object (its
    fingers may rest on it), the advice to move the hand says to release first; after the
    release, a new grasp's advice does not (the guided person of random_urdfs/394 dragged
    the object 6 cm when it moved a hand still closed on it)."""
    far = OutOfReach("move", offset_m=(0.03, 0.0, 0.05))

    def out_of_reach(acts) -> dict:
        (e,) = [a.data for a in acts if a.kind == "event" and a.data["event"] == "out_of_reach"]
        return e

    s = sup()
    data = to_planning(s)
    assert out_of_reach(s.on_plan(data["attempt"], far, 2 * MS))["release_first"] is False
    data = to_planning(s, 3 * MS)
    s.on_plan(data["attempt"], plan(), 5 * MS)  # the approach starts: the fingers move
    s.on_control(event(EventKind.UNEXPECTED_CONTACT, "index"), 6 * MS)
    (p,) = [a for a in s.on_scene(scene(), 7 * MS) if a.kind == "plan"]
    assert out_of_reach(s.on_plan(p.data["attempt"], far, 8 * MS))["release_first"] is True
    # Still closed: a new grasp that is out of reach at once says so again.
    data = to_planning(s, 9 * MS)
    assert out_of_reach(s.on_plan(data["attempt"], far, 11 * MS))["release_first"] is True
    s.on_command(command("release"), 12 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 13 * MS)
    assert s.mode == Mode.IDLE
    data = to_planning(s, 14 * MS)
    assert out_of_reach(s.on_plan(data["attempt"], far, 16 * MS))["release_first"] is False


def test_a_late_plan_is_replaced_and_its_answer_ignored() -> None:
    s = sup()
    data = to_planning(s)
    late = int(SUP.plan_late_ms * MS) + 2 * MS
    s.on_scene(scene(), late - MS)  # a newer scene than the one planned on
    acts = s.on_tick(late)
    (p,) = [a for a in acts if a.kind == "plan"]
    assert p.data["attempt"] == data["attempt"] + 1
    assert s.on_plan(data["attempt"], plan(), late + MS) == []  # the old attempt's answer
    assert s.mode == Mode.PLANNING


def test_a_late_plan_with_no_newer_scene_waits_for_the_next_one() -> None:
    """The watchdog fires, but the latest scene is the one planned on: the replan waits for
    the next scene, and names the late plan as its reason (a CI run took this path)."""
    s = sup()
    data = to_planning(s)
    late = int(SUP.plan_late_ms * MS) + 2 * MS
    acts = s.on_tick(late)
    assert "plan" not in kinds(acts) and s.mode == Mode.PERCEIVING
    (e,) = [a.data for a in acts if a.kind == "event"]
    assert e["event"] == "replanning on the next scene" and e["why"] == "the plan is late"
    acts = s.on_scene(scene(), late + MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    assert p.data["attempt"] == data["attempt"] + 1
    assert s.on_plan(data["attempt"], plan(), late + 2 * MS) == []  # the old attempt's answer


def test_the_plan_clock_stops_while_no_planner_has_it() -> None:
    s = sup()
    to_planning(s)
    late = int(SUP.plan_late_ms * MS) * 5
    assert s.on_tick(late, planner_up=False) == []  # a restarting planner is not late
    assert s.on_tick(late + int(SUP.plan_late_ms * MS) // 2) == []
    s.on_scene(scene(), late + int(SUP.plan_late_ms * MS))  # fresh when the plan is late
    assert "plan" in kinds(s.on_tick(late + int(SUP.plan_late_ms * MS) + 2 * MS))


def test_the_object_moving_during_the_approach_replans() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    assert s.on_scene(scene((0.05, 0.0, 0.14 + SUP.moved_bound_m / 2)), 3 * MS) == []
    away = (0.05, 0.0, 0.14 + 2 * SUP.moved_bound_m)
    t = 4
    for _ in range(SUP.moved_frames - 1):
        assert s.on_scene(scene(away), t * MS) == [] and s.mode == Mode.APPROACHING
        t += 1
    acts = s.on_scene(scene(away), t * MS)
    assert kinds(acts)[:2] == ["hold", "plan"] and s.mode == Mode.PLANNING


def test_a_centre_that_flips_between_two_fits_is_not_a_moving_object() -> None:
    """Frame by frame, the perceived centre alternates between the plan's and one 3 cm off
    (random_urdfs/629 standing still): the approach goes on."""
    assert SUP.moved_frames >= 2
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    for k in range(10):
        centre = (0.05, 0.0, 0.14 + (0.03 if k % 2 == 0 else 0.0))
        assert s.on_scene(scene(centre), (3 + k) * MS) == [] and s.mode == Mode.APPROACHING


def test_the_world_frame_decides_when_the_wrist_moves() -> None:
    """A planned wrist moves the hand: the object shifts in the hand frame, not the world."""
    s = sup()
    first = scene()
    first.target.centre_world = np.array([0.14, -0.05, 0.06])
    s.on_scene(first, 0)
    _, acts = s.on_command(command("grasp", wrist="planned"), MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    s.on_plan(p.data["attempt"], plan("planned"), 2 * MS)
    moved_hand = scene((0.05, 0.05, 0.14))
    moved_hand.target.centre_world = np.array([0.142, -0.05, 0.06])
    assert s.on_scene(moved_hand, 3 * MS) == [] and s.mode == Mode.APPROACHING


def test_execution_halts_replan_and_a_hand_fault_holds() -> None:
    for halt in (EventKind.TRACKING_ERROR, EventKind.UNEXPECTED_CONTACT):
        s = sup()
        data = to_planning(s)
        s.on_plan(data["attempt"], plan(), 2 * MS)
        acts = s.on_control(event(halt, "joint 3"), 3 * MS)
        assert s.mode == Mode.PERCEIVING and "open" not in kinds(acts)
        assert "plan" in kinds(s.on_scene(scene(), 4 * MS)) and s.mode == Mode.PLANNING
    acts = s.on_control(event(EventKind.HAND_FAULT, "index: OVER_CURRENT"), 5 * MS)
    assert s.mode == Mode.FAULT and "hold" in kinds(acts) and "open" not in kinds(acts)
    with pytest.raises(ApiError):
        s.on_command(command("grasp"), 6 * MS)
    _, acts = s.on_command(command("stop"), 7 * MS)  # acknowledged: idle, holding where it is
    assert s.mode == Mode.IDLE and s.status()["fault"] is None and "open" not in kinds(acts)
    assert "acknowledge" in kinds(acts)


def test_a_planned_wrist_moves_after_the_preshape_then_the_hand_closes() -> None:
    s = sup()
    assert s.on_command(command("status"), 0)[0]["mode"] == "idle"
    s.on_scene(scene(), 0)
    _, acts = s.on_command(command("grasp", wrist="planned"), MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    acts = s.on_plan(p.data["attempt"], plan("planned"), 2 * MS)
    (follow,) = [a.data for a in acts if a.kind == "follow"]
    assert follow["guard"] and "wrist" not in kinds(acts)
    acts = s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    assert "wrist" in kinds(acts) and "grip" not in kinds(acts)
    (wrist,) = [a.data for a in acts if a.kind == "wrist"]
    assert s.on_wrist(True, "", 4 * MS, wrist["attempt"] - 1) == []  # an older attempt's
    assert "grip" in kinds(s.on_wrist(True, "", 4 * MS, wrist["attempt"]))
    assert s.mode == Mode.CLOSING


def test_a_wrist_that_stops_replans() -> None:
    s = sup()
    s.on_scene(scene(), 0)
    _, acts = s.on_command(command("grasp", wrist="planned"), MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    s.on_plan(p.data["attempt"], plan("planned"), 2 * MS)
    acts = s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    (wrist,) = [a.data for a in acts if a.kind == "wrist"]
    acts = s.on_wrist(False, "waypoint 2 not reached", 4 * MS, wrist["attempt"])
    assert kinds(acts)[0] == "hold" and s.mode == Mode.PERCEIVING


def test_a_seed_pixel_waits_for_a_scene_perceived_with_it() -> None:
    s = sup()
    s.on_scene(scene(), 0)  # perceived without a seed
    _, acts = s.on_command(command("grasp", seed_pixel=[320, 240]), MS)
    assert s.mode == Mode.PERCEIVING and [a.data for a in acts if a.kind == "seed"] == [(320, 240)]
    assert s.on_scene(scene(), 2 * MS) == []
    assert "plan" in kinds(s.on_scene(scene(seed=(320, 240)), 3 * MS))


def to_holding(s: Supervisor) -> None:
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), True), 4 * MS)
    assert s.mode == Mode.HOLDING


def test_slip_seen_by_perception_tightens_after_several_frames() -> None:
    s = sup()
    to_holding(s)
    t = 5 * MS
    assert s.on_scene(scene((0.05, 0.0, 0.14)), t) == []  # the reference, hand closed
    far = (0.05, 0.0, 0.14 - 2 * SUP.slip_bound_m)
    for k in range(SUP.slip_frames - 1):
        assert s.on_scene(scene(far), t + (k + 1) * MS) == []  # one frame is no evidence
    acts = s.on_scene(scene(far), t + SUP.slip_frames * MS)
    assert kinds(acts)[0] == "tighten" and s.mode == Mode.HOLDING
    assert s.on_scene(SimpleNamespace(target=None), t + 20 * MS) == []  # hidden: no evidence


def test_stop_and_release_events_carry_the_ids_waiters_need() -> None:
    s = sup()
    to_planning(s)
    _, acts = s.on_command(command("stop", id="s1"), 2 * MS)
    (stopped,) = [a.data for a in acts if a.kind == "event"]
    assert stopped["event"] == "stopped" and stopped["id"] == "g1" and stopped["by"] == "s1"
    to_holding(s)
    _, acts = s.on_command(command("release", id="r1"), 10 * MS)
    assert s.mode == Mode.RELEASING
    (released,) = [a.data for a in s.on_control(event(EventKind.TARGET_REACHED), 11 * MS)]
    assert released["event"] == "released" and released["id"] == "r1" and s.mode == Mode.IDLE


def test_resume_and_a_lost_device() -> None:
    s = sup()
    acts = s.on_resume(("thumb", "index"))
    assert s.mode == Mode.HOLDING and acts[0].data["resumed"]
    acts = s.on_device("simulator", False, "exit code -9", MS)
    assert s.mode == Mode.FAULT and "hold" in kinds(acts) and "open" not in kinds(acts)
    assert s.on_device("simulator", True, "restarted", 2 * MS)[0].data["event"] == "device_back"
    assert s.mode == Mode.FAULT  # the person acknowledges: stop or release


def test_a_stall_of_the_hand_state_recovers_in_place_but_a_new_device_waits() -> None:
    stale = event(EventKind.STALE_STATE, "no new hand state for 201 ms")
    s = sup()
    to_holding(s)
    assert "open" not in kinds(s.on_control(stale, 10 * MS)) and s.mode == Mode.FAULT
    acts = s.on_control(event(EventKind.STATE_BACK, "in place"), 11 * MS)
    assert s.mode == Mode.HOLDING and "acknowledge" in kinds(acts) and "open" not in kinds(acts)
    # Mid-approach, the halted motion is planned again once the state is back.
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(stale, 3 * MS)
    s.on_control(event(EventKind.STATE_BACK, "in place"), 4 * MS)
    assert s.mode == Mode.PERCEIVING
    assert "plan" in kinds(s.on_scene(scene(), 5 * MS))
    # Mid-closing, the closing goes on: no new plan from a scene the fingers hide.
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    assert s.mode == Mode.CLOSING
    s.on_control(stale, 4 * MS)
    acts = s.on_control(event(EventKind.STATE_BACK, "in place"), 5 * MS)
    assert s.mode == Mode.CLOSING and kinds(acts) == ["acknowledge", "event"]
    assert s.on_scene(scene(), 6 * MS) == []
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), True), 7 * MS)
    assert s.mode == Mode.HOLDING
    # Waiting for a scene, it waits on, and nothing is counted.
    s = sup()
    s.on_command(command("grasp"), MS)
    assert s.mode == Mode.PERCEIVING
    s.on_control(stale, 2 * MS)
    acts = s.on_control(event(EventKind.STATE_BACK, "in place"), 3 * MS)
    assert s.mode == Mode.PERCEIVING and kinds(acts) == ["acknowledge", "event"]
    assert s.status()["stall_replans"] == 0 and s.status()["replans"] == 0
    assert "plan" in kinds(s.on_scene(scene(), 4 * MS))
    # Back elsewhere (a restarted simulator): the person acknowledges.
    s = sup()
    to_holding(s)
    s.on_control(stale, 10 * MS)
    acts = s.on_control(event(EventKind.STATE_BACK, "rebased: elsewhere"), 11 * MS)
    assert s.mode == Mode.FAULT and kinds(acts) == ["event"]
    s.on_command(command("stop"), 12 * MS)
    assert s.mode == Mode.IDLE


def test_a_stall_in_mid_approach_replans_without_relaxing_and_stalls_have_their_own_cap() -> None:
    """A stall says nothing about the plan: its replan keeps relaxation 0 and does not spend
    the plan's retries; a hand that stalls at every approach still gives up, holding."""
    stale = event(EventKind.STALE_STATE, "no new hand state for 251 ms")
    back = event(EventKind.STATE_BACK, "in place")
    s = sup()
    data = to_planning(s)
    t = 2 * MS
    for k in range(SUP.max_replans):
        s.on_plan(data["attempt"], plan(), t)
        s.on_control(stale, t + MS)
        s.on_control(back, t + 2 * MS)
        (data,) = [a.data for a in s.on_scene(scene(), t + 3 * MS) if a.kind == "plan"]
        assert data["relaxation"] == 0, k
        assert s.status()["replans"] == 0 and s.status()["stall_replans"] == k + 1
        t += 10 * MS
    # A failed plan after them is the first real retry: relaxation 1.
    acts = s.on_plan(data["attempt"], NoFeasibleGrasp("none fits"), t)
    assert s.mode == Mode.PERCEIVING and s.status()["replans"] == 1
    (data,) = [a.data for a in s.on_scene(scene(), t + MS) if a.kind == "plan"]
    assert data["relaxation"] == 1
    # One stall more than max_replans: it gives up, and nothing opens.
    s.on_plan(data["attempt"], plan(), t + 2 * MS)
    s.on_control(stale, t + 3 * MS)
    acts = s.on_control(back, t + 4 * MS)
    assert "gave_up" in [a.data["event"] for a in acts if a.kind == "event"]
    assert "open" not in kinds(acts) and s.mode == Mode.IDLE


def test_an_object_that_leaves_the_grip_while_held_is_said_once_and_the_hand_holds() -> None:
    """Real grip control on hand-made states: holding with the thumb and three fingers, then
    every contact gone and the fingers at rest for `slip_ticks` updates (the object fell out
    of the hand). The person is told once (`grip_lost`, with grip control's why), the hand
    neither opens nor replans, and mode stays holding; contact back on the thumb and a finger
    is told once too (`grip_back`)."""
    from config.o7 import ACTUATED_JOINTS, FINGERS
    from drivers.types import HandState, JointFault
    from service.control.grip import GripController

    grip = GripController(SETTINGS.grip, LO, HI)
    q = LO + 0.4 * (HI - LO)
    grip.close(q, ("thumb", "index", "middle", "ring"), 5.0)
    stamps = iter(range(1, 10**6))

    def update(contact):
        return grip.update(
            HandState(
                stamp_ns=next(stamps),
                positions_rad=q,
                velocities_rad_s=np.zeros(7),
                joint_names=ACTUATED_JOINTS,
                full_positions_rad=q,
                full_velocities_rad_s=np.zeros(7),
                contact_n=np.array(contact, dtype=float),
                faults=(JointFault.NONE,) * 7,
            )
        )

    s = sup()
    to_holding(s)
    held = (3.0, 3.0, 3.0, 3.0, 0.0)
    assert update(held).holding
    said = []
    for k in range(3 * SETTINGS.grip.slip_ticks):
        acts = s.on_grip(update((0.0,) * len(FINGERS)), (10 + k) * MS)
        assert not {"open", "plan", "release"} & set(kinds(acts))
        said += [a.data for a in acts if a.kind == "event" and a.data["event"] == "grip_lost"]
    assert len(said) == 1 and said[0]["detail"].startswith("no finger in contact; lost on")
    assert s.mode == Mode.HOLDING
    back = [a.data["event"] for a in s.on_grip(update(held), 50 * MS) if a.kind == "event"]
    assert back == ["grip_back"] and s.mode == Mode.HOLDING
    assert not [a for a in s.on_grip(update(held), 51 * MS) if a.kind == "event"]


def test_a_failed_grip_plans_again_and_never_opens() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    assert s.mode == Mode.CLOSING
    out = GripOutput(np.zeros(7), np.zeros(5), (), False, "contact on index only")
    acts = s.on_grip(out, 4 * MS)
    assert kinds(acts)[0] == "hold" and "open" not in kinds(acts)
    # A finger the closing left blocked without contact is held where it is (ControlLoop).
    assert acts[0].data == "release_blocked"
    assert s.mode == Mode.PERCEIVING  # the next scene decides the new plan
    assert "plan" in kinds(s.on_scene(scene(), 5 * MS))


def test_a_finger_short_of_its_press_while_a_failed_grip_replans_is_held_not_a_fault() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), False, "contact on pinky only"), 4 * MS)
    assert s.mode == Mode.PERCEIVING
    short = event(EventKind.TRACKING_ERROR, "joints [6] off their command by up to 0.47 rad")
    acts = s.on_control(short, 5 * MS)
    assert (acts[0].kind, acts[0].data) == ("hold", "release_blocked")
    assert acts[1].data["event"] == "held_short" and "0.47" in acts[1].data["detail"]
    assert s.mode == Mode.PERCEIVING  # the replan goes on
    assert "plan" in kinds(s.on_scene(scene(), 6 * MS))
    assert s.on_control(short, 7 * MS)[0].data == "release_blocked" and s.mode == Mode.PLANNING
    # Once that replan moves the hand, the same error while a later replan waits is a fault.
    s.on_plan(s.attempt, plan(), 8 * MS)
    s.on_control(event(EventKind.UNEXPECTED_CONTACT, "contact on thumb"), 9 * MS)
    assert s.mode in (Mode.PERCEIVING, Mode.PLANNING)
    s.on_control(short, 10 * MS)
    assert s.mode == Mode.FAULT
    # So it is before any finger moved (something moved a hand at rest), and after a grasp
    # that was stopped with its fingers on the object and asked again.
    s = sup()
    to_planning(s)
    s.on_control(short, 2 * MS)
    assert s.mode == Mode.FAULT
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)
    s.on_grip(GripOutput(np.zeros(7), np.zeros(5), (), False, "contact on pinky only"), 4 * MS)
    s.on_command(command("stop"), 5 * MS)
    s.on_command(command("grasp", id="g2"), 6 * MS)
    assert s.mode in (Mode.PERCEIVING, Mode.PLANNING)
    s.on_control(short, 7 * MS)
    assert s.mode == Mode.FAULT


def test_a_plan_out_of_time_is_planned_again_at_once_on_the_same_scene() -> None:
    s = sup()
    data = to_planning(s)
    late = PlanningTimeout("out of time", {"total": 90.0}, stage="fingers")
    acts = s.on_plan(data["attempt"], late, 2 * MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    assert p.data["attempt"] == data["attempt"] + 1 and p.data["relaxation"] == 1
    assert p.data["scene"] is data["scene"]


def test_stop_after_a_fault_while_holding_keeps_holding_and_refuses_a_new_grasp() -> None:
    s = sup()
    to_holding(s)
    s.on_control(event(EventKind.HAND_FAULT, "index: OVER_CURRENT"), 10 * MS)
    _, acts = s.on_command(command("stop"), 11 * MS)
    assert s.mode == Mode.HOLDING and "open" not in kinds(acts)
    with pytest.raises(ApiError) as err:
        s.on_command(command("grasp"), 12 * MS)
    assert err.value.code == "wrong_state"


def test_release_and_replans_stop_the_wrist() -> None:
    s = sup()
    s.on_scene(scene(), 0)
    _, acts = s.on_command(command("grasp", wrist="planned"), MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    s.on_plan(p.data["attempt"], plan("planned"), 2 * MS)
    s.on_control(event(EventKind.TARGET_REACHED), 3 * MS)  # the wrist now moves
    acts = s.on_control(event(EventKind.TRACKING_ERROR, "joint 1"), 4 * MS)
    assert "stop_wrist" in kinds(acts)
    _, acts = s.on_command(command("release"), 5 * MS)
    assert kinds(acts)[0] == "stop_wrist" and "open" in kinds(acts)


def test_a_refused_motion_replans_and_a_long_wait_gives_up() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    acts = s.on_control(event(EventKind.COMMAND_REFUSED, "POSITION_LIMITS"), 3 * MS)
    assert kinds(acts)[0] == "hold" and s.mode == Mode.PERCEIVING
    assert s.on_tick(4 * MS) == []
    acts = s.on_tick(4 * MS + int(SUP.give_up_after_ms * MS) + MS)
    (gave_up,) = [a.data for a in acts if a.kind == "event"]
    assert gave_up["event"] == "gave_up" and gave_up["id"] == "g1" and s.mode == Mode.IDLE
    assert "usable scene" in gave_up["reason"] and "open" not in kinds(acts)


def test_an_action_the_daemon_could_not_carry_out_is_a_fault_with_the_grasp_id() -> None:
    s = sup()
    to_planning(s)
    acts = s.on_action_failed("grip", "ValueError: bad")
    (e,) = [a.data for a in acts if a.kind == "event"]
    assert s.mode == Mode.FAULT and e["id"] == "g1" and "hold" in kinds(acts)


def test_a_lost_world_leaves_the_hand_idle_once_acknowledged() -> None:
    s = sup()
    to_holding(s)
    s.on_control(event(EventKind.STALE_STATE, "no new hand state for 201 ms"), 10 * MS)
    s.on_device("simulator", False, "exit code -9", 11 * MS, world_lost=True)
    s.on_control(event(EventKind.STATE_BACK, "in place"), 12 * MS)  # not the old fault: stays
    assert s.mode == Mode.FAULT
    s.on_command(command("stop"), 13 * MS)
    assert s.mode == Mode.IDLE


def test_two_releases_of_one_opening_both_hear_released() -> None:
    s = sup()
    to_holding(s)
    s.on_command(command("release", id="r1"), 10 * MS)
    s.on_command(command("release", id="r2"), 11 * MS)
    acts = s.on_control(event(EventKind.TARGET_REACHED), 12 * MS)
    assert [(a.data["event"], a.data["id"]) for a in acts] == [
        ("released", "r1"),
        ("released", "r2"),
    ]
    assert s.mode == Mode.IDLE
