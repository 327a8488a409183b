"""Ruckig joint trajectories: the offline chained plan and the 1 kHz online tracker stay within the
velocity, acceleration, jerk and joint limits, start and end where they should, agree with Ruckig
and with closed-form durations, refuse bad commands without moving, and step without allocating."""

from __future__ import annotations

import dataclasses
import math
import pickle
import tracemalloc

import numpy as np
import pytest
import ruckig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from config import load_settings, urdf_path
from config.schema import ActuatorLimits
from planning import trajectory as trajectory_module
from planning.hand_model import HandModel
from planning.trajectory import (
    DOF,
    OnlineTracker,
    TrackerStatus,
    TrajectoryError,
    plan_segments,
)

SETTINGS = load_settings()
LIMITS = SETTINGS.actuators
DT = 1.0 / SETTINGS.control.rate_hz
MODEL = HandModel.from_urdf(urdf_path("left"))
LO, HI = MODEL.lower_act, MODEL.upper_act
VMAX = LIMITS.max_velocity_rad_s
AMAX = LIMITS.max_acceleration_rad_s2
JMAX = LIMITS.max_jerk_rad_s3
ZERO = np.zeros(DOF)

# Tolerances, and why they are this small:
# - Ruckig reports v and a analytically, on or inside the limits up to rounding: 1e-9 relative.
# - Jerk is checked by finite differences of the sampled acceleration: (a[k+1] - a[k]) / dt is
#   the MEAN jerk over the tick, so in exact arithmetic it never exceeds the bound. Rounding of
#   two accelerations of ~30 rad/s^2 (~1e-14 each) divided by dt = 1 ms gives ~1e-11 rad/s^3
#   (3.6e-11 observed); 1e-6 relative (3e-4 rad/s^3) covers that with room, while a real
#   violation (any acceleration step, e.g. a retarget that dropped the acceleration state) shows
#   up as tens to thousands of rad/s^3.
# - Positions: within 1e-7 rad of the joint limits (planning.trajectory.POSITION_EPS_RAD).
# - Targets: reached within 1e-8 rad. Ruckig solves time-synchronised profiles numerically and
#   lands within ~1e-9 rad of the target (1.3e-9 seen), not exactly on it.
REL = 1e-9
JERK_REL = 1e-6
POS_EPS = trajectory_module.POSITION_EPS_RAD
REACH = 1e-8


def q_of(fractions: list[float] | np.ndarray) -> np.ndarray:
    return LO + np.asarray(fractions, dtype=float) * (HI - LO)


def assert_within_limits(q: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float = DT) -> None:
    """Every sample and every tick-to-tick difference within the actuator and joint limits."""
    assert np.all(q >= LO - POS_EPS), (q.min(axis=0) - LO).min()
    assert np.all(q <= HI + POS_EPS), (q.max(axis=0) - HI).max()
    assert np.abs(v).max() <= VMAX * (1 + REL)
    assert np.abs(a).max() <= AMAX * (1 + REL)
    if len(q) > 1:
        # Mean velocity and acceleration over a tick are bounded like the samples themselves;
        # this checks Ruckig's reported v and a against its positions, not just its word.
        assert np.abs(np.diff(q, axis=0) / dt).max() <= VMAX * (1 + REL)
        assert np.abs(np.diff(v, axis=0) / dt).max() <= AMAX * (1 + REL)
        assert np.abs(np.diff(a, axis=0) / dt).max() <= JMAX * (1 + JERK_REL)


def run_tracker(
    tracker: OnlineTracker, max_steps: int
) -> tuple[list[TrackerStatus], np.ndarray, np.ndarray, np.ndarray]:
    """Step until FINISHED (or max_steps); return the codes and the (q, v, a) histories."""
    codes, qs, vs, accs = [], [], [], []
    for _ in range(max_steps):
        codes.append(tracker.step())
        qs.append(tracker.q.copy())
        vs.append(tracker.v.copy())
        accs.append(tracker.a.copy())
        if codes[-1] == TrackerStatus.FINISHED:
            break
    return codes, np.array(qs), np.array(vs), np.array(accs)


def new_tracker(q0: np.ndarray, v0: np.ndarray | None = None) -> OnlineTracker:
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    assert tracker.reset(q0, v0) == TrackerStatus.WORKING
    return tracker


