"""Jerk-limited joint trajectories for the O7's 7 actuated joints, with Ruckig.

Two halves, one per consumer:

- Offline, for the planner: `plan_segments` turns a start state and a list of joint targets
  (pre-shape, then grasp, ...) into a `JointTrajectory`: one point-to-point Ruckig segment per
  target, each starting from the previous segment's end state. Every target is reached AT REST
  (zero velocity, zero acceleration): the hand stops briefly at each waypoint. That costs a few
  tens of milliseconds per waypoint but makes each segment's end state exact and known in
  advance, and it keeps every stop within the joint limits by construction (a pass-through
  velocity at a waypoint near a limit would need braking room that a rest-to-rest move never
  does). Ruckig's own multi-waypoint mode is never used: the free build sends those problems to
  the vendor's cloud service (docs/field-notes.md), and a prosthesis plans offline.

- Online, for the 1 kHz control loop: `OnlineTracker` wraps `ruckig.Ruckig(7, dt)` with
  preallocated input and output parameters. `step()` advances one tick, writes the command into
  preallocated arrays and returns a `TrackerStatus` code; it neither raises nor keeps anything it
  allocates. Commands that would move the hand badly (NaN, out of the joint limits, a target
  whose trajectory leaves the joint limits) are refused with a code and change nothing.

Joint limits are checked here, not left to Ruckig. Measured with ruckig 0.19.4:
- its free build ignores `min_position`/`max_position` (it returns trajectories that leave them);
- its `Trajectory.position_extrema` misses extremes inside constant-acceleration phases, which
  is where every reversal from speed peaks (a joint at 0.5 rad moving at 3 rad/s sent back to 0
  peaks at 0.7875 rad; it reports 0.75), so `position_range` computes the exact range from the
  trajectory's jerk phases instead;
- retargeting a MOVING state with time synchronisation occasionally yields a profile that
  overshoots a joint limit (15 in 10000 edge-biased random retargets, up to 0.25 rad), where the
  unsynchronised, per-joint time-optimal profile does not (0 in 10000). Both halves therefore try
  the synchronised profile first and fall back to the unsynchronised one when it would leave the
  joint limits. Rest-to-rest moves never overshoot (checked on 20000 random pairs).

Units: radians, rad/s, rad/s^2, rad/s^3, seconds. Joint order: `config.o7.ACTUATED_JOINTS`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import ruckig
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Synchronization

from config.o7 import ACTUATED_JOINTS
from config.schema import ActuatorLimits

DOF = len(ACTUATED_JOINTS)

# Numerical slack for comparing Ruckig's positions with the joint limits. Ruckig solves its
# time-synchronised profiles numerically: a retarget that in exact arithmetic ends on a limit was
# seen to undershoot it by 1.3e-9 rad. 0.1 urad is 1/50000 of the O7's command resolution
# (~1.4 rad over 255 steps), so this is a rounding allowance, not a tunable.
POSITION_EPS_RAD = 1e-7

# Relative slack for the start state's velocity and acceleration against their limits: the start
# state of a chained plan is often the end of another Ruckig trajectory, which may sit on a limit
# up to rounding.
_LIMIT_REL_EPS = 1e-9

ArrayLike = Sequence[float] | np.ndarray


class TrajectoryError(ValueError):
    """A trajectory cannot be planned as asked; `reason` says why in terms a person can act on."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


# --------------------------------------------------------------------------------------------
# validation helpers (offline: they raise)


def _vector(name: str, value: ArrayLike | float, *, broadcast: bool = False) -> np.ndarray:
    """A finite float (DOF,) copy of `value`; NaN or a wrong shape raises ValueError."""
    arr = np.array(value, dtype=float)
    if broadcast and arr.ndim == 0:
        arr = np.full(DOF, float(arr))
    if arr.shape != (DOF,):
        raise ValueError(f"{name}: expected shape ({DOF},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: not finite: {arr.tolist()}")
    return arr


def _positive(name: str, value: ArrayLike | float) -> np.ndarray:
    arr = _vector(name, value, broadcast=True)
    if np.any(arr <= 0.0):
        raise ValueError(f"{name}: limits must be > 0, got {arr.tolist()}")
    return arr


