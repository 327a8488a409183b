"""Grip control on hand-made hand states: closing to contact, holding with force past the
contact, slip tightening within the strongest level, faults weakening (never opening)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from config import load_settings, urdf_path
from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.types import HandState, JointFault
from planning.hand_model import HandModel
from service.control.grip import CLOSING_JOINT, GripController, Phase

SETTINGS = load_settings(env={})
GRIP = SETTINGS.grip
MODEL = HandModel.from_urdf(urdf_path("left"))
LO, HI = MODEL.lower_act, MODEL.upper_act
Q_GRASP = LO + np.array([0.0, 0.9, 0.0, 0.3, 0.35, 0.3, 0.25]) * (HI - LO)
USED = ("thumb", "index", "middle", "ring")  # the pinky is left open by this plan
FORCE = GRIP.levels_n["medium"]


_STAMPS = itertools.count(1)


def state(
    q: np.ndarray, contact=(0, 0, 0, 0, 0), faults=None, stamp_ns: int | None = None
) -> HandState:
    """A hand state, by default a new one (its own stamp) each call, as the hand sends them."""
    return HandState(
        stamp_ns=next(_STAMPS) if stamp_ns is None else stamp_ns,
        positions_rad=np.array(q, dtype=float),
        velocities_rad_s=np.zeros(7),
        joint_names=ACTUATED_JOINTS,
        full_positions_rad=np.array(q, dtype=float),
        full_velocities_rad_s=np.zeros(7),
        contact_n=np.array(contact, dtype=float),
        faults=faults or (JointFault.NONE,) * 7,
    )


def closing() -> GripController:
    g = GripController(GRIP, LO, HI)
    g.close(Q_GRASP, USED, FORCE)
    return g


def test_closing_aims_past_the_planned_touch_with_the_force_limit() -> None:
    out = closing().update(state(Q_GRASP - 0.2))
    for f in FINGERS:
        j = CLOSING_JOINT[f]
        if f in USED:
            assert out.targets_rad[j] == pytest.approx(min(Q_GRASP[j] + GRIP.reach_rad, HI[j]))
            assert out.force_n[FINGERS.index(f)] == FORCE
        else:
            assert out.targets_rad[j] == pytest.approx(Q_GRASP[j])  # left as planned (open)
    assert not out.holding


def test_no_target_goes_past_the_plans_limit_closing_pressing_or_tightening() -> None:
    """The plan bounds each finger short of the table (`GraspPlan.close_limit_rad`): the
    reach past the touch, the press past the contact, a slip's and a tighten's step all stop
    there. Without a limit the reach is the configured reach_rad."""
    limit = HI.copy()
    j = CLOSING_JOINT["thumb"]
    limit[j] = Q_GRASP[j] + 0.1  # the table 0.1 rad past the planned touch
    g = GripController(GRIP, LO, HI)
    g.close(Q_GRASP, USED, FORCE, limit)
    out = g.update(state(Q_GRASP - 0.2))
    assert out.targets_rad[j] == pytest.approx(limit[j])
    contact = [3.0 if f in USED else 0.0 for f in FINGERS]
    out = g.update(state(limit, contact))  # it felt something at the limit: the press
    assert out.targets_rad[j] <= limit[j] + 1e-12
    for _ in range(GRIP.slip_ticks + 1):
        out = g.update(state(limit, (0, 3.0, 3.0, 3.0, 0)))  # the thumb slips
    g.tighten()
    assert g.update(state(limit, contact)).targets_rad[j] <= limit[j] + 1e-12
    free = closing().update(state(Q_GRASP - 0.2))
    assert free.targets_rad[j] == pytest.approx(min(Q_GRASP[j] + GRIP.reach_rad, HI[j]))
    with pytest.raises(ValueError, match="limit_rad"):
        GripController(GRIP, LO, HI).close(Q_GRASP, USED, FORCE, np.full(7, np.nan))


def test_contact_anchors_the_press_where_the_finger_felt_it() -> None:
    g = closing()
    felt = Q_GRASP.copy()
    j = CLOSING_JOINT["index"]
    felt[j] -= 0.1  # the object is 0.1 rad nearer than planned
    contact = [0.0] * 5
    contact[FINGERS.index("index")] = GRIP.contact_threshold_n
    out = g.update(state(felt, contact))
    assert g.phase("index") == Phase.HOLDING and any("index: contact" in e for e in out.events)
    assert out.targets_rad[j] == pytest.approx(felt[j] + GRIP.press_rad)
    assert g.phase("middle") == Phase.CLOSING


def test_holding_when_every_finger_of_the_grasp_touches() -> None:
    g = closing()
    contact = [1.0 if f in USED else 0.0 for f in FINGERS]
    out = g.update(state(Q_GRASP, contact))
    assert out.holding
    assert g.phase("pinky") == Phase.IDLE


def test_a_slip_tightens_within_the_strongest_level_and_is_reported_once() -> None:
    g = closing()
    touching = [1.0 if f in USED else 0.0 for f in FINGERS]
    g.update(state(Q_GRASP, touching))
    lost = list(touching)
    lost[FINGERS.index("middle")] = 0.0
    outs = [g.update(state(Q_GRASP, lost)) for _ in range(GRIP.slip_ticks)]
    slips = [e for o in outs for e in o.events if "slip" in e]
    assert len(slips) == 1 and slips[0].startswith("middle")
    k = FINGERS.index("middle")
    assert outs[-1].force_n[k] == pytest.approx(FORCE + GRIP.slip_step_n)
    # Repeated slips never pass the strongest level.
    for _ in range(50):
        g.update(state(Q_GRASP, touching))
        for _ in range(GRIP.slip_ticks):
            out = g.update(state(Q_GRASP, lost))
    assert out.force_n[k] == pytest.approx(max(GRIP.levels_n.values()))


def test_an_over_current_fault_weakens_the_finger_but_never_opens_it() -> None:
    g = closing()
    touching = [1.0 if f in USED else 0.0 for f in FINGERS]
    before = g.update(state(Q_GRASP, touching))
    faults = [JointFault.NONE] * 7
    faults[CLOSING_JOINT["ring"]] = JointFault.OVER_CURRENT
    out = g.update(state(Q_GRASP, touching, tuple(faults)))
    k = FINGERS.index("ring")
    assert out.force_n[k] == pytest.approx(FORCE * GRIP.fault_force_scale) and out.force_n[k] > 0
    assert np.allclose(out.targets_rad, before.targets_rad)  # the grip stays where it was
    assert any("ring: joint fault" in e for e in out.events)
    cleared = g.update(state(Q_GRASP, touching))
    assert cleared.force_n[k] == pytest.approx(FORCE)


def test_misuse_is_refused() -> None:
    g = GripController(GRIP, LO, HI)
    with pytest.raises(RuntimeError, match="close"):
        g.update(state(Q_GRASP))
    with pytest.raises(ValueError, match="force"):
        g.close(Q_GRASP, USED, float("nan"))
    with pytest.raises(ValueError, match="unknown"):
        g.close(Q_GRASP, ("wrist",), FORCE)


def test_resume_holds_the_touching_fingers_where_they_are_and_moves_no_other() -> None:
    q = LO + np.array([0.1, 0.8, 0.2, 0.5, 0.5, 0.4, 0.1]) * (HI - LO)
    g = GripController(GRIP, LO, HI)
    held = g.resume(state(q, contact=(6, 5, 4, 0.0, 0.0)), FORCE)
    assert held == ("thumb", "index", "middle")
    out = g.update(state(q, contact=(6, 5, 4, 0.0, 0.0)))
    assert out.holding
    for f in FINGERS:
        j = CLOSING_JOINT[f]
        expect = min(q[j] + GRIP.press_rad, HI[j]) if f in held else q[j]
        assert out.targets_rad[j] == pytest.approx(expect)  # pressing on, never opening
    # The joints that are no finger's closing joint stay exactly where they are measured.
    others = [i for i in range(7) if i not in CLOSING_JOINT.values()]
    assert np.allclose(out.targets_rad[others], q[others])
    assert np.all(out.targets_rad >= q - 1e-12)


def test_tighten_raises_every_holding_finger_within_the_strongest_level() -> None:
    g = closing()
    touch = (3.0, 3.0, 3.0, 3.0, 0.0)
    g.update(state(Q_GRASP, contact=touch))
    top = max(GRIP.levels_n.values())
    before = g.update(state(Q_GRASP, contact=touch))
    for _ in range(20):
        lines = g.tighten()
    assert len(lines) == len(USED)
    after = g.update(state(Q_GRASP, contact=touch))
    for f in USED:
        k, j = FINGERS.index(f), CLOSING_JOINT[f]
        assert after.force_n[k] == pytest.approx(top)
        assert after.targets_rad[j] >= before.targets_rad[j]
        assert after.targets_rad[j] <= HI[j]
    assert after.force_n[FINGERS.index("pinky")] == before.force_n[FINGERS.index("pinky")]


def test_a_finger_that_closes_to_its_target_without_contact_missed() -> None:
    g = closing()
    touch = np.array([3.0, 3.0, 3.0, 0.0, 0.0])  # the ring finger finds nothing
    q = Q_GRASP.copy()
    out = g.update(state(q, contact=touch))
    assert not out.holding and not out.failed  # the ring is still on its way
    q[CLOSING_JOINT["ring"]] = out.targets_rad[CLOSING_JOINT["ring"]]  # it got there
    out = g.update(state(q, contact=touch))
    assert g.phase("ring") == Phase.MISSED and any("ring: no contact" in e for e in out.events)
    assert out.holding and not out.failed  # the thumb and two fingers hold


@pytest.mark.parametrize("pinch", [("thumb", "pinky"), ("thumb", "index")])
def test_a_planned_pinch_holds_with_both_fingers_and_never_with_the_thumb_alone(pinch) -> None:
    """The planner's small-object grasp of the thumb and one finger (below min_fingers, 3 in
    all) holds when both press; the thumb alone, or the finger alone, does not."""
    assert GRIP.min_fingers > len(pinch)
    for touching, holds in ((pinch, True), (pinch[:1], False), (pinch[1:], False)):
        g = GripController(GRIP, LO, HI)
        g.close(Q_GRASP, pinch, FORCE)
        q = Q_GRASP.copy()
        for f in pinch:  # both closed as far as they go: closing is over
            q[CLOSING_JOINT[f]] = min(
                Q_GRASP[CLOSING_JOINT[f]] + GRIP.reach_rad, HI[CLOSING_JOINT[f]]
            )
        out = g.update(state(q, [3.0 if f in touching else 0.0 for f in FINGERS]))
        out = g.update(state(q, [3.0 if f in touching else 0.0 for f in FINGERS]))
        assert out.holding == holds, (touching, out)
        assert holds or out.failed.startswith("contact on")
    # A plan naming more fingers still needs min_fingers of them.
    g = closing()
    q = Q_GRASP.copy()
    for f in ("middle", "ring"):  # they closed on air
        q[CLOSING_JOINT[f]] = min(Q_GRASP[CLOSING_JOINT[f]] + GRIP.reach_rad, HI[CLOSING_JOINT[f]])
    out = g.update(state(q, [3.0, 3.0, 0.0, 0.0, 0.0]))
    assert not out.holding and out.failed == "contact on thumb, index only"


def test_fingers_that_felt_the_object_and_lost_it_hold_nothing() -> None:
    """Every finger felt contact, then the object was squeezed out of the grip: the
    contacts fell to zero and the fingers came to rest. That is a failed grip, not holding
    (random_urdfs/629 was declared held with no finger on it). A finger that lost contact
    but still moves presses on: the verdict waits for it. The thumb and one finger still
    feeling it hold; the fingers without the thumb do not."""
    g = closing()
    contact = [3.0 if f in USED else 0.0 for f in FINGERS]
    g.update(state(Q_GRASP, contact))  # all four felt it: holding phase
    for _ in range(GRIP.slip_ticks + 1):
        moving = state(Q_GRASP, (0, 0, 0, 0, 0))
        moving.velocities_rad_s[:] = 1.0  # closing in after the lost object
        out = g.update(moving)
    assert not out.holding and not out.failed  # still pressing on
    for _ in range(2):
        out = g.update(state(Q_GRASP, (0, 0, 0, 0, 0)))  # at rest, nothing felt
    assert not out.holding
    assert out.failed.startswith("no finger in contact; lost on thumb")
    # Contact back on the thumb and the index, the others resting too lightly to feel (the
    # bars of random_urdfs held so): that holds.
    out = g.update(state(Q_GRASP, [3.0, 3.0, 0.0, 0.0, 0.0]))
    assert out.holding and not out.failed
    # The thumb's contact gone, the fingers' kept: nothing opposes them.
    for _ in range(GRIP.slip_ticks + 1):
        out = g.update(state(Q_GRASP, [0.0, 3.0, 3.0, 3.0, 0.0]))
    assert not out.holding and out.failed.startswith("contact on index, middle, ring; lost on")


def test_too_few_fingers_or_a_closing_that_never_ends_fails() -> None:
    g = closing()
    touch = np.array([0.0, 3.0, 0.0, 0.0, 0.0])  # only the index
    for _ in range(GRIP.close_timeout_updates):
        out = g.update(state(Q_GRASP - 0.3, contact=touch))
    assert not out.holding and "index" in out.failed and "still closing" in out.failed
    g = closing()
    q = Q_GRASP.copy()
    for f in USED:
        q[CLOSING_JOINT[f]] = min(Q_GRASP[CLOSING_JOINT[f]] + GRIP.reach_rad, HI[CLOSING_JOINT[f]])
    out = g.update(state(q, contact=(0, 0, 0, 0, 0)))  # everything closed on air
    assert not out.holding and out.failed == "no finger in contact"


def test_a_stalled_hand_state_does_not_count_toward_the_closing_timeout_or_a_slip() -> None:
    """Through a stall the same hand state comes again and again: a closing paused by it does
    not time out, and a holding finger's quiet reading is one reading, not a slip."""
    g = closing()
    touch = np.array([0.0, 3.0, 0.0, 0.0, 0.0])  # the index touches, the others still close
    frozen = state(Q_GRASP - 0.3, contact=touch, stamp_ns=10**9)
    for _ in range(2 * GRIP.close_timeout_updates):
        out = g.update(frozen)
    assert not out.failed and not out.holding and not any("slip" in e for e in out.events)
    assert g.phase("index") == Phase.HOLDING
    lost = state(Q_GRASP - 0.3, contact=np.zeros(5), stamp_ns=2 * 10**9)
    events = [e for _ in range(3 * GRIP.slip_ticks) for e in g.update(lost).events]
    assert not any("slip" in e for e in events)  # one state, however often it is read
    # Fresh states count again: the closing ends in its timeout.
    for _ in range(GRIP.close_timeout_updates):
        out = g.update(state(Q_GRASP - 0.3, contact=touch))
    assert out.failed and "still closing" in out.failed