def ruckig_duration(q0, v0, q1, limits: ActuatorLimits = LIMITS) -> float:
    """A fresh, independent Ruckig calculation of one rest-arrival segment."""
    inp = ruckig.InputParameter(DOF)
    inp.current_position, inp.current_velocity = list(q0), list(v0)
    inp.current_acceleration = [0.0] * DOF
    inp.target_position = list(q1)
    inp.target_velocity = inp.target_acceleration = [0.0] * DOF
    inp.max_velocity = [limits.max_velocity_rad_s] * DOF
    inp.max_acceleration = [limits.max_acceleration_rad_s2] * DOF
    inp.max_jerk = [limits.max_jerk_rad_s3] * DOF
    traj = ruckig.Trajectory(DOF)
    assert ruckig.Ruckig(DOF).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


# ---------------------------------------------------------------------------------------------
# offline


def test_two_waypoints_start_end_and_limits() -> None:
    q0 = q_of([0.1, 0.2, 0.0, 0.0, 0.05, 0.0, 0.1])
    pre = q_of([0.5, 0.6, 0.4, 0.3, 0.3, 0.3, 0.3])
    grasp = HI.copy()  # the far corner: every joint ends exactly on its upper limit
    traj = plan_segments(q0, ZERO, [pre, grasp], LIMITS, LO, HI)

    t, q, v, a = traj.sample_grid(DT)
    assert_within_limits(q, v, a)
    assert t[0] == 0.0 and t[-1] >= traj.duration_s > t[-2]
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(v[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(q[-1], grasp, atol=1e-12)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-12)

    # Each waypoint is reached at rest, at its segment's end.
    ends = np.cumsum(traj.segment_durations_s)
    for end, target in zip(ends, [pre, grasp], strict=True):
        qe, ve, ae = traj.sample(end)
        np.testing.assert_allclose(qe, target, atol=1e-12)
        np.testing.assert_allclose(ve, 0.0, atol=1e-12)
        np.testing.assert_allclose(ae, 0.0, atol=1e-9)


def test_durations_match_ruckig_and_sum() -> None:
    q0, pre, grasp = q_of([0.0] * 7), q_of([0.3] * 7), q_of([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3])
    traj = plan_segments(q0, ZERO, [pre, grasp], LIMITS, LO, HI)
    assert traj.segment_durations_s == (
        ruckig_duration(q0, ZERO, pre),
        ruckig_duration(pre, ZERO, grasp),
    )
    assert traj.duration_s == pytest.approx(sum(traj.segment_durations_s), abs=1e-15)
    assert traj.segment_start_times_s == (0.0, traj.segment_durations_s[0])


@pytest.mark.parametrize(
    ("v", "a", "j"),
    [
        (VMAX, AMAX, JMAX),  # the shipped limits: v == a^2/j, the acceleration peaks just once
        (3.0, 10.0, 300.0),  # v > a^2/j: a constant-acceleration phase
    ],
)
def test_duration_matches_closed_form(v: float, a: float, j: float) -> None:
    """A rest-to-rest move of one joint long enough to cruise takes d/v + v/a + a/j when the
    acceleration saturates (v >= a^2/j): accelerating and braking each take v/a + a/j."""
    assert v >= a * a / j
    limits = dataclasses.replace(
        LIMITS, max_velocity_rad_s=v, max_acceleration_rad_s2=a, max_jerk_rad_s3=j
    )
    joint = 1  # thumb_cmc_yaw: the largest range
    q1 = LO.copy()
    q1[joint] = HI[joint]
    d = HI[joint] - LO[joint]
    assert d >= v * (v / a + a / j), "the move must be long enough to reach the cruise speed"
    traj = plan_segments(LO, ZERO, [q1], limits, LO, HI)
    assert traj.duration_s == pytest.approx(d / v + v / a + a / j, rel=1e-9)


def test_moving_start_and_zero_length_segment() -> None:
    q0 = q_of([0.5] * 7)
    v0 = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -3.0, 0.2]) * (VMAX / 3.0)
    traj = plan_segments(q0, v0, [q_of([0.4] * 7), q_of([0.4] * 7)], LIMITS, LO, HI)
    q, v, a = traj.sample(0.0)
    np.testing.assert_allclose(q, q0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    assert traj.segment_durations_s[1] == 0.0  # already there
    assert_within_limits(*traj.sample_grid(DT)[1:])


def test_sample_clamps_time_and_rejects_nan() -> None:
    traj = plan_segments(LO, ZERO, [q_of([0.5] * 7)], LIMITS, LO, HI)
    np.testing.assert_allclose(traj.sample(-1.0)[0], LO)
    q, v, _ = traj.sample(traj.duration_s + 10.0)
    np.testing.assert_allclose(q, q_of([0.5] * 7), atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="NaN"):
        traj.sample(math.nan)
    with pytest.raises(ValueError):
        traj.sample_grid(0.0)


def test_out_of_limit_target_is_rejected_with_a_clear_error() -> None:
    bad = q_of([0.5] * 7)
    bad[3] = HI[3] + 0.01
    with pytest.raises(TrajectoryError, match=r"waypoint 1 outside.*index_mcp_pitch") as info:
        plan_segments(LO, ZERO, [q_of([0.2] * 7), bad], LIMITS, LO, HI)
    assert isinstance(info.value, ValueError)
    with pytest.raises(TrajectoryError, match="start position"):
        plan_segments(LO - 0.01, ZERO, [q_of([0.2] * 7)], LIMITS, LO, HI)
    with pytest.raises(TrajectoryError, match="v_start exceeds"):
        plan_segments(q_of([0.5] * 7), np.full(DOF, 1.5 * VMAX), [q_of([0.2] * 7)], LIMITS, LO, HI)


def test_start_too_fast_to_brake_before_a_limit_is_rejected() -> None:
    q0 = q_of([0.5] * 7)
    q0[3] = HI[3] - 0.01
    v0 = ZERO.copy()
    v0[3] = VMAX  # the stop needs ~0.3 rad, 0.01 rad are left
    target = q0.copy()
    with pytest.raises(TrajectoryError, match=r"leaves the joint limits.*index_mcp_pitch"):
        plan_segments(q0, v0, [target], LIMITS, LO, HI)


@pytest.mark.parametrize("where", ["q_start", "v_start", "waypoint"])
def test_nan_raises_value_error(where: str) -> None:
    q0, v0, wp = q_of([0.2] * 7), ZERO.copy(), q_of([0.5] * 7)
    {"q_start": q0, "v_start": v0, "waypoint": wp}[where][2] = math.nan
    with pytest.raises(ValueError, match="not finite"):
        plan_segments(q0, v0, [wp], LIMITS, LO, HI)


def test_malformed_requests_raise_value_error() -> None:
    with pytest.raises(ValueError, match="at least one waypoint"):
        plan_segments(LO, ZERO, [], LIMITS, LO, HI)
    with pytest.raises(ValueError, match="shape"):
        plan_segments(LO, ZERO, [np.zeros(6)], LIMITS, LO, HI)
    with pytest.raises(ValueError, match="> 0"):
        plan_segments(LO, ZERO, [HI], dataclasses.replace(LIMITS, max_jerk_rad_s3=0.0), LO, HI)


def test_pickles_across_processes_by_replanning() -> None:
    traj = plan_segments(LO, ZERO, [q_of([0.4] * 7), HI], LIMITS, LO, HI)
    back = pickle.loads(pickle.dumps(traj))
    assert back.segment_durations_s == traj.segment_durations_s
    for t in (0.0, 0.1, traj.duration_s / 2, traj.duration_s):
        for x, y in zip(back.sample(t), traj.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        traj.waypoints_rad[0, 0] = 1.0  # read-only


# Fractions of each joint's range, often exactly on a limit: that is where overshoot matters.
UNIT7 = st.lists(st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0)), min_size=7, max_size=7)
SIGNED7 = st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(start=UNIT7, pre=UNIT7, grasp=UNIT7, vfrac=SIGNED7, moving=st.booleans())
def test_random_plans_stay_within_all_limits(
    start: list[float], pre: list[float], grasp: list[float], vfrac: list[float], moving: bool
) -> None:
    q0 = q_of(start)
    v0 = np.asarray(vfrac) * VMAX if moving else ZERO
    waypoints = [q_of(pre), q_of(grasp)]
    try:
        traj = plan_segments(q0, v0, waypoints, LIMITS, LO, HI)
    except TrajectoryError as exc:
        # Only a moving start can make a plan impossible: it may leave no room to brake.
        assert moving and "leaves the joint limits" in str(exc)
        return
    _, q, v, a = traj.sample_grid(DT)
    assert_within_limits(q, v, a)
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(v[0], v0, atol=1e-12)
    for end, target in zip(np.cumsum(traj.segment_durations_s), waypoints, strict=True):
        qe, ve, _ = traj.sample(end)
        np.testing.assert_allclose(qe, target, atol=1e-12)
        np.testing.assert_allclose(ve, 0.0, atol=1e-12)


