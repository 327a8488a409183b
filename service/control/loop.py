"""The control loop: every tick (at most `control.rate_hz`) it reads the hand's state, checks
safety, advances the jerk-limited tracker (Ruckig, `planning.trajectory.OnlineTracker`) and,
at the hand's own rate (`control.hand_command_rate_hz`, the O7 takes about 100 Hz), writes the
joint targets to the hand.

Safety, per tick (each a `ControlEvent` for the supervisor, once per onset):
- no new hand state for `stale_state_ms` (the hand or its link is gone; judged on the loop's
  clock, as the hand stamps its states on its own): hold. When states come again from a hand
  that is not where it was last seen (a new device), hold it where it is measured. From the
  same hand back in place, the joints of fingers in contact keep their command (still
  pressing) and the others are held where they are measured: the command ran on unseen until
  the stall was noticed, and the hand is not driven there blind;
- a joint fault reported by the hand: hold;
- tracking error: a joint whose finger has no contact (`grip.contact_threshold_n`) more than
  `tracking_error_max_rad` from every command it was sent from `tracking_lag_s` before its
  latest state arrived until now (a servo trails a moving command, and a state is a little
  old when it arrives): something the plan did not expect is in the way: hold, and the
  supervisor replans;
- contact on a finger while a motion is contact-guarded (the approach to the pre-shape, which
  the plan keeps clear of the object): the object is not where the plan thought: hold, the
  touching fingers where they are measured (so they do not press on), and the supervisor
  replans;
- an exception inside a tick: hold (the loop never dies on one).
"Hold" stops every joint where it is commanded now, within the actuator limits: a fault never
opens the hand. After a failed closing, `hold(release_blocked=True)` holds a finger joint that
something stops far short of its command, the finger without contact, where it is measured.
At start the loop reads the hand's actual state and holds it: it never commands the hand
anywhere it is not.

Commands come from other threads (the supervisor's asyncio loop) through a small locked inbox,
applied at the start of the next tick: `set_target`, `follow` (waypoints, each reached at rest
before the next: a plan's trajectory), `hold`, `rebase` (a new device: hold where it is
measured). A motion may carry a `tag`: the first command sent to the hand after the motion was
taken up is reported (`MOTION_STARTED`, detail = the tag), which is how the daemon measures a
request's latency to the hand. Events go out through `on_event`, called on the loop's thread
(hand them to asyncio with `call_soon_threadsafe`).

The loop runs on its own thread (`start` / `stop`), timed by `service.control.timing`;
`tick()` is public so tests can drive it with an injected clock and no thread.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS, FINGER_ACTUATED, FINGERS
from drivers.interfaces import Hand
from drivers.types import HandState
from planning.trajectory import OnlineTracker, TrackerStatus
from service.control.timing import PeriodicTimer, TimingStats


class EventKind(StrEnum):
    STARTED = "started"
    TARGET_REACHED = "target_reached"
    STALE_STATE = "stale_state"
    HAND_FAULT = "hand_fault"
    TRACKING_ERROR = "tracking_error"
    TICK_ERROR = "tick_error"
    UNEXPECTED_CONTACT = "unexpected_contact"
    MOTION_STARTED = "motion_started"
    STATE_BACK = "state_back"  # states come again after a stale spell ("in place" / "rebased")
    COMMAND_REFUSED = "command_refused"
    REALTIME = "realtime"  # SCHED_FIFO granted or refused


FAULTS = frozenset(
    {
        EventKind.STALE_STATE,
        EventKind.HAND_FAULT,
        EventKind.TRACKING_ERROR,
        EventKind.TICK_ERROR,
        EventKind.UNEXPECTED_CONTACT,
    }
)
# Faults that say "the world is not as planned" (the supervisor replans) rather than "the
# hardware is in trouble" (the supervisor holds in its fault state).
EXECUTION_HALTS = frozenset({EventKind.TRACKING_ERROR, EventKind.UNEXPECTED_CONTACT})


@dataclass(frozen=True)
class ControlEvent:
    kind: EventKind
    stamp_ns: int
    detail: str = ""

    @property
    def is_fault(self) -> bool:
        return self.kind in FAULTS


# The finger each actuated joint belongs to (ACTUATED_JOINTS order), for the contact exemption.
_JOINT_FINGER = np.array(
    [
        FINGERS.index(f)
        for name in ACTUATED_JOINTS
        for f, js in FINGER_ACTUATED.items()
        if name in js
    ]
)


class _CommandHistory:
    """The last `size` commands sent to the hand, with their times: a ring of preallocated
    arrays. The span since a time is cached until a command is added or the time changes
    (the check asks every tick of a 1 kHz loop; a command is sent every tenth)."""

    def __init__(self, size: int, dof: int) -> None:
        self._t = np.zeros(size, dtype=np.int64)
        self._q = np.zeros((size, dof))
        self._n = 0  # commands written so far (the ring's head is at n % size)
        self._cached: tuple[int, int, np.ndarray, np.ndarray] | None = None

    def clear(self) -> None:
        self._n = 0
        self._cached = None

    def push(self, t_ns: int, q: np.ndarray) -> None:
        k = self._n % len(self._t)
        self._t[k] = t_ns
        self._q[k] = q
        self._n += 1

    def span_since(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Per joint, the lowest and highest command sent since t_ns (+inf and -inf: none)."""
        c = self._cached
        if c is not None and c[0] == self._n and c[1] == t_ns:
            return c[2], c[3]
        m = min(self._n, len(self._t))
        recent = self._q[:m][self._t[:m] >= t_ns]
        if len(recent):
            lo, hi = recent.min(axis=0), recent.max(axis=0)
        else:
            lo = np.full(self._q.shape[1], np.inf)
            hi = np.full(self._q.shape[1], -np.inf)
        self._cached = (self._n, t_ns, lo, hi)
        return lo, hi