def _joint_bounds(lower: ArrayLike, upper: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    lo = _vector("joint_lower", lower)
    hi = _vector("joint_upper", upper)
    if np.any(lo > hi):
        raise ValueError(f"joint_lower must not exceed joint_upper: {lo.tolist()} > {hi.tolist()}")
    return lo, hi


def _limit_arrays(limits: ActuatorLimits) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint (DOF,) velocity, acceleration and jerk limits from the configured actuator limits
    (scalars in graspd.toml; (DOF,) sequences are accepted too, for per-joint limits)."""
    return (
        _positive("max_velocity_rad_s", limits.max_velocity_rad_s),
        _positive("max_acceleration_rad_s2", limits.max_acceleration_rad_s2),
        _positive("max_jerk_rad_s3", limits.max_jerk_rad_s3),
    )


def _outside(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[int]:
    return [
        i for i in range(DOF) if q[i] < lo[i] - POSITION_EPS_RAD or q[i] > hi[i] + POSITION_EPS_RAD
    ]


def position_range(traj: ruckig.Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The exact lowest and highest position (DOF,) each joint reaches along `traj`, from its
    constant-jerk phases: positions are cubic in time, so the extremes lie at phase ends or
    where the velocity crosses zero.

    Not `Trajectory.position_extrema`: in ruckig 0.19.4 it misses extremes inside
    constant-acceleration phases (seen: a profile reported to reach -0.148 rad really reached
    -0.254 rad, a quarter radian past a joint limit)."""
    low = [math.inf] * DOF  # plain floats: numpy scalars would triple the cost of this loop
    high = [-math.inf] * DOF
    for section in traj.profiles:
        for i, prof in enumerate(section):
            lo_i = hi_i = prof.p[7]  # the end state
            # The main profile's 7 phases, and the brake pre-profile's and final accel
            # profile's 2 each when they are used. Each phase carries its absolute start state,
            # so the order of the pieces does not matter here. (Plain Python: for ~20 phases it
            # is several times faster than numpy's per-call overhead.)
            pieces = [prof]
            for extra in (prof.brake, prof.accel):  # each read copies it: read it once
                if extra.duration > 0.0:
                    pieces.append(extra)
            for piece in pieces:
                for T, J, A, V, P in zip(piece.t, piece.j, piece.a, piece.v, piece.p, strict=False):
                    if T <= 0.0:  # unused phases may hold zero-filled states
                        continue
                    candidates = [P, P + T * (V + T * (A / 2.0 + T * J / 6.0))]  # start, end
                    # v(tau) = V + A tau + J tau^2 / 2 vanishes at the interior extremes.
                    if J != 0.0:
                        disc = A * A - 2.0 * J * V
                        roots = (
                            ((-A + math.sqrt(disc)) / J, (-A - math.sqrt(disc)) / J)
                            if disc >= 0.0
                            else ()
                        )
                    elif A != 0.0:
                        roots = (-V / A,)
                    else:
                        roots = ()
                    for tau in roots:
                        if 0.0 < tau < T:
                            candidates.append(P + tau * (V + tau * (A / 2.0 + tau * J / 6.0)))
                    for x in candidates:
                        if x < lo_i:
                            lo_i = x
                        elif x > hi_i:
                            hi_i = x
            low[i] = min(low[i], lo_i)
            high[i] = max(high[i], hi_i)
    return np.array(low), np.array(high)


def _extrema_outside(traj: ruckig.Trajectory, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """Joints whose trajectory leaves [lo, hi], described for an error message."""
    low, high = position_range(traj)
    return [
        f"{ACTUATED_JOINTS[i]} reaches [{low[i]:.4f}, {high[i]:.4f}] rad,"
        f" limits [{lo[i]:.4f}, {hi[i]:.4f}]"
        for i in range(DOF)
        if low[i] < lo[i] - POSITION_EPS_RAD or high[i] > hi[i] + POSITION_EPS_RAD
    ]


# --------------------------------------------------------------------------------------------
# offline: chained point-to-point segments


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A time-parameterised joint trajectory: chained rest-to-rest Ruckig segments.

    Segment k runs from the end of segment k-1 (the start state for k = 0) to `waypoints_rad[k]`,
    arriving with zero velocity and acceleration. `sample(t)` evaluates Ruckig's own stored
    trajectories, so samples are exact, not interpolated. Arrays are read-only.

    Pickling re-plans from the stored inputs (Ruckig's `Trajectory` does not pickle; planning is
    deterministic and takes microseconds), so a plan can come back from a worker process.
    """

    start_position_rad: np.ndarray
    start_velocity_rad_s: np.ndarray
    start_acceleration_rad_s2: np.ndarray
    waypoints_rad: np.ndarray  # (n, DOF)
    max_velocity_rad_s: np.ndarray
    max_acceleration_rad_s2: np.ndarray
    max_jerk_rad_s3: np.ndarray
    joint_lower_rad: np.ndarray
    joint_upper_rad: np.ndarray
    segment_durations_s: tuple[float, ...]
    # Per segment: True when all joints start and arrive together (Ruckig's time
    # synchronisation); False when that would have left the joint limits (see `plan_segments`).
    segment_synchronized: tuple[bool, ...]
    _segments: tuple[ruckig.Trajectory, ...] = field(repr=False)
    _starts_s: tuple[float, ...] = field(repr=False)

    @property
    def duration_s(self) -> float:
        """Total duration: the sum of the segment durations."""
        return self._starts_s[-1] + self.segment_durations_s[-1]

    @property
    def segment_start_times_s(self) -> tuple[float, ...]:
        """When each segment starts (its waypoint is reached `segment_durations_s[k]` later)."""
        return self._starts_s

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, a) at time `t_s`, clamped to [0, duration]: before the start the start state,
        after the end the last waypoint at rest."""
        t = float(t_s)
        if math.isnan(t):
            raise ValueError("sample time is NaN")
        t = min(max(t, 0.0), self.duration_s)
        # The segment whose start is the last one <= t; a waypoint instant belongs to the next
        # segment, whose first sample equals the previous one's last (both at rest there).
        k = max(bisect.bisect_right(self._starts_s, t) - 1, 0)
        local = min(t - self._starts_s[k], self.segment_durations_s[k])
        q, v, a = self._segments[k].at_time(local)
        return np.array(q), np.array(v), np.array(a)

    def sample_grid(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, q, v, a) at t_k = k * dt for k = 0..ceil(duration / dt): what a loop ticking at
        `dt_s` would command. The last sample, at or after the end, is the last waypoint at rest.
        Shapes: t (N,), q, v, a (N, DOF)."""
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        # The 1e-9 absorbs durations that are whole multiples of dt up to rounding, so a 1.0 s
        # plan at 1 ms has 1001 samples, not 1002.
        n = math.ceil(self.duration_s / dt - 1e-9) + 1
        t = np.arange(n) * dt
        q = np.empty((n, DOF))
        v = np.empty((n, DOF))
        a = np.empty((n, DOF))
        for i, ti in enumerate(t):
            q[i], v[i], a[i] = self.sample(ti)
        return t, q, v, a

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return (
            _plan,
            (
                self.start_position_rad,
                self.start_velocity_rad_s,
                self.start_acceleration_rad_s2,
                self.waypoints_rad,
                self.max_velocity_rad_s,
                self.max_acceleration_rad_s2,
                self.max_jerk_rad_s3,
                self.joint_lower_rad,
                self.joint_upper_rad,
            ),
        )


def plan_segments(
    q_start: ArrayLike,
    v_start: ArrayLike,
    waypoints: Sequence[ArrayLike],
    limits: ActuatorLimits,
    joint_lower: ArrayLike,
    joint_upper: ArrayLike,
    *,
    a_start: ArrayLike | None = None,
) -> JointTrajectory:
    """Chain one time-optimal, jerk-limited, time-synchronised Ruckig segment per waypoint.

    Each waypoint is reached at rest (zero velocity and acceleration); all 7 joints of a segment
    start and arrive together (Ruckig's time synchronisation), so the hand moves through its
    pre-shape as one gesture rather than finger by finger. The one exception: from a moving
    start, if the synchronised first segment would leave the joint limits, it is planned per
    joint instead (`segment_synchronized` records it).

    Targets outside `[joint_lower, joint_upper]` are REJECTED, not clamped: a clamped target is a
    different grasp than the one the planner scored, and the house rule is that a bad command
    gets a clear error and changes nothing. The IK stage clamps to the limits itself, so a
    rejection here is a bug upstream worth seeing. The same holds for a start state outside the
    limits, a start speed above the limits, and a start velocity that cannot be braked without
    leaving the joint limits.

    Raises ValueError for NaN or wrongly shaped inputs, TrajectoryError (a ValueError) for a
    request that is well formed but cannot be planned within the limits.
    """
    if a_start is None:
        a_start = np.zeros(DOF)
    waypoints = list(waypoints)
    if not waypoints:
        raise ValueError("plan_segments: at least one waypoint is needed")
    wp = np.stack([_vector(f"waypoint {k}", w) for k, w in enumerate(waypoints)])
    vmax, amax, jmax = _limit_arrays(limits)
    return _plan(
        _vector("q_start", q_start),
        _vector("v_start", v_start),
        _vector("a_start", a_start),
        wp,
        vmax,
        amax,
        jmax,
        *_joint_bounds(joint_lower, joint_upper),
    )


def _plan(
    q0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    waypoints: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
    jmax: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> JointTrajectory:
    """`plan_segments` on validated arrays (also the unpickler of `JointTrajectory`)."""
    for name, x, lim in (("v_start", v0, vmax), ("a_start", a0, amax)):
        over = [i for i in range(DOF) if abs(x[i]) > lim[i] * (1.0 + _LIMIT_REL_EPS)]
        if over:
            raise TrajectoryError(
                f"{name} exceeds its limit on "
                + ", ".join(f"{ACTUATED_JOINTS[i]} ({x[i]:.4g} > {lim[i]:.4g})" for i in over)
            )
    if bad := _outside(q0, lower, upper):
        raise TrajectoryError(
            "start position outside the joint limits: "
            + ", ".join(f"{ACTUATED_JOINTS[i]}={q0[i]:.4f}" for i in bad)
        )
    for k, w in enumerate(waypoints):
        if bad := _outside(w, lower, upper):
            raise TrajectoryError(
                f"waypoint {k} outside the joint limits (rejected, not clamped): "
                + ", ".join(
                    f"{ACTUATED_JOINTS[i]}={w[i]:.4f} not in [{lower[i]:.4f}, {upper[i]:.4f}]"
                    for i in bad
                )
            )

    # Offline calculation needs no control period: one argument (the DoF count) only.
    otg = ruckig.Ruckig(DOF)
    inp = InputParameter(DOF)
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()
    inp.synchronization = Synchronization.Time
    zeros = [0.0] * DOF
    inp.target_velocity = zeros
    inp.target_acceleration = zeros

    segments: list[ruckig.Trajectory] = []
    synchronized: list[bool] = []
    state = (q0.tolist(), v0.tolist(), a0.tolist())
    for k, w in enumerate(waypoints):
        inp.current_position, inp.current_velocity, inp.current_acceleration = state
        inp.target_position = w.tolist()
        # Rest-to-rest segments never leave [start, target]. From a MOVING start, Ruckig's
        # synchronised profile may overshoot a joint limit where each joint's own time-optimal
        # profile (maximal braking first) does not (module docstring): fall back to those; the
        # joints then arrive at different times.
        for sync in (Synchronization.Time, Synchronization.No):
            inp.synchronization = sync
            traj = ruckig.Trajectory(DOF)
            try:
                result = otg.calculate(inp, traj)
            except ruckig.RuckigError as exc:  # raised for inputs Ruckig finds invalid
                raise TrajectoryError(f"segment {k}: Ruckig rejected the input: {exc}") from exc
            if result != Result.Working:
                raise TrajectoryError(f"segment {k}: Ruckig failed with {result.name}")
            if not (bad := _extrema_outside(traj, lower, upper)):
                break
        else:
            raise TrajectoryError(
                f"segment {k} leaves the joint limits (start velocity too high to brake): "
                + "; ".join(bad)
            )
        segments.append(traj)
        synchronized.append(sync == Synchronization.Time)
        state = (w.tolist(), zeros, zeros)

    durations = tuple(float(s.duration) for s in segments)
    starts = tuple(float(x) for x in np.concatenate([[0.0], np.cumsum(durations)[:-1]]))
    frozen = [x.copy() for x in (q0, v0, a0, waypoints, vmax, amax, jmax, lower, upper)]
    for x in frozen:
        x.setflags(write=False)
    return JointTrajectory(*frozen, durations, tuple(synchronized), tuple(segments), starts)


# --------------------------------------------------------------------------------------------
# online: the 1 kHz tracker


class TrackerStatus(IntEnum):
    """What `OnlineTracker` calls return. Negative values are errors; `step()` never raises."""

    WORKING = 0  # moving toward the target
    FINISHED = 1  # at the target, at rest
    NOT_READY = -1  # no state yet: call reset() with the hand's state first; nothing moves
    REFUSED = -2  # a bad command (NaN, wrong shape, out of the joint or speed limits): ignored
    POSITION_LIMITS = -3  # the target's trajectory would leave the joint limits: ignored
    INVALID_INPUT = -4  # Ruckig found its input invalid (should not happen: inputs are checked)
    CALCULATION_FAILED = -5  # Ruckig could not compute a trajectory

    @property
    def is_error(self) -> bool:
        return self.value < 0


_RUCKIG_ERRORS = {
    Result.ErrorInvalidInput: TrackerStatus.INVALID_INPUT,
    Result.ErrorPositionalLimits: TrackerStatus.POSITION_LIMITS,
    Result.ErrorExecutionTimeCalculation: TrackerStatus.CALCULATION_FAILED,
    Result.ErrorSynchronizationCalculation: TrackerStatus.CALCULATION_FAILED,
    Result.Error: TrackerStatus.CALCULATION_FAILED,
}


class OnlineTracker:
    """Jerk-limited tracking of joint targets at a fixed control period, for the control loop.

    Usage per tick: `status = tracker.step()`, then command `tracker.q` (and `v`, `a` for
    feed-forward). Between ticks the supervisor may call `set_target`, `hold` or `set_limits`;
    Ruckig re-plans from the current commanded state (position, velocity AND acceleration) on the
    next tick, so a target change mid-motion stays within the velocity, acceleration and jerk
    limits.

    `q`, `v`, `a` are read-only views of arrays that `step()` overwrites in place: hold on to
    them, do not copy them each tick.

    Not thread-safe: call everything from the control loop's thread.
    """

    def __init__(
        self,
        limits: ActuatorLimits,
        dt_s: float,
        joint_lower: ArrayLike,
        joint_upper: ArrayLike,
    ) -> None:
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        self.dt_s = dt
        self._lower, self._upper = _joint_bounds(joint_lower, joint_upper)
        self._otg = ruckig.Ruckig(DOF, dt)
        self._inp = InputParameter(DOF)
        self._out = OutputParameter(DOF)
        # An offline calculator to vet a new target's whole trajectory before accepting it
        # (Ruckig's free build does not enforce position limits; see the module docstring).
        self._check_otg = ruckig.Ruckig(DOF)
        self._check_traj = ruckig.Trajectory(DOF)
        self._brake_inp = InputParameter(DOF)
        self._brake_inp.control_interface = ControlInterface.Velocity
        self._brake_inp.synchronization = Synchronization.No

        self._zeros = [0.0] * DOF  # preallocated: assigning it to Ruckig allocates nothing
        self._q = np.zeros(DOF)
        self._v = np.zeros(DOF)
        self._a = np.zeros(DOF)
        self.q = self._q.view()
        self.v = self._v.view()
        self.a = self._a.view()
        for view in (self.q, self.v, self.a):
            view.flags.writeable = False
        self._target_q = np.zeros(DOF)
        self._target_v = np.zeros(DOF)
        self._scratch_q = np.zeros(DOF)
        self._scratch_v = np.zeros(DOF)
        self._vmax = np.zeros(DOF)
        self._amax = np.zeros(DOF)
        self._ready = False
        self._moving_target = False  # target velocity != 0: brake to rest once it is reached
        self.last_error: TrackerStatus | None = None  # sticky until reset() or set_target()
        self.invalid_reason = ""  # Ruckig's words for the last INVALID_INPUT
        # Whether the joints of the current motion arrive together; False for hold() and for a
        # retarget whose synchronised profile would have left the joint limits.
        self.synchronized = False
        self.set_limits(limits)

    # -- configuration (may raise: not the per-tick path) --------------------------------------

    def set_limits(self, limits: ActuatorLimits) -> None:
        """Apply new velocity, acceleration and jerk limits (scalars or per-joint (DOF,)) from
        the next tick. Raises ValueError on NaN or non-positive limits and changes nothing.

        Lowered below the current speed, Ruckig first brakes to the new velocity limit within
        the new acceleration and jerk limits, so the velocity exceeds the new limit briefly."""
        vmax, amax, jmax = _limit_arrays(limits)
        self._vmax[:] = vmax
        self._amax[:] = amax
        for inp in (self._inp, self._brake_inp):
            inp.max_velocity = vmax.tolist()
            inp.max_acceleration = amax.tolist()
            inp.max_jerk = jmax.tolist()

    # -- commands (return codes; validated; a refused one changes nothing) ---------------------

    def reset(
        self, q: ArrayLike, v: ArrayLike | None = None, a: ArrayLike | None = None
    ) -> TrackerStatus:
        """Start from the hand's state (q, v, a) and hold there: the target is q at rest.

        Refused (REFUSED, nothing changes) if the state is not finite, q is outside the joint
        limits, or v or a exceed their limits; POSITION_LIMITS (nothing changes) if the hand
        moves so fast toward a limit that no stop within the limits is left (judged by braking
        each joint to rest: a little more room than the hold that follows needs)."""
        try:
            qa = _vector("q", q)
            va = np.zeros(DOF) if v is None else _vector("v", v)
            aa = np.zeros(DOF) if a is None else _vector("a", a)
        except ValueError:
            return TrackerStatus.REFUSED
        if (
            _outside(qa, self._lower, self._upper)
            or np.any(np.abs(va) > self._vmax * (1.0 + _LIMIT_REL_EPS))
            or np.any(np.abs(aa) > self._amax * (1.0 + _LIMIT_REL_EPS))
        ):
            return TrackerStatus.REFUSED
        if not self._stop_stays_within(qa, va, aa):
            return TrackerStatus.POSITION_LIMITS
        self._inp.current_position = qa.tolist()
        self._inp.current_velocity = va.tolist()
        self._inp.current_acceleration = aa.tolist()
        self._q[:] = qa
        self._v[:] = va
        self._a[:] = aa
        self._otg.reset()  # forget the old trajectory: the next update re-plans from this state
        self._ready = True
        self.last_error = None
        self._engage_hold()
        return TrackerStatus.WORKING

    def set_target(self, q_target: ArrayLike, v_target: ArrayLike | float = 0.0) -> TrackerStatus:
        """Track `q_target`, arriving with velocity `v_target` (default: at rest).

        The whole trajectory from the current commanded state is checked before it is accepted;
        refused (nothing changes, the previous target stays) if the target is NaN, misshaped,
        outside the joint limits, `|v_target|` exceeds the velocity limit, or the trajectory
        (including braking to rest after a moving target) would leave the joint limits.

        The joints move time-synchronised (they arrive together) unless, from a moving state,
        the synchronised profile would leave the joint limits or Ruckig cannot synchronise it:
        then each joint follows its own time-optimal profile (`synchronized` tells which).

        A non-zero `v_target` is meant for streaming targets: if no new target comes before it
        is reached, the tracker brakes each joint to rest as fast as the limits allow (Ruckig
        alone would keep moving at `v_target` for ever after reaching it)."""
        if not self._ready:
            return TrackerStatus.NOT_READY
        try:
            self._scratch_q[:] = q_target
            self._scratch_v[:] = v_target
        except (ValueError, TypeError):
            return TrackerStatus.REFUSED
        q, v = self._scratch_q, self._scratch_v
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return TrackerStatus.REFUSED
        if _outside(q, self._lower, self._upper) or np.any(np.abs(v) > self._vmax):
            return TrackerStatus.REFUSED
        moving = bool(np.any(v != 0.0))
        # The brake starts at the first tick at or after the target (see step()): up to one tick
        # past q at velocity v and zero acceleration; check the worst case, q + v*dt (a later
        # start only moves the stop further out).
        if moving and not self._stop_stays_within(q + v * self.dt_s, v, self._zeros):
            return TrackerStatus.POSITION_LIMITS

        inp = self._inp
        previous = (
            inp.target_position,
            inp.target_velocity,
            inp.control_interface,
            inp.synchronization,
        )
        inp.control_interface = ControlInterface.Position
        inp.synchronization = Synchronization.Time
        inp.target_position = q.tolist()
        inp.target_velocity = v.tolist()
        inp.target_acceleration = self._zeros
        _tidy(inp)
        status = self._vet(inp)
        if status.is_error:
            # Retargeting a moving hand: Ruckig's synchronised profile may overshoot a joint
            # limit (seen: 0.25 rad) where each joint's own time-optimal profile does not
            # (module docstring), or its time synchronisation may fail outright on a state
            # near a profile boundary ("error in step 2", seen: a grip update while four
            # fingers decelerated at 21-23 rad/s^2). Take each joint's own profile then: the
            # joints arrive at different times.
            inp.synchronization = Synchronization.No
            status = self._vet(inp)
        if status.is_error:
            (
                inp.target_position,
                inp.target_velocity,
                inp.control_interface,
                inp.synchronization,
            ) = previous
            return status
        self._target_q[:] = q
        self._target_v[:] = v
        self._moving_target = moving
        self.synchronized = inp.synchronization == Synchronization.Time
        self.last_error = None
        return TrackerStatus.WORKING

    def hold(self) -> TrackerStatus:
        """Stop where the hand is now and stay there: target = current commanded position, at
        rest. Used on faults: the hand keeps its grip (it never opens on a fault).

        Each joint stops as fast as its limits allow (no time synchronisation), comes back to
        the position it had when hold() was called, and stays. That stop never leaves the joint
        limits if the motion being stopped did not: maximal braking stops short of any other
        continuation of the same motion. Never refused once the tracker has a state."""
        if not self._ready:
            return TrackerStatus.NOT_READY
        self._engage_hold()
        return TrackerStatus.WORKING

    # -- the per-tick call ----------------------------------------------------------------------

    def step(self) -> TrackerStatus:
        """Advance one control period and write the new command into `q`, `v`, `a`.

        Returns WORKING or FINISHED; on a Ruckig error (which validated commands should never
        cause) it holds instead, records the error in `last_error` and returns it. Allocates
        nothing that outlives the call and never raises."""
        if not self._ready:
            return TrackerStatus.NOT_READY
        out = self._out
        try:
            result = self._otg.update(self._inp, out)
        except Exception:  # a Ruckig exception must not escape into the control loop
            result = Result.ErrorInvalidInput
        if result == Result.Working or result == Result.Finished:
            self._q[:] = out.new_position
            self._v[:] = out.new_velocity
            self._a[:] = out.new_acceleration
            out.pass_to_input(self._inp)
            if result == Result.Working:
                return TrackerStatus.WORKING
            if self._moving_target:
                # Passed a moving target with nothing new to track. Ruckig would go on at the
                # target velocity for ever; brake each joint to rest from the next tick instead.
                # This tick's command is the target extrapolated by under one tick at zero
                # acceleration: the state set_target vetted the stop from.
                self._switch_to_brake()
                return TrackerStatus.WORKING
            return TrackerStatus.FINISHED
        return self._recover(_RUCKIG_ERRORS.get(result, TrackerStatus.CALCULATION_FAILED))

    # -- read-only views ------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def target_q(self) -> np.ndarray:
        """The position being tracked (a copy)."""
        return self._target_q.copy()

    # -- internals ------------------------------------------------------------------------------

    def _engage_hold(self) -> None:
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        # Each joint brakes time-optimally on its own: synchronising them would stretch the
        # faster joints' stops and let them overshoot further.
        inp.synchronization = Synchronization.No
        self.synchronized = False
        inp.target_position = inp.current_position
        inp.target_velocity = self._zeros
        inp.target_acceleration = self._zeros
        self._target_q[:] = self._q
        self._target_v[:] = 0.0
        self._moving_target = False

    def _switch_to_brake(self) -> None:
        inp = self._inp
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.target_velocity = self._zeros
        inp.target_acceleration = self._zeros
        self._moving_target = False

    def _recover(self, status: TrackerStatus) -> TrackerStatus:
        """After a Ruckig error: hold from the last good state; freeze if even that fails."""
        self.last_error = status
        self._engage_hold()
        try:
            result = self._otg.update(self._inp, self._out)
        except Exception:
            result = Result.Error
        if result == Result.Working or result == Result.Finished:
            self._q[:] = self._out.new_position
            self._v[:] = self._out.new_velocity
            self._a[:] = self._out.new_acceleration
            self._out.pass_to_input(self._inp)
        else:
            # Last line: command the last good position at rest; the driver clips the step.
            self._v[:] = 0.0
            self._a[:] = 0.0
        return status

    def _vet(self, inp: InputParameter) -> TrackerStatus:
        """Compute offline the trajectory the next update() will follow and check it."""
        try:
            result = self._check_otg.calculate(inp, self._check_traj)
        except Exception as exc:  # Ruckig's input validation raises
            self.invalid_reason = str(exc)
            return TrackerStatus.INVALID_INPUT
        if result != Result.Working:
            return _RUCKIG_ERRORS.get(result, TrackerStatus.CALCULATION_FAILED)
        if _extrema_outside(self._check_traj, self._lower, self._upper):
            return TrackerStatus.POSITION_LIMITS
        return TrackerStatus.WORKING

    def _stop_stays_within(self, q: np.ndarray, v: np.ndarray, a: ArrayLike) -> bool:
        """Whether stopping each joint as fast as the limits allow from (q, v, a) stays within
        the joint limits. That stop's extreme is also the extreme of hold() from that state."""
        b = self._brake_inp
        b.current_position = q.tolist()
        b.current_velocity = v.tolist()
        b.current_acceleration = list(a)
        b.target_velocity = self._zeros
        b.target_acceleration = self._zeros
        b.target_position = q.tolist()  # unused by the velocity interface, but must be finite
        try:
            if self._check_otg.calculate(b, self._check_traj) != Result.Working:
                return False
        except Exception:
            return False
        return not _extrema_outside(self._check_traj, self._lower, self._upper)


# Below these, a state value is round-off from Ruckig's own integration (seen: 2e-16 rad/s,
# 2e-15 rad/s^2 at rest). Ruckig's profile search can fail on such a residue when the target
# sits within round-off of the current position ("error in step 2"), so they are made exact.
_TINY_V = 1e-10
_TINY_A = 1e-8
_TINY_Q = 1e-10


def _tidy(inp: InputParameter) -> None:
    """Zero round-off velocities and accelerations in the current state, and put a target
    within round-off of the current position exactly on it."""
    cq = inp.current_position
    cv = [0.0 if abs(x) < _TINY_V else x for x in inp.current_velocity]
    ca = [0.0 if abs(x) < _TINY_A else x for x in inp.current_acceleration]
    tq = [c if abs(t - c) < _TINY_Q else t for t, c in zip(inp.target_position, cq, strict=True)]
    inp.current_velocity, inp.current_acceleration, inp.target_position = cv, ca, tq