def sampled_range(traj: ruckig.Trajectory, n: int = 4001) -> tuple[np.ndarray, np.ndarray]:
    q = np.array([traj.at_time(t)[0] for t in np.linspace(0.0, traj.duration, n)])
    return q.min(axis=0), q.max(axis=0)


def ruckig_from(q, v, a, target, sync: ruckig.Synchronization) -> ruckig.Trajectory:
    inp = ruckig.InputParameter(DOF)
    inp.current_position, inp.current_velocity = list(q), list(v)
    inp.current_acceleration, inp.target_position = list(a), list(target)
    inp.max_velocity = [VMAX] * DOF
    inp.max_acceleration = [AMAX] * DOF
    inp.max_jerk = [JMAX] * DOF
    inp.synchronization = sync
    traj = ruckig.Trajectory(DOF)
    assert ruckig.Ruckig(DOF).calculate(inp, traj) == ruckig.Result.Working
    return traj


# A retarget found by a random search (1 in ~700 edge-biased cases): a tracker at rest at
# q_of(START) targets q_of(FIRST); 587 ticks later, braking hard onto thumb_cmc_yaw's lower
# limit, it is retargeted to q_of(SECOND). Ruckig 0.19.4's time-synchronised profile for that
# joint then accelerates back through the limit to -0.254 rad (and its position_extrema reports
# only -0.148 rad).
_U, _W = 0.8760060075729428, 0.579398569636958
GLITCH_START = [_U, _U, 1.0, 1.0, 1.0, _U, 0.0]
GLITCH_FIRST = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
GLITCH_TICKS = 587
GLITCH_SECOND = [_W, 0.0, _W, 0.0, _W, 0.0, 1.0]