class ControlLoop:
    """See the module docstring. `joint_lower` / `joint_upper`: the actuated joints' limits."""

    def __init__(
        self,
        hand: Hand,
        settings: GraspdSettings,
        joint_lower: Sequence[float],
        joint_upper: Sequence[float],
        *,
        on_event: Callable[[ControlEvent], None] | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        c = settings.control
        self._hand = hand
        self._period_s = 1.0 / c.rate_hz
        self._spin_s = c.spin_us * 1e-6
        self._switch_s = c.switch_interval_us * 1e-6
        self._decimation = max(1, round(c.rate_hz / c.hand_command_rate_hz))
        self._stale_ns = int(c.stale_state_ms * 1e6)
        self._track_max = c.tracking_error_max_rad
        self._contact_n = settings.grip.contact_threshold_n
        self._sched_fifo = c.sched_fifo
        self._fifo_priority = c.fifo_priority
        self._lower = np.array(joint_lower, dtype=np.float64)
        self._upper = np.array(joint_upper, dtype=np.float64)
        self._tracker = OnlineTracker(settings.actuators, self._period_s, self._lower, self._upper)
        self._on_event = on_event or (lambda e: None)
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._inbox: deque[tuple[str, object, str | None, bool, bool]] = deque()
        self._waypoints: deque[np.ndarray] = deque()
        self._active: set[EventKind] = set()  # faults currently on (reported once per onset)
        self._moving = False
        self._guard = False  # contact on any finger halts the current motion
        self._touching_at_start = np.zeros(len(FINGERS), dtype=bool)
        self._track = True  # the current motion is checked for tracking error
        self._tag: str | None = None  # reported with the first command of the motion
        self._ticks = 0
        self._last_stamp: int | None = None
        self._last_change_ns = 0
        self._last_positions = np.zeros(len(ACTUATED_JOINTS))  # measured when last seen
        # The commands sent to the hand in the recent past, for the tracking check: as many
        # as the lag window plus a stale spell can span.
        self._lag_ns = int(c.tracking_lag_s * 1e9)
        sent = c.hand_command_rate_hz * (c.tracking_lag_s + c.stale_state_ms * 1e-3)
        self._recent = _CommandHistory(int(np.ceil(sent)) + 2, len(ACTUATED_JOINTS))
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.stats = TimingStats()
        self.last_state: HandState | None = None
        self.scheduling = "normal scheduling"  # what the loop's thread got

    # --- commands (any thread) ---------------------------------------------------------------

    def set_target(
        self, q: Sequence[float], *, tag: str | None = None, check_tracking: bool = True
    ) -> None:
        """Go to q. Without `check_tracking` the motion is not halted for lagging joints:
        for opening the hand (release), where a lagging finger endangers nothing and a halt
        would leave the hand half open."""
        self._post("target", np.array(q, dtype=np.float64), tag, False, check_tracking)

    def follow(
        self,
        waypoints: Sequence[Sequence[float]],
        *,
        tag: str | None = None,
        guard_contact: bool = False,
    ) -> None:
        """Go through the waypoints in order, each reached at rest before the next. With
        `guard_contact`, any finger's contact on the way halts the motion (a fault)."""
        self._post("follow", [np.array(w, dtype=np.float64) for w in waypoints], tag, guard_contact)

    def hold(self, release_blocked: bool = False) -> None:
        """Stop every joint where it is commanded now. With `release_blocked` (a closing the
        grip gave up on), a blocked joint of a finger without contact is held where it is
        measured instead (`_release_blocked`)."""
        self._post("hold", bool(release_blocked))

    def rebase(self) -> None:
        """Hold where the hand is measured now and clear the faults: for a device that came
        back new (a restarted simulator, a re-initialised hand), whose old targets mean nothing."""
        self._post("rebase", None)

    def _post(
        self,
        kind: str,
        value: object,
        tag: str | None = None,
        guard: bool = False,
        track: bool = True,
    ) -> None:
        with self._lock:
            self._inbox.append((kind, value, tag, guard, track))

    @property
    def commanded(self) -> np.ndarray:
        """The joint command of the last tick (a copy)."""
        return np.array(self._tracker.q)

    @property
    def faults(self) -> frozenset[EventKind]:
        return frozenset(self._active)

    # --- the loop ----------------------------------------------------------------------------

    def begin(self, state: HandState, hold_at: np.ndarray | None = None) -> None:
        """Take the hand's actual state as the start and hold it there; or, resuming a grip
        found in place, hold at `hold_at` from the first tick (see `start`)."""
        status = self._tracker.reset(state.positions_rad if hold_at is None else hold_at)
        if status.is_error:
            # Moving too fast to stop inside the limits, or outside them: hold where it is
            # measured, at rest (the hand's own firmware brakes); still never open.
            self._tracker.reset(np.clip(state.positions_rad, self._lower, self._upper))
        self.last_state = state
        self._last_stamp, self._last_change_ns = state.stamp_ns, self._clock_ns()
        self._last_positions = np.array(state.positions_rad, dtype=np.float64)
        self._recent.clear()
        self._emit(EventKind.STARTED, f"holding the measured state (tracker: {status.name})")

    def _reanchor(self, state: HandState) -> None:
        """The same hand is back after a stall. Until the stall was noticed the command ran on
        where the hand could not follow (a fast pre-shape moves a joint 0.6 rad in 200 ms), and
        the hold then braked it there. Driving the hand to it now would finish a motion
        nobody watched, and trip the tracking check while the hand caught up. The fingers in
        contact keep their command: they press on what the hand holds."""
        touching = state.contact_n[_JOINT_FINGER] >= self._contact_n
        q = np.where(touching, self._tracker.q, state.positions_rad)
        self._waypoints.clear()
        self._moving = self._guard = False
        self._tag = None
        if self._tracker.reset(q).is_error:
            self._tracker.reset(np.clip(q, self._lower, self._upper))
        self._recent.clear()

    def _release_blocked(self) -> None:
        """`hold(release_blocked=True)`, after a closing the grip gave up on: a joint of a
        finger without contact that something stops far short of its command (more than
        `tracking_error_max_rad`, its touch too light to count) is held where it is measured.
        Held at its command, it would keep driving into what stops it, and the tracking check,
        on again with the hold, would fault the hand at once (a trial's pinky, 0.71 rad short
        on an object it barely touched). The command steps back to where the joint already
        is, so nothing moves; every other joint brakes to a stop as `hold` does, and fingers
        in contact keep their command: they press on what the hand holds. Only then: a finger
        pressing on a held object is also commanded `press_rad` past where it is, and a slip
        that drops its reading for a moment must not make a hold let it go."""
        state = self.last_state
        if state is None:
            return
        free = state.contact_n[_JOINT_FINGER] < self._contact_n
        blocked = free & (np.abs(self._tracker.q - state.positions_rad) > self._track_max)
        if blocked.any():
            self._hold_where_measured(state, blocked)

    def tick(self) -> TrackerStatus:
        """One control period (see the module docstring). Never raises."""
        try:
            return self._tick()
        except Exception as exc:  # the loop must not die, and must not let go
            self._tracker.hold()
            self._fault(EventKind.TICK_ERROR, f"{type(exc).__name__}: {exc}")
            return TrackerStatus.WORKING

    def _tick(self) -> TrackerStatus:
        now = self._clock_ns()
        state = self._hand.state()
        self.last_state = state
        self._apply_inbox()
        # Staleness is judged on this loop's clock by when the state last changed: the hand's
        # stamp is on its own clock (the simulator's, a driver's), only compared with itself.
        if state.stamp_ns != self._last_stamp:
            came_back = EventKind.STALE_STATE in self._active
            self._last_stamp, self._last_change_ns = state.stamp_ns, now
            jumped = np.abs(state.positions_rad - self._last_positions) > self._track_max
            self._last_positions = np.array(state.positions_rad, dtype=np.float64)
            if came_back and np.any(jumped):
                # The hand is back but not where it was last seen: a new device (a restarted
                # simulator, a re-initialised hand). Its old targets mean nothing now; hold it
                # where it is rather than drive it there. (A hand that merely lagged its
                # command before the stall is back where it was: in place.)
                self.begin(state)
                self._emit(EventKind.STATE_BACK, "rebased: the hand came back elsewhere")
            elif came_back:
                self._reanchor(state)
                self._emit(EventKind.STATE_BACK, "in place")
        stale = now - self._last_change_ns > self._stale_ns
        if stale:
            age_ms = (now - self._last_change_ns) / 1e6
            self._fault(EventKind.STALE_STATE, f"no new hand state for {age_ms:.0f} ms")
        else:
            self._clear(EventKind.STALE_STATE)
        if state.faulted:
            bad = [f"{ACTUATED_JOINTS[i]}: {f!r}" for i, f in enumerate(state.faults) if f]
            self._fault(EventKind.HAND_FAULT, ", ".join(bad))
        else:
            self._clear(EventKind.HAND_FAULT)
        status = self._tracker.step()
        if not stale:  # a stale state is its own fault
            self._check_tracking(state)
        if self._guard and self._moving:
            # Fingers already touching when the motion began (a replan from a grip) are not
            # news; any other finger's contact is.
            touching = np.flatnonzero(
                (state.contact_n >= self._contact_n) & ~self._touching_at_start
            )
            if len(touching):  # a fault ends the guard: this runs once per onset
                names = ", ".join(FINGERS[i] for i in touching)
                self._fault(EventKind.UNEXPECTED_CONTACT, f"contact on {names} before the grasp")
                # The fingers that made it stop where they are: braked from their command,
                # which runs on past the touch (0.1-0.15 rad from full speed), they would press
                # into what they met with their force limit until the replan moves them.
                self._hold_where_measured(state, np.isin(_JOINT_FINGER, touching))
        if status == TrackerStatus.FINISHED and self._moving:
            if self._waypoints and not self._active:
                self._accept(self._waypoints.popleft())
            else:
                self._moving = False
                self._emit(EventKind.TARGET_REACHED, "")
        if self._ticks % self._decimation == 0:
            sent = np.array(self._tracker.q)
            self._hand.command(sent)
            self._recent.push(now, sent)
            if self._tag is not None:
                tag, self._tag = self._tag, None
                self._emit(EventKind.MOTION_STARTED, tag)
        self._ticks += 1
        return status

    def _apply_inbox(self) -> None:
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        for kind, value, tag, guard, track in items:
            if kind == "hold":
                self._waypoints.clear()
                self._tracker.hold()
                if value:
                    self._release_blocked()
                self._moving = self._guard = False
                self._tag, self._track = None, True
            elif kind == "rebase":
                self._waypoints.clear()
                self._moving = False
                self._active.clear()
                self.begin(self.last_state)  # type: ignore[arg-type]
            elif self._active:
                self._emit(
                    EventKind.COMMAND_REFUSED, f"{kind} refused during {sorted(self._active)}"
                )
            elif kind == "target":
                self._waypoints.clear()
                self._guard, self._tag, self._track = guard, tag, track
                self._accept(value)  # type: ignore[arg-type]
            elif kind == "follow":
                self._waypoints = deque(value)  # type: ignore[arg-type]
                self._guard, self._tag, self._track = guard, tag, track
                if self.last_state is not None:
                    self._touching_at_start = self.last_state.contact_n >= self._contact_n
                if self._waypoints:
                    self._accept(self._waypoints.popleft())

    def _accept(self, q: np.ndarray) -> None:
        status = self._tracker.set_target(q)
        if status.is_error:
            # The motion ends here, unfinished: no TARGET_REACHED for it (the supervisor hears
            # COMMAND_REFUSED instead); the tracker keeps its previous, valid target.
            self._waypoints.clear()
            self._tag = None
            self._moving = False
            why = f" ({self._tracker.invalid_reason})" if status.name == "INVALID_INPUT" else ""
            self._emit(
                EventKind.COMMAND_REFUSED, f"target refused by the tracker: {status.name}{why}"
            )
            return
        self._moving = True

    def _check_tracking(self, state: HandState) -> None:
        # A servo trails a moving command by up to `tracking_lag_s`, and keeps catching up a
        # moment after the command stops; a state says where the hand was when it arrived.
        # So a joint is judged against every command from the lag before its state arrived
        # until now: only one further than `tracking_error_max_rad` from all of them is
        # stopped by something. (Bounding the error by the command's speed now, as this
        # did first, faulted a hand still catching up with a command that had just stopped:
        # under load the simulated servo trailed the thumb's 3 rad/s swing by 0.5 rad.)
        if not self._track:
            return  # an opening motion (and the rest after it) until the next command
        lo, hi = self._recent.span_since(self._last_change_ns - self._lag_ns)
        now_q = self._tracker.q  # the command of this tick, not yet sent
        lo, hi = np.minimum(lo, now_q), np.maximum(hi, now_q)
        q = state.positions_rad
        err = np.maximum(np.maximum(lo - q, q - hi), 0.0)
        free = state.contact_n[_JOINT_FINGER] < self._contact_n
        bad = np.flatnonzero(free & (err > self._track_max))
        if len(bad):
            self._fault(
                EventKind.TRACKING_ERROR,
                f"joints {bad.tolist()} off their command by up to {err[bad].max():.2f} rad",
            )

    def _hold_where_measured(self, state: HandState, joints: np.ndarray) -> None:
        """The `joints` (a (7,) mask) stop at rest where `state` measures them; the others
        keep their command and its motion (a `hold` brakes them). A measured joint a hair
        outside its limit (a servo pushed against its stop, the simulator's solver) is taken at
        the limit: unclipped, the tracker refused the state, and the joint kept its command."""
        q, v, a = self._tracker.q, self._tracker.v, self._tracker.a
        measured = np.clip(state.positions_rad, self._lower, self._upper)
        status = self._tracker.reset(
            np.where(joints, measured, q),
            np.where(joints, 0.0, v),
            np.where(joints, 0.0, a),
        )
        if status.is_error:
            self._tracker.hold()  # the measured state is not a valid one: hold the command

    def _fault(self, kind: EventKind, detail: str) -> None:
        if kind not in self._active:
            self._active.add(kind)
            self._waypoints.clear()
            self._tracker.hold()
            self._moving = self._guard = False
            self._tag = None
            self._emit(kind, detail)

    def _clear(self, kind: EventKind) -> None:
        # Stale state and hand faults clear themselves when the hand recovers; the loop keeps
        # holding until the supervisor commands again. A tracking error stays until `hold`.
        self._active.discard(kind)

    def acknowledge(self) -> None:
        """The supervisor has handled the faults (replanned): commands are accepted again."""
        with self._lock:
            self._active.clear()

    def _emit(self, kind: EventKind, detail: str) -> None:
        # A listener's bug must not stop the loop.
        with contextlib.suppress(Exception):
            self._on_event(ControlEvent(kind, self._clock_ns(), detail))

    # --- the thread --------------------------------------------------------------------------

    def start(
        self,
        first_state_timeout_s: float = 10.0,
        resume: Callable[[HandState], np.ndarray | None] | None = None,
    ) -> None:
        """Read the hand's state (waiting up to the timeout for one), hold it, and run the loop
        on its own thread. Raises TimeoutError when the hand gives no state.

        `resume(state)` may return the command to hold instead of the measured positions: a
        daemon restarted while the hand grips keeps pressing the fingers in contact past where
        they are measured (they are blocked by the object, so nothing moves), from the very
        first tick; holding the measured positions would relax the grip until grip control
        took over, long enough to drop what the hand holds."""
        deadline = time.monotonic() + first_state_timeout_s
        state = None
        while state is None:
            try:
                state = self._hand.state()
            except Exception:
                if time.monotonic() > deadline:
                    raise TimeoutError("the hand gave no state to start from") from None
                time.sleep(0.01)
        hold_at = None if resume is None else resume(state)
        self.begin(state, None if hold_at is None else np.asarray(hold_at, dtype=np.float64))
        # The GIL switch interval: another Python thread holding the GIL delays a tick by up to
        # this (the default, 5 ms, would cost whole periods; the field notes).
        sys.setswitchinterval(self._switch_s)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="graspd-control", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the loop's thread; the hand keeps its last targets (it holds)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        if self._sched_fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._fifo_priority))
                self.scheduling = f"SCHED_FIFO priority {self._fifo_priority}"
            except (OSError, AttributeError) as exc:
                self.scheduling = f"SCHED_FIFO refused ({exc}); normal scheduling"
            self._emit(EventKind.REALTIME, self.scheduling)
        timer = PeriodicTimer(self._period_s, self._spin_s, stats=self.stats)
        while not self._stop.is_set():
            timer.wait()
            self.tick()
