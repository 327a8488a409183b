"""The trial judge on staged outcomes, the Wilson interval against scipy, and the detection
totals on hand-counted frames: pure, no simulator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from scipy.stats import binomtest

from config import load_settings
from service.eval.detection import FrameOutcome, summarize
from service.eval.judge import FAILURES, Carry, GraspOutcome, Knock, judge, tilt_deg
from service.eval.stats import rate_text, wilson

EVAL = load_settings(env={}).eval
HELD = GraspOutcome(True, target_fingers=("thumb", "index", "middle"))


def carry(displacement_m: np.ndarray, rise_m: float = 0.10, in_hand: bool = True, on_table=False):
    """A track of the object in the hand frame: from (0.05, 0, 0.14) by the displacements."""
    d = np.atleast_2d(displacement_m)
    t = np.linspace(0.0, 6.0, len(d))
    return Carry(t, np.array([0.05, 0.0, 0.14]) + d, rise_m, in_hand, on_table)


def still(n: int = 50) -> np.ndarray:
    return np.zeros((n, 3))


def test_a_grasp_held_still_through_lift_hold_and_shake_is_shaken() -> None:
    v = judge(HELD, carry(still()), carry(still(80)), EVAL)
    assert (v.success, v.failure, v.grade, v.shake_ok) == (True, None, "shaken", True)
    assert v.slip_mm == pytest.approx(0.0)


def test_an_object_that_slipped_3_cm_in_the_hand_fails_as_slipped() -> None:
    track = still()
    track[25:, 1] = 0.03  # it slid 3 cm down the hand (hand y is down in the handshake pose)
    v = judge(HELD, carry(track, rise_m=0.07), None, EVAL)
    assert (v.success, v.failure, v.grade) == (False, "slipped", "grasped")
    assert v.slip_mm == pytest.approx(30.0)


def test_slip_is_the_largest_displacement_not_the_last() -> None:
    track = still()
    track[20, 2] = 0.025  # out and back: it moved 2.5 cm on the way
    assert judge(HELD, carry(track), None, EVAL).failure == "slipped"


def test_just_under_the_slip_bound_holds_and_at_it_fails() -> None:
    bound = EVAL.slip_bound_m
    for d, ok in ((0.999 * bound, True), (bound, False)):
        track = still()
        track[-1, 0] = d
        assert judge(HELD, carry(track), None, EVAL).success is ok


def test_a_dropped_object_fails_as_dropped_wherever_its_track_ends() -> None:
    # Out of the fingers and on the table: dropped, even though the last sample it was seen
    # at in the hand was close to its grip.
    v = judge(HELD, carry(still(), rise_m=0.0, in_hand=False, on_table=True), None, EVAL)
    assert (v.success, v.failure) == (False, "dropped")
    v = judge(HELD, carry(still(), rise_m=0.0, in_hand=True, on_table=True), None, EVAL)
    assert v.failure == "dropped"  # squeezed against the table is not carried


def test_an_object_the_lift_left_on_the_table_says_so() -> None:
    """The grip let go as the hand rose: the object rose 3 mm of the 100 and stayed on the
    table, so the hold's track (which starts after the lift) shows it still. The detail says
    the lift left it behind, not "0 mm from its grip". An object that rose with the hand and
    fell during the hold keeps its slip in the detail."""
    left = Carry(
        np.linspace(0, 5, 50),
        np.tile([0.05, 0.0, 0.04], (50, 1)),
        0.003,
        False,
        True,
        lift_rise_m=0.003,
    )
    v = judge(HELD, left, None, EVAL)
    assert (v.success, v.failure) == (False, "dropped")
    assert (
        v.detail == "the lift left the object behind: it rose 3 mm of 100, and ended on the table"
    )
    track = still()
    track[25:, 2] = -0.08  # fell 8 cm out of the grip half-way through the hold
    fell = Carry(
        np.linspace(0, 5, 50),
        np.array([0.05, 0.0, 0.14]) + track,
        0.01,
        False,
        True,
        lift_rise_m=0.10,
    )
    toppled = Carry(left.t_s, left.hand_p_obj, -0.004, False, True, lift_rise_m=-0.004)
    assert judge(HELD, toppled, None, EVAL).detail.startswith(
        "the lift left the object behind: it rose 0 mm"
    )
    v = judge(HELD, fell, None, EVAL)
    assert (v.failure, v.detail) == (
        "dropped",
        "the object ended on the table (80 mm from its grip)",
    )


def test_the_hand_touching_the_table_fails_first_whatever_else_happened() -> None:
    for outcome in (
        GraspOutcome(True, target_fingers=("thumb", "index"), table_contact_s=0.4),
        GraspOutcome(False, "grip_failed", "contact on thumb only", table_contact_s=0.9),
    ):
        v = judge(outcome, carry(still()), None, EVAL)
        assert (v.success, v.failure, v.grade) == (False, "table_collision", "none")


def test_holding_a_neighbour_is_not_grasping_the_target() -> None:
    for fingers in ((), ("index", "middle"), ("thumb",)):
        v = judge(GraspOutcome(True, target_fingers=fingers), carry(still()), None, EVAL)
        assert (v.success, v.failure) == (False, "wrong_object")


def test_an_object_that_stayed_behind_is_not_lifted() -> None:
    v = judge(HELD, carry(still(), rise_m=0.01), None, EVAL)
    assert (v.success, v.failure) == (False, "not_lifted")


def test_a_shake_failure_keeps_the_success_and_lowers_the_grade() -> None:
    shake = still(80)
    shake[60:, 1] = 0.05
    v = judge(HELD, carry(still()), carry(shake, in_hand=False, on_table=True), EVAL)
    assert (v.success, v.grade, v.shake_ok, v.shake_failure) == (True, "held", False, "dropped")


_ROTATIONS = st.integers(0, 2**32 - 1).map(lambda k: Rotation.random(random_state=k))


@settings(max_examples=60, deadline=None)
@given(_ROTATIONS, st.floats(0.0, 180.0), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
def test_the_tilt_is_the_turn_about_a_level_axis_and_ignores_the_yaw(
    rest: Rotation, angle_deg: float, heading: float, yaw: float
) -> None:
    """scipy's rotations as the reference: an object at any rest orientation, turned by
    angle_deg about a level axis (any heading) and by any yaw about the vertical, has tipped
    angle_deg; the yaw alone tips it by nothing."""
    level = np.array([np.cos(heading), np.sin(heading), 0.0])
    tip = Rotation.from_rotvec(np.radians(angle_deg) * level)
    turn = Rotation.from_rotvec([0.0, 0.0, yaw])
    r0 = rest.as_matrix()
    assert tilt_deg(r0, (turn * tip * rest).as_matrix()) == pytest.approx(angle_deg, abs=1e-3)
    assert tilt_deg(r0, (turn * rest).as_matrix()) == pytest.approx(0.0, abs=1e-3)


KNOCK = Knock("release", 1.29, 82.4, 45.0)


def test_a_failed_trial_whose_object_was_knocked_over_fails_as_knocked_over() -> None:
    """Whatever failed after it (the replans on the fallen object, a lift that left it
    behind), a person saw the object fall; the later failure stays in the detail."""
    v = judge(
        GraspOutcome(False, "not_detected", "nothing to grasp", knocked=KNOCK), None, None, EVAL
    )
    assert (v.success, v.failure, v.grade) == (False, "knocked_over", "none")
    assert v.detail == (
        "the object was knocked over: it lay tipped 82 deg (past 45) from where it stood while "
        "the hand let go, at 1.29 s; then not_detected: nothing to grasp"
    )
    held_tipped = GraspOutcome(True, target_fingers=("thumb", "index"), knocked=KNOCK)
    left = carry(still(), rise_m=0.0, in_hand=False, on_table=True)
    v = judge(held_tipped, left, None, EVAL)
    assert (v.failure, v.grade) == ("knocked_over", "grasped")
    assert v.detail.endswith("then dropped: the object ended on the table (0 mm from its grip)")


def test_knocked_over_then_held_is_a_success_and_a_table_touch_still_comes_first() -> None:
    held_tipped = GraspOutcome(True, target_fingers=("thumb", "index"), knocked=KNOCK)
    v = judge(held_tipped, carry(still()), carry(still(80)), EVAL)
    assert (v.success, v.failure, v.grade) == (True, None, "shaken")
    on_table = GraspOutcome(False, "no_plan", "why", table_contact_s=0.5, knocked=KNOCK)
    assert judge(on_table, None, None, EVAL).failure == "table_collision"


def test_a_grasp_that_never_held_reports_its_own_failure() -> None:
    for code in ("out_of_reach", "no_plan", "grip_failed", "timeout", "not_detected"):
        v = judge(GraspOutcome(False, code, "why"), None, None, EVAL)
        assert (v.success, v.failure, v.grade, v.detail) == (False, code, "none", "why")
    assert judge(GraspOutcome(False, "nonsense"), None, None, EVAL).failure == "fault"
    assert set(FAILURES) >= {"dropped", "slipped", "table_collision"}


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_matches_scipy(kn: tuple[int, int]) -> None:
    k, n = kn
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-9)
    assert hi == pytest.approx(ref.high, abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_by_hand_and_its_bad_input() -> None:
    # k = 0: the upper bound is z^2 / (n + z^2).
    z2 = 1.959963984540054**2
    assert wilson(0, 10) == (0.0, pytest.approx(z2 / (10 + z2)))
    assert rate_text(49, 50) == "49/50 = 98.0 % [89.5, 99.6]"
    for k, n in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError):
            wilson(k, n)


def _frame(kind: str, graspable: bool, detected: bool, correct: bool) -> FrameOutcome:
    return FrameOutcome(
        kind, (), "front", "none", 0, graspable, detected, correct, None, 10.0, None
    )


def test_detection_precision_and_recall_count_as_table_2_means_them() -> None:
    rows = (
        [_frame("object", True, True, True)] * 8  # found
        + [_frame("object", True, True, False)]  # reported, but not the object (IoU < 0.5)
        + [_frame("object", True, False, False)]  # missed
        + [_frame("empty", False, True, False)]  # the empty table "detected"
        + [_frame("outside", False, False, False)] * 3
    )
    out = summarize(rows)
    assert out["detections"] == 10 and out["correct_detections"] == 8
    assert out["precision"] == pytest.approx(8 / 10)
    assert out["recall"] == pytest.approx(8 / 10)  # 10 frames held a graspable object
    assert out["by_kind"] == {"object": 10, "empty": 1, "outside": 3}