def glitch_state() -> tuple[OnlineTracker, np.ndarray, np.ndarray, np.ndarray]:
    tracker = new_tracker(q_of(GLITCH_START))
    tracker.set_target(q_of(GLITCH_FIRST))
    _, q, v, a = run_tracker(tracker, GLITCH_TICKS)
    assert len(q) == GLITCH_TICKS
    return tracker, q, v, a


def test_position_range_is_exact_where_ruckigs_extrema_are_not() -> None:
    tracker, *_ = glitch_state()
    state = (tracker.q.copy(), tracker.v.copy(), tracker.a.copy())
    rng = np.random.default_rng(7)
    cases = [(*state, q_of(GLITCH_SECOND))] + [
        (
            q_of(rng.uniform(size=7)),
            rng.uniform(-VMAX, VMAX, 7),
            rng.uniform(-AMAX, AMAX, 7),
            q_of(rng.uniform(size=7)),
        )
        for _ in range(40)
    ]
    for case in cases:
        for sync in (ruckig.Synchronization.Time, ruckig.Synchronization.No):
            traj = ruckig_from(*case, sync)
            low, high = trajectory_module.position_range(traj)
            s_low, s_high = sampled_range(traj)
            # Dense samples never fall outside the computed range, and come within a sampling
            # step's travel (< 1e-3 rad at 0.2 ms and 3 rad/s) of its ends.
            assert np.all(s_low >= low - 1e-12) and np.all(s_high <= high + 1e-12)
            assert np.all(s_low - low < 1e-3) and np.all(high - s_high < 1e-3)


def test_limit_check_uses_the_true_extreme_not_ruckigs() -> None:
    """middle_mcp_pitch at 0.5 rad, moving up at full speed, sent back to 0: it
    overshoots to 0.7875 rad before reversing. Ruckig 0.19.4's position_extrema reports 0.75
    (the end of a phase, not the extreme inside the next one). With the upper limit at 0.77 the
    plan must be refused."""
    joint = 4
    q0, v0 = ZERO.copy(), ZERO.copy()
    q0[joint], v0[joint] = 0.5, VMAX
    upper = HI.copy()
    upper[joint] = 0.77
    traj = ruckig_from(q0, v0, ZERO, ZERO, ruckig.Synchronization.Time)
    true_max = sampled_range(traj, 20001)[1][joint]
    assert true_max == pytest.approx(0.7875, abs=1e-6)
    assert trajectory_module.position_range(traj)[1][joint] == pytest.approx(0.7875, abs=1e-12)
    with pytest.raises(TrajectoryError, match=r"middle_mcp_pitch reaches \[-?0.0000, 0.7875\]"):
        plan_segments(q0, v0, [ZERO], LIMITS, LO, upper)
    # The online tracker refuses to start from such a state likewise.
    tracker = OnlineTracker(LIMITS, DT, LO, upper)
    assert tracker.reset(q0, v0) == TrackerStatus.POSITION_LIMITS


