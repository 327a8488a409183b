"""The supervisor's modes and watchdog on hand-made inputs: the safety rules (only release
opens; grasp refused while holding; faults hold), the replanning policy (relaxation 1 then 2,
at most max_replans), late plans and a moving object replanned, out of reach not retried."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from config import load_settings
from planning.grasp_types import NoFeasibleGrasp, OutOfReach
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


def scene(centre=(0.05, 0.0, 0.14)):
    return SimpleNamespace(target=SimpleNamespace(centre_hand=np.array(centre)))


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
    _, fingers, force = grip.data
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


def test_failed_plans_are_retried_with_more_relaxation_then_given_up() -> None:
    s = sup()
    data = to_planning(s)
    relaxations = [data["relaxation"]]
    failure = NoFeasibleGrasp("nothing fits")
    for k in range(SUP.max_replans):
        acts = s.on_plan(data["attempt"], failure, (2 + k) * MS)
        (p,) = [a for a in acts if a.kind == "plan"]
        data = p.data
        relaxations.append(data["relaxation"])
    assert relaxations == [0, 1, 2, 2][: SUP.max_replans + 1]
    acts = s.on_plan(data["attempt"], failure, 10 * MS)
    assert s.mode == Mode.IDLE and "hold" in kinds(acts) and "open" not in kinds(acts)
    assert any(a.kind == "event" and a.data["event"] == "gave_up" for a in acts)


def test_out_of_reach_is_reported_with_the_offset_not_retried() -> None:
    s = sup()
    data = to_planning(s)
    acts = s.on_plan(data["attempt"], OutOfReach("move", offset_m=(0.03, 0.0, 0.05)), 2 * MS)
    assert s.mode == Mode.IDLE and "plan" not in kinds(acts)
    (e,) = [a.data for a in acts if a.kind == "event"]
    assert e["event"] == "out_of_reach" and e["offset_m"] == [0.03, 0.0, 0.05]


def test_a_late_plan_is_replaced_and_its_answer_ignored() -> None:
    s = sup()
    data = to_planning(s)
    late = int(SUP.plan_late_ms * MS) + 2 * MS
    acts = s.on_tick(late)
    (p,) = [a for a in acts if a.kind == "plan"]
    assert p.data["attempt"] == data["attempt"] + 1
    assert s.on_plan(data["attempt"], plan(), late + MS) == []  # the old attempt's answer
    assert s.mode == Mode.PLANNING


def test_the_object_moving_during_the_approach_replans() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    assert s.on_scene(scene((0.05, 0.0, 0.14 + SUP.moved_bound_m / 2)), 3 * MS) == []
    acts = s.on_scene(scene((0.05, 0.0, 0.14 + 2 * SUP.moved_bound_m)), 4 * MS)
    assert kinds(acts)[:2] == ["hold", "plan"] and s.mode == Mode.PLANNING


def test_a_halt_on_the_tracking_bound_replans_and_a_hand_fault_holds() -> None:
    s = sup()
    data = to_planning(s)
    s.on_plan(data["attempt"], plan(), 2 * MS)
    acts = s.on_control(event(EventKind.TRACKING_ERROR, "joint 3"), 3 * MS)
    assert "plan" in kinds(acts) and s.mode == Mode.PLANNING
    acts = s.on_control(event(EventKind.HAND_FAULT, "index: OVER_CURRENT"), 4 * MS)
    assert s.mode == Mode.FAULT and "hold" in kinds(acts) and "open" not in kinds(acts)
    with pytest.raises(ApiError):
        s.on_command(command("grasp"), 5 * MS)
    s.on_command(command("stop"), 6 * MS)  # acknowledged: idle, still holding where it is
    assert s.mode == Mode.IDLE and s.status()["fault"] is None


def test_status_and_a_planned_wrist() -> None:
    s = sup()
    assert s.on_command(command("status"), 0)[0]["mode"] == "idle"
    s.on_scene(scene(), 0)
    _, acts = s.on_command(command("grasp", wrist="planned"), MS)
    (p,) = [a for a in acts if a.kind == "plan"]
    acts = s.on_plan(p.data["attempt"], plan("planned"), 2 * MS)
    assert kinds(acts)[-2:] == ["wrist", "follow"]