def test_offline_falls_back_to_unsynchronised_when_synchronised_would_leave_limits() -> None:
    tracker, *_ = glitch_state()
    q, v, a = tracker.q.copy(), tracker.v.copy(), tracker.a.copy()
    target = q_of(GLITCH_SECOND)
    s_low, s_high = sampled_range(ruckig_from(q, v, a, target, ruckig.Synchronization.Time))
    ruckig_overshoots = bool(np.any(s_low < LO - POS_EPS) or np.any(s_high > HI + POS_EPS))
    plan = plan_segments(q, v, [target, q_of([0.5] * 7)], LIMITS, LO, HI, a_start=a)
    # Should a future Ruckig plan this without overshoot, the plan stays synchronised.
    assert plan.segment_synchronized == (not ruckig_overshoots, True)
    _, qs, vs, accs = plan.sample_grid(DT)
    assert_within_limits(qs, vs, accs)
    np.testing.assert_allclose(plan.sample(plan.segment_durations_s[0])[0], target, atol=REACH)


# ---------------------------------------------------------------------------------------------
# online


def test_status_codes() -> None:
    assert [s for s in TrackerStatus if not s.is_error] == [
        TrackerStatus.WORKING,
        TrackerStatus.FINISHED,
    ]
    assert all(isinstance(int(s), int) for s in TrackerStatus)


def test_tracker_does_nothing_before_reset() -> None:
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    assert tracker.step() == TrackerStatus.NOT_READY
    assert tracker.set_target(HI) == TrackerStatus.NOT_READY
    assert tracker.hold() == TrackerStatus.NOT_READY
    np.testing.assert_array_equal(tracker.q, ZERO)


def test_tracker_reaches_target_like_the_offline_plan() -> None:
    q0, target = q_of([0.1] * 7), q_of([0.9, 0.7, 0.5, 0.8, 0.6, 0.4, 1.0])
    tracker = new_tracker(q0)
    assert tracker.set_target(target) == TrackerStatus.WORKING
    codes, q, v, a = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    assert set(codes[:-1]) == {TrackerStatus.WORKING}
    assert_within_limits(np.vstack([q0, q]), np.vstack([ZERO, v]), np.vstack([ZERO, a]))
    np.testing.assert_allclose(tracker.q, target, atol=REACH)
    np.testing.assert_allclose(tracker.v, 0.0, atol=1e-9)

    # Online and offline are the same Ruckig profile: step k is the plan at t = k * dt, and the
    # tracker finishes on the first tick at or after the plan's duration.
    plan = plan_segments(q0, ZERO, [target], LIMITS, LO, HI)
    assert len(codes) == math.ceil(plan.duration_s / DT - 1e-9)
    for k in (0, len(q) // 3, len(q) // 2, len(q) - 2):
        np.testing.assert_allclose(q[k], plan.sample((k + 1) * DT)[0], atol=1e-9)
    assert tracker.step() == TrackerStatus.FINISHED  # and stays there
    np.testing.assert_array_equal(tracker.q, q[-1])


def test_retarget_mid_motion_is_smooth() -> None:
    q0 = q_of([0.0] * 7)
    tracker = new_tracker(q0)
    tracker.set_target(HI)
    _, q1, v1, a1 = run_tracker(tracker, 250)  # mid-motion: fast, accelerating or cruising
    assert np.abs(tracker.v).max() > 0.5 * VMAX
    second = q_of([0.2, 0.9, 0.1, 0.3, 0.5, 0.7, 0.0])  # some joints reverse
    assert tracker.set_target(second) == TrackerStatus.WORKING
    codes, q2, v2, a2 = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    assert_within_limits(
        np.vstack([q0, q1, q2]), np.vstack([ZERO, v1, v2]), np.vstack([ZERO, a1, a2])
    )
    np.testing.assert_allclose(tracker.q, second, atol=REACH)
    np.testing.assert_allclose(tracker.target_q, second)


def test_retarget_falls_back_to_unsynchronised_when_synchronised_would_leave_limits() -> None:
    tracker, q1, v1, a1 = glitch_state()
    state = (tracker.q.copy(), tracker.v.copy(), tracker.a.copy())
    second = q_of(GLITCH_SECOND)
    s_low, _ = sampled_range(ruckig_from(*state, second, ruckig.Synchronization.Time))
    ruckig_overshoots = bool(np.any(s_low < LO - POS_EPS))
    assert tracker.set_target(second) == TrackerStatus.WORKING
    assert tracker.synchronized == (not ruckig_overshoots)
    codes, q2, v2, a2 = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    q0 = q_of(GLITCH_START)
    assert_within_limits(
        np.vstack([q0, q1, q2]), np.vstack([ZERO, v1, v2]), np.vstack([ZERO, a1, a2])
    )
    np.testing.assert_allclose(tracker.q, second, atol=REACH)


def test_hold_decelerates_within_limits_and_stops() -> None:
    tracker = new_tracker(LO)
    tracker.set_target(HI)
    _, q1, v1, a1 = run_tracker(tracker, 300)
    held = tracker.q.copy()
    assert np.abs(tracker.v).max() > 0.9 * VMAX
    assert tracker.hold() == TrackerStatus.WORKING
    codes, q2, v2, a2 = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    assert len(codes) < 1000  # a stop from full speed takes well under a second here
    assert_within_limits(
        np.vstack([LO, q1, q2]), np.vstack([ZERO, v1, v2]), np.vstack([ZERO, a1, a2])
    )
    # It stops and stays where hold() was called: the grip is kept, never opened further.
    np.testing.assert_allclose(tracker.q, held, atol=REACH)
    np.testing.assert_allclose(tracker.v, 0.0, atol=1e-9)
    for _ in range(10):
        assert tracker.step() == TrackerStatus.FINISHED
    np.testing.assert_allclose(tracker.q, held, atol=REACH)


def test_moving_target_is_passed_then_braked_to_rest() -> None:
    tracker = new_tracker(LO)
    target = q_of([0.5] * 7)
    v_target = np.array([1.0, 1.0, -0.5, 1.0, 0.0, 0.5, 1.0])
    assert tracker.set_target(target, v_target) == TrackerStatus.WORKING
    codes, q, v, a = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED  # it stops: Ruckig alone would run away
    assert_within_limits(np.vstack([LO, q]), np.vstack([ZERO, v]), np.vstack([ZERO, a]))
    passed = np.argmin(np.linalg.norm(q - target, axis=1))
    np.testing.assert_allclose(v[passed], v_target, atol=AMAX * DT)
    np.testing.assert_allclose(tracker.v, 0.0, atol=1e-9)


def test_moving_target_without_room_to_brake_is_refused() -> None:
    tracker = new_tracker(LO)
    target = q_of([0.5] * 7)
    target[3] = HI[3] - 0.01
    v_target = ZERO.copy()
    v_target[3] = VMAX
    assert tracker.set_target(target, v_target) == TrackerStatus.POSITION_LIMITS
    assert tracker.step() == TrackerStatus.FINISHED  # still holding where it was
    np.testing.assert_array_equal(tracker.q, LO)


def test_reset_refuses_a_state_that_cannot_stop_within_limits() -> None:
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    q = q_of([0.5] * 7)
    q[3] = HI[3] - 0.01
    v = ZERO.copy()
    v[3] = VMAX
    assert tracker.reset(q, v) == TrackerStatus.POSITION_LIMITS
    assert not tracker.ready
    assert tracker.reset(q, -v) == TrackerStatus.WORKING  # moving away from the limit is fine


@pytest.mark.parametrize(
    "bad",
    [
        np.full(DOF, math.nan),
        np.array([0.1, 0.1, math.nan, 0.1, 0.1, 0.1, 0.1]),
        np.full(DOF, math.inf),
        HI + 0.1,
        np.zeros(6),
        "open",
    ],
    ids=["nan", "one-nan", "inf", "beyond-limits", "short", "str"],
)
def test_bad_targets_are_refused_without_motion(bad: object) -> None:
    q0 = q_of([0.3] * 7)
    tracker = new_tracker(q0)
    assert tracker.set_target(bad) == TrackerStatus.REFUSED
    for _ in range(20):
        assert tracker.step() == TrackerStatus.FINISHED
    np.testing.assert_array_equal(tracker.q, q0)
    np.testing.assert_array_equal(tracker.v, ZERO)

    # Mid-motion, a refused target leaves the current one in force.
    good = q_of([0.6] * 7)
    tracker.set_target(good)
    run_tracker(tracker, 100)
    assert tracker.set_target(bad) == TrackerStatus.REFUSED
    assert tracker.set_target(good, math.nan) == TrackerStatus.REFUSED
    assert tracker.set_target(good, 2 * VMAX) == TrackerStatus.REFUSED
    codes, *_ = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    np.testing.assert_allclose(tracker.q, good, atol=REACH)


def test_reset_refuses_bad_states() -> None:
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    assert tracker.reset(np.full(DOF, math.nan)) == TrackerStatus.REFUSED
    assert tracker.reset(LO - 0.1) == TrackerStatus.REFUSED
    assert tracker.reset(LO, np.full(DOF, 2 * VMAX)) == TrackerStatus.REFUSED
    assert not tracker.ready
    assert tracker.step() == TrackerStatus.NOT_READY


def test_set_limits_validates_and_applies() -> None:
    tracker = new_tracker(LO)
    with pytest.raises(ValueError):
        tracker.set_limits(dataclasses.replace(LIMITS, max_velocity_rad_s=math.nan))
    with pytest.raises(ValueError):
        tracker.set_limits(dataclasses.replace(LIMITS, max_acceleration_rad_s2=-1.0))
    slow = dataclasses.replace(LIMITS, max_velocity_rad_s=VMAX / 3)
    tracker.set_limits(slow)
    tracker.set_target(HI)
    _, _, v, _ = run_tracker(tracker, 5000)
    assert np.abs(v).max() <= VMAX / 3 * (1 + REL)


def test_step_never_raises_and_recovers_by_holding() -> None:
    tracker = new_tracker(LO)
    tracker.set_target(HI)
    run_tracker(tracker, 200)
    real = tracker._otg

    class FailsOnce:
        calls = 0

        def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter):
            self.calls += 1
            if self.calls == 1:
                raise ruckig.RuckigError("boom")
            return real.update(inp, out)

        def reset(self) -> None:
            real.reset()

    tracker._otg = FailsOnce()
    assert tracker.step() == TrackerStatus.INVALID_INPUT
    assert tracker.last_error == TrackerStatus.INVALID_INPUT
    codes, *_ = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED  # it held instead

    class AlwaysFails:
        def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter):
            return ruckig.Result.ErrorExecutionTimeCalculation

    q_before = tracker.q.copy()
    tracker._otg = AlwaysFails()
    assert tracker.step() == TrackerStatus.CALCULATION_FAILED
    np.testing.assert_array_equal(tracker.q, q_before)  # the last good command, at rest
    np.testing.assert_array_equal(tracker.v, ZERO)


def test_step_allocates_nothing() -> None:
    """No memory is retained per tick. Ruckig's bindings return each output as a fresh list of
    7 floats, freed within the tick: that transient is bounded by the peak check. (Per-file
    attribution is not asserted: CPython's float free list recycles those floats, so tracemalloc
    books reused memory under whichever line first allocated it.)"""
    tracker = new_tracker(LO)
    tracker.set_target(HI)
    for _ in range(50):  # warm-up: first-call caches belong to no tick
        tracker.step()
    n = 20_000  # ~790 more ticks of motion, then FINISHED ticks: both paths write the arrays
    codes = [TrackerStatus.WORKING] * n  # preallocated, so the loop itself allocates nothing
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        current0, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for i in range(n):
            codes[i] = tracker.step()
        current1, peak = tracemalloc.get_traced_memory()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    top = after.compare_to(before, "lineno")[:5]
    # Nothing accumulates (16 bytes kept per tick would be 320 kB; a few hundred bytes of
    # interpreter bookkeeping may come and go) ...
    assert current1 - current0 < 1024, top
    # ... and what a tick allocates transiently is small and freed within it.
    assert peak - current0 < 4096, (peak - current0, top)
    assert set(codes) == {TrackerStatus.WORKING, TrackerStatus.FINISHED}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=UNIT7,
    first=UNIT7,
    second=UNIT7,
    switch_tick=st.integers(1, 600),
    then_hold=st.booleans(),
)
def test_random_online_motions_stay_within_all_limits(
    start: list[float], first: list[float], second: list[float], switch_tick: int, then_hold: bool
) -> None:
    q0 = q_of(start)
    tracker = new_tracker(q0)
    assert tracker.set_target(q_of(first)) == TrackerStatus.WORKING
    _, q1, v1, a1 = run_tracker(tracker, switch_tick)
    if then_hold:
        held = tracker.q.copy()
        assert tracker.hold() == TrackerStatus.WORKING
        goal = held
    else:
        # Retargets from states a vetted trajectory reached are never refused: if the
        # synchronised profile overshoots, the per-joint time-optimal one brakes maximally and
        # so stops short of the previous (vetted) motion's extremes.
        assert tracker.set_target(q_of(second)) == TrackerStatus.WORKING
        goal = q_of(second)
    codes, q2, v2, a2 = run_tracker(tracker, 5000)
    assert codes[-1] == TrackerStatus.FINISHED
    assert_within_limits(
        np.vstack([q0, q1, q2]), np.vstack([ZERO, v1, v2]), np.vstack([ZERO, a1, a2])
    )
    np.testing.assert_allclose(tracker.q, goal, atol=REACH)


def test_a_target_within_round_off_of_a_resting_state_is_taken() -> None:
    """Seen in the daemon: at rest after Ruckig's own integration (velocities of 1e-16 rad/s,
    accelerations of 2e-15 rad/s^2) the same target again made Ruckig fail its profile search
    ("error in step 2 in dof: 4"), and every grip update was refused. Such residues are
    round-off, and the state below is the one logged."""
    q = np.array([0.002496195861009874, 1.639497533025866, 0, 0.8144160245173702,
                  1.106853764369559, 1.140500577273807, 1.042188712181623])  # fmt: skip
    v = np.array([0, 4.366195353953945e-17, 0, 4.366195353953945e-17, 2.220446049250313e-16,
                  2.220446049250313e-16, -3.469446951953604e-17])  # fmt: skip
    a = np.array([0, 2.220446049250313e-15, 0, 2.220446049250313e-15, 0, 0, 0])
    target = q.copy()
    target[3] = 0.8144160245173704
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    assert tracker.reset(np.clip(q, LO, HI), v, a) == TrackerStatus.WORKING
    inp = tracker._inp  # the logged state exactly, as Ruckig's own integration left it
    inp.current_position, inp.current_velocity, inp.current_acceleration = (
        q.tolist(),
        v.tolist(),
        a.tolist(),
    )
    assert tracker.set_target(np.clip(target, LO, HI)) == TrackerStatus.WORKING
    for _ in range(5):
        assert not tracker.step().is_error


def test_a_grip_target_that_ruckig_cannot_synchronise_is_taken_unsynchronised() -> None:
    """Seen in an evaluation trial: a grip update while four fingers decelerate hard toward
    the object made Ruckig's time synchronisation fail ("error in step 2 in dof: 5 for t sync:
    0.076337"); the update was refused, and the grasp replanned from a closed hand and gave up.
    The state below is the logged one within round-off (Ruckig prints 16 digits; this draw
    near it fails the same way). Each joint's own profile exists: it is taken."""
    q = np.array([2.1506695926378702e-23, 1.9070530323580142, -3.490834533871787e-19,
                  0.7919800300196825, 0.8494108592600093, 0.7949176844280563,
                  0.7438941318041608])  # fmt: skip
    v = np.array([0.0, 0.27241409929068033, 0.0, 0.8693254637039861, 0.8652019353657624,
                  0.8740971664496046, 0.8740971664495899])  # fmt: skip
    a = np.array([0.0, -3.993300352646634, 0.0, -21.209007972565768, -20.590829752883145,
                  -22.90105455802729, -22.90105455802753])  # fmt: skip
    target = np.array([2.150669592637872e-23, 1.9189, -3.490834533871785e-19,
                       0.8142129999691738, 0.8716299669426562, 0.8171596254257014,
                       0.766136072801805])  # fmt: skip
    tracker = OnlineTracker(LIMITS, DT, LO, HI)
    assert tracker.reset(np.clip(q, LO, HI)) == TrackerStatus.WORKING
    inp = tracker._inp  # the state exactly, as Ruckig's own integration left it
    inp.current_position, inp.current_velocity, inp.current_acceleration = (
        q.tolist(),
        v.tolist(),
        a.tolist(),
    )
    goal = np.clip(target, LO, HI)
    assert tracker.set_target(goal) == TrackerStatus.WORKING
    assert not tracker.synchronized
    for _ in range(400):
        assert not tracker.step().is_error
        assert np.all(tracker.q >= LO - 1e-9) and np.all(tracker.q <= HI + 1e-9)
    np.testing.assert_allclose(tracker.q, goal, atol=1e-6)
