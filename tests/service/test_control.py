"""The control loop and its timer, driven by injected clocks (no wall-clock assertions).

Truth: the actuator limits from config (commands must stay within them), the hand's own
reported state (the loop must start by holding it), and hand-made faults."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from config import load_settings, urdf_path
from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.interfaces import Hand
from drivers.types import HandState, JointFault
from planning.hand_model import HandModel
from service.control.loop import ControlLoop, EventKind
from service.control.timing import PeriodicTimer

SETTINGS = load_settings(env={})
MODEL = HandModel.from_urdf(urdf_path("left"))
LO, HI = MODEL.lower_act, MODEL.upper_act
DT_NS = int(1e9 / SETTINGS.control.rate_hz)


class FakeClock:
    """Monotonic nanoseconds that advance one control period per `advance()`."""

    def __init__(self) -> None:
        self.t = 1_000_000_000

    def __call__(self) -> int:
        return self.t

    def advance(self, ns: int = DT_NS) -> None:
        self.t += ns


class FakeHand(Hand):
    """A hand whose joints go where commanded (unless blocked), with a settable contact
    signal, faults and a frozen state stamp."""

    def __init__(self, clock: FakeClock, q0: np.ndarray) -> None:
        self.clock = clock
        self.q = np.array(q0, dtype=float)
        self.commands: list[np.ndarray] = []
        self.blocked: dict[int, float] = {}
        self.contact = np.zeros(5)
        self.faults = (JointFault.NONE,) * 7
        self.frozen_at: int | None = None
        self.stalled = False

    def command(self, positions_rad: np.ndarray) -> None:
        self.commands.append(np.array(positions_rad))
        if self.stalled:
            return  # a stalled simulator (or link): the commands go nowhere, the hand stays
        self.q = np.array(positions_rad, dtype=float)
        for j, v in self.blocked.items():
            self.q[j] = v

    def state(self) -> HandState:
        stamp = self.clock() if self.frozen_at is None else self.frozen_at
        return HandState(
            stamp_ns=stamp,
            positions_rad=self.q.copy(),
            velocities_rad_s=np.zeros(7),
            joint_names=ACTUATED_JOINTS,
            full_positions_rad=self.q.copy(),
            full_velocities_rad_s=np.zeros(7),
            contact_n=self.contact.copy(),
            faults=self.faults,
        )

    def set_force_limits(self, force_n) -> None:
        pass


def make(q0=None):
    clock = FakeClock()
    hand = FakeHand(clock, LO + 0.3 * (HI - LO) if q0 is None else q0)
    events = []
    loop = ControlLoop(hand, SETTINGS, LO, HI, on_event=events.append, clock_ns=clock)
    loop.begin(hand.state())
    return loop, hand, clock, events


def run(loop: ControlLoop, clock: FakeClock, ticks: int) -> list:
    out = []
    for _ in range(ticks):
        out.append(loop.tick())
        clock.advance()
    return out


def test_it_starts_by_holding_the_measured_state() -> None:
    q0 = LO + np.array([0.2, 0.5, 0.1, 0.7, 0.6, 0.5, 0.4]) * (HI - LO)
    loop, hand, clock, events = make(q0)
    run(loop, clock, 50)
    assert events[0].kind == EventKind.STARTED
    assert hand.commands and all(np.allclose(c, q0, atol=1e-12) for c in hand.commands)


def test_a_target_is_reached_within_the_actuator_limits_at_the_hands_rate() -> None:
    loop, hand, clock, events = make()
    target = LO + 0.8 * (HI - LO)
    loop.set_target(target)
    statuses = run(loop, clock, 4000)
    assert EventKind.TARGET_REACHED in [e.kind for e in events]
    assert np.allclose(hand.commands[-1], target, atol=1e-9)
    # 100 Hz commands from a 1 kHz loop: one every 10 ticks.
    decimation = round(SETTINGS.control.rate_hz / SETTINGS.control.hand_command_rate_hz)
    assert len(hand.commands) == -(-4000 // decimation)
    # Speed between consecutive commands within the velocity limit.
    dt = decimation / SETTINGS.control.rate_hz
    speeds = np.abs(np.diff(np.array(hand.commands), axis=0)) / dt
    assert speeds.max() <= SETTINGS.actuators.max_velocity_rad_s * (1 + 1e-6)
    assert not any(s.is_error for s in statuses)


def test_waypoints_are_followed_in_order() -> None:
    loop, _hand, clock, events = make()
    a, b = LO + 0.6 * (HI - LO), LO + 0.2 * (HI - LO)
    loop.follow([a, b])
    seen_a = False
    for _ in range(8000):
        loop.tick()
        clock.advance()
        seen_a |= bool(np.allclose(loop.commanded, a, atol=1e-6))
    assert seen_a and np.allclose(loop.commanded, b, atol=1e-9)
    assert [e.kind for e in events].count(EventKind.TARGET_REACHED) == 1


def test_a_stale_state_holds_and_refuses_commands() -> None:
    loop, hand, clock, events = make()
    loop.set_target(LO + 0.9 * (HI - LO))
    run(loop, clock, 100)
    hand.frozen_at = clock()
    run(loop, clock, int(SETTINGS.control.stale_state_ms) + 5)
    assert EventKind.STALE_STATE in [e.kind for e in events]
    run(loop, clock, 3000)
    # Once stopped it stays (the hold brakes within the limits, then stays put).
    assert np.allclose(loop.commanded, run_and_read(loop, clock, 100), atol=1e-12)
    loop.set_target(LO)  # opening is refused while the fault is on
    run(loop, clock, 50)
    assert EventKind.COMMAND_REFUSED in [e.kind for e in events]
    assert not np.allclose(loop.commanded, LO)


def run_and_read(loop: ControlLoop, clock: FakeClock, ticks: int) -> np.ndarray:
    run(loop, clock, ticks)
    return loop.commanded


def test_a_hand_fault_holds_the_grip() -> None:
    loop, hand, clock, events = make()
    loop.set_target(LO + 0.9 * (HI - LO))
    run(loop, clock, 200)
    hand.faults = (JointFault.NONE,) * 3 + (JointFault.OVER_CURRENT,) + (JointFault.NONE,) * 3
    run(loop, clock, 1)
    fault = [e for e in events if e.kind == EventKind.HAND_FAULT]
    assert fault and "index_mcp_pitch" in fault[0].detail
    stopped = run_and_read(loop, clock, 3000)
    assert np.allclose(run_and_read(loop, clock, 200), stopped, atol=1e-12)
    assert np.all(stopped >= LO + 0.3 * (HI - LO) - 0.05)  # it did not open


def test_a_blocked_joint_without_contact_is_a_tracking_error_but_a_touching_one_is_not() -> None:
    loop, hand, clock, events = make()
    j = ACTUATED_JOINTS.index("index_mcp_pitch")
    hand.blocked[j] = float(hand.q[j])
    hand.contact[1] = 1.0  # the index presses on something: expected, no fault
    loop.set_target(LO + 0.9 * (HI - LO))
    run(loop, clock, 2000)
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]
    hand.contact[1] = 0.0  # blocked with no contact: something unplanned is in the way
    run(loop, clock, 10)
    assert EventKind.TRACKING_ERROR in [e.kind for e in events]


def closed_on_something_too_light_to_count(pinky_at: float | None = None):
    """A closing (unchecked, as grip control commands it) whose pinky an object stops 0.7 rad
    short (or at `pinky_at`), its touch below the contact threshold; the thumb presses on it
    with contact."""
    loop, hand, clock, events = make()
    pinky, thumb = ACTUATED_JOINTS.index("pinky_mcp_pitch"), 1
    stop = float(hand.q[pinky]) if pinky_at is None else pinky_at
    hand.blocked = {pinky: stop, thumb: float(hand.q[thumb])}
    hand.contact[0] = 2.0  # the thumb's finger; the pinky reads nothing
    target = LO + 0.9 * (HI - LO)
    loop.set_target(target, check_tracking=False)
    run(loop, clock, 3000)
    assert loop.commanded[pinky] - hand.q[pinky] > 0.5  # driven on, far past where it is
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]
    return loop, hand, clock, events, pinky, thumb, target


def test_holding_a_closing_the_grip_gave_up_on_stops_driving_the_blocked_finger() -> None:
    loop, hand, clock, events, pinky, thumb, target = closed_on_something_too_light_to_count()
    loop.hold(release_blocked=True)
    run(loop, clock, 3000)
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]
    q = loop.commanded
    assert q[pinky] == pytest.approx(hand.q[pinky], abs=1e-9)  # held where it is
    assert q[thumb] == pytest.approx(target[thumb], abs=1e-9)  # in contact: still pressing
    free = [j for j in range(7) if j not in (pinky, thumb)]
    assert np.allclose(q[free], target[free], atol=1e-9)  # the others where they were sent
    # Holding the measured pinky, the next checked motion starts from where the hand is.
    loop.set_target(loop.commanded)
    run(loop, clock, 200)
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]


def test_a_blocked_finger_read_a_hair_past_its_limit_is_held_at_the_limit() -> None:
    """A pinky stopped at its open stop, read 1e-6 rad beyond it (as the simulator reads a
    joint pushed against its stop): held at the limit, not left driving at its command."""
    loop, _, clock, events, pinky, _, _ = closed_on_something_too_light_to_count(
        pinky_at=float(LO[ACTUATED_JOINTS.index("pinky_mcp_pitch")]) - 1e-6
    )
    loop.hold(release_blocked=True)
    run(loop, clock, 3000)
    assert loop.commanded[pinky] == pytest.approx(LO[pinky], abs=1e-9)
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]


def test_a_plain_hold_keeps_every_command_and_a_blocked_free_finger_faults() -> None:
    # The rule for the other holds (an object that moved, a fault): nothing is let go, not
    # even a finger whose contact reading dropped for a moment while it presses.
    loop, _, clock, events, pinky, _, target = closed_on_something_too_light_to_count()
    loop.hold()
    run(loop, clock, 50)
    assert loop.commanded[pinky] == pytest.approx(target[pinky], abs=1e-9)
    assert EventKind.TRACKING_ERROR in [e.kind for e in events]


def test_a_bad_target_is_refused_and_nothing_moves() -> None:
    loop, _hand, clock, events = make()
    before = loop.commanded
    loop.set_target(np.full(7, np.nan))
    run(loop, clock, 100)
    assert EventKind.COMMAND_REFUSED in [e.kind for e in events]
    assert np.allclose(loop.commanded, before)


def test_a_tick_that_raises_holds() -> None:
    loop, hand, clock, events = make()

    def broken() -> HandState:
        raise RuntimeError("bus error")

    loop.set_target(LO + 0.9 * (HI - LO))
    run(loop, clock, 100)
    hand.state = broken  # type: ignore[method-assign]
    run(loop, clock, 5)
    assert any(e.kind == EventKind.TICK_ERROR and "bus error" in e.detail for e in events)


class StepClock:
    """A clock for the timer: each reading advances `step` seconds; sleeps advance it too."""

    def __init__(self, step: float) -> None:
        self.t, self.step, self.slept = 0.0, step, []

    def __call__(self) -> float:
        self.t += self.step
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def test_the_timer_sleeps_then_spins_to_each_deadline() -> None:
    clock = StepClock(1e-5)
    timer = PeriodicTimer(1e-3, 2e-4, clock=clock, sleep=clock.sleep)
    deadlines = [timer.wait() for _ in range(20)]
    assert np.allclose(np.diff(deadlines), 1e-3)
    # Each wait slept all but the spin margin (minus the clock's own step), then spun.
    assert all(0.7e-3 <= s <= 0.8e-3 for s in clock.slept[1:])
    s = timer.stats.summary()
    assert s.ticks == 20 and s.overruns == 0 and s.max_us <= 10.0 + 1e-6


def test_an_overrun_skips_the_missed_deadlines() -> None:
    clock = StepClock(1e-5)
    timer = PeriodicTimer(1e-3, 2e-4, clock=clock, sleep=clock.sleep)
    d0 = timer.wait()
    clock.t += 3.5e-3  # a 3.5 ms stall
    d1 = timer.wait()
    assert timer.stats.overruns == 1
    # The missed deadlines are skipped (no burst of catch-up ticks), the phase kept: this tick
    # fires at once for the last deadline passed, the next one on the grid.
    assert d1 - d0 == pytest.approx(3e-3)
    assert timer.stats.summary().max_us == pytest.approx(500.0, abs=50.0)  # + clock steps
    assert timer.wait() - d1 == pytest.approx(1e-3)


def test_the_thread_runs_and_stops_holding() -> None:
    hand = FakeHand(FakeClock(), LO + 0.3 * (HI - LO))
    hand.clock = time.monotonic_ns  # type: ignore[assignment]  (real time here)
    events = []
    fast = dataclasses.replace(
        SETTINGS,
        control=dataclasses.replace(SETTINGS.control, rate_hz=200.0, hand_command_rate_hz=100.0),
    )
    loop = ControlLoop(hand, fast, LO, HI, on_event=events.append)
    loop.start()
    try:
        deadline = time.monotonic() + 10.0
        while loop.stats.ticks < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert loop.running and loop.stats.ticks >= 20
    finally:
        loop.stop()
    assert not loop.running
    assert all(np.allclose(c, LO + 0.3 * (HI - LO)) for c in hand.commands)


def test_a_tagged_motion_reports_its_first_command_to_the_hand() -> None:
    loop, hand, clock, events = make()
    run(loop, clock, 3)  # off the hand's 100 Hz phase
    target = LO + 0.6 * (HI - LO)
    asked = clock()
    loop.follow([target], tag="g7")
    sent_at = None
    for _ in range(30):
        n = len(hand.commands)
        loop.tick()
        if sent_at is None and len(hand.commands) > n:
            sent_at = clock()
        clock.advance()
    (started,) = [e for e in events if e.kind == EventKind.MOTION_STARTED]
    decimation = round(SETTINGS.control.rate_hz / SETTINGS.control.hand_command_rate_hz)
    # Reported at the first command sent after the motion was taken up: within one hand
    # period of the request, on the tick that sent it.
    assert started.detail == "g7" and started.stamp_ns == sent_at
    assert asked <= started.stamp_ns <= asked + decimation * DT_NS


def test_contact_on_a_guarded_approach_halts_it() -> None:
    loop, hand, clock, events = make()
    loop.follow([LO + 0.9 * (HI - LO)], guard_contact=True)
    run(loop, clock, 100)
    hand.contact[2] = 2 * SETTINGS.grip.contact_threshold_n
    run(loop, clock, 1)
    halts = [e for e in events if e.kind == EventKind.UNEXPECTED_CONTACT]
    assert halts and "middle" in halts[0].detail
    held = loop.commanded
    run(loop, clock, 2000)
    assert np.max(np.abs(loop.commanded - held)) < 0.1  # it brakes, it does not go on
    assert EventKind.TARGET_REACHED not in [e.kind for e in events]


@pytest.mark.parametrize(
    "finger, joint", [("index", "index_mcp_pitch"), ("thumb", "thumb_cmc_roll")]
)
def test_an_unexpected_contact_stops_the_touching_finger_where_it_is(finger, joint) -> None:
    """The finger that met something is held where the hand measures it, not braked from its
    command, which would run on past the touch and press into it; the others brake. The
    thumb's yaw reads a hair under its lower limit, as the simulator's does at its stop: it
    is held at the limit."""
    loop, hand, clock, events = make(LO.copy())
    j = ACTUATED_JOINTS.index(joint)
    mine = [k for k, name in enumerate(ACTUATED_JOINTS) if name.startswith(finger)]
    yaw = ACTUATED_JOINTS.index("thumb_cmc_yaw")
    hand.blocked[yaw] = LO[yaw] - 1e-6
    loop.follow([LO + 0.9 * (HI - LO)], guard_contact=True)
    for _ in range(5000):
        loop.tick()
        clock.advance()
        if hand.q[j] >= LO[j] + 0.3:
            break
    assert loop.commanded[j] >= LO[j] + 0.3  # at speed: moving through the touch
    hand.blocked[j] = float(hand.q[j])  # the object stops it here
    hand.contact[FINGERS.index(finger)] = 2 * SETTINGS.grip.contact_threshold_n
    touch = np.clip(hand.q[mine], LO[mine], HI[mine])
    others = [k for k in range(7) if k not in mine]
    before = loop.commanded.copy()
    sent = len(hand.commands)
    run(loop, clock, 1000)
    assert [e.kind for e in events].count(EventKind.UNEXPECTED_CONTACT) == 1
    held = np.array([c[mine] for c in hand.commands[sent:]])
    assert len(held) and np.allclose(held, touch, atol=1e-9)
    # The other joints brake from where they were commanded: onward a little, then still.
    braked = loop.commanded[others] - before[others]
    assert np.all(braked >= -1e-9) and np.any(braked > 1e-3) and np.all(braked < 0.3)


def test_an_unguarded_closing_may_touch() -> None:
    loop, hand, clock, events = make()
    hand.contact[:] = 2 * SETTINGS.grip.contact_threshold_n
    loop.set_target(LO + 0.5 * (HI - LO))
    run(loop, clock, 3000)
    assert EventKind.UNEXPECTED_CONTACT not in [e.kind for e in events]
    assert EventKind.TARGET_REACHED in [e.kind for e in events]


def test_a_hand_that_comes_back_elsewhere_is_held_where_it_is() -> None:
    """A restarted simulator's hand starts somewhere new: its old targets are not driven."""
    loop, hand, clock, events = make()
    grip = LO + 0.8 * (HI - LO)
    loop.set_target(grip)
    run(loop, clock, 3000)
    hand.frozen_at = clock()
    run(loop, clock, int(SETTINGS.control.stale_state_ms) + 20)
    assert EventKind.STALE_STATE in loop.faults
    hand.frozen_at = None
    hand.q = LO.copy()  # the new device: open
    n = len(hand.commands)
    run(loop, clock, 200)
    assert all(np.allclose(c, LO, atol=1e-9) for c in hand.commands[n:])
    assert EventKind.STALE_STATE not in loop.faults
    (back,) = [e for e in events if e.kind == EventKind.STATE_BACK]
    assert back.detail.startswith("rebased")


def test_a_link_blip_keeps_the_grip_targets() -> None:
    loop, hand, clock, events = make()
    grip = LO + 0.8 * (HI - LO)
    loop.set_target(grip)
    run(loop, clock, 3000)
    hand.frozen_at = clock()
    run(loop, clock, int(SETTINGS.control.stale_state_ms) + 20)
    hand.frozen_at = None  # same hand, same place
    run(loop, clock, 200)
    assert np.allclose(hand.commands[-1], grip, atol=1e-9)
    (back,) = [e for e in events if e.kind == EventKind.STATE_BACK]
    assert back.detail == "in place"


def test_rebase_holds_the_measured_state_and_clears_faults() -> None:
    loop, hand, clock, _events = make()
    hand.faults = (JointFault.OVER_CURRENT,) + (JointFault.NONE,) * 6
    run(loop, clock, 5)
    hand.faults = (JointFault.NONE,) * 7
    hand.q = LO + 0.1 * (HI - LO)
    loop.rebase()
    run(loop, clock, 50)
    assert not loop.faults and np.allclose(hand.commands[-1], hand.q, atol=1e-12)


def test_opening_without_tracking_checks_is_not_halted_by_a_lagging_finger() -> None:
    loop, hand, clock, events = make(LO + 0.8 * (HI - LO))
    hand.blocked = {3: float(LO[3] + 0.8 * (HI[3] - LO[3]))}  # index lags far behind
    loop.set_target(LO, check_tracking=False)
    run(loop, clock, 4000)
    assert EventKind.TRACKING_ERROR not in [e.kind for e in events]
    assert np.allclose(loop.commanded, LO, atol=1e-9)
    loop.set_target(LO + 0.5 * (HI - LO))  # checked again from the next motion on
    run(loop, clock, 200)
    assert EventKind.TRACKING_ERROR in [e.kind for e in events]


def test_a_resumed_grip_is_held_from_the_first_command() -> None:
    """A daemon restarted while the hand grips: the loop's first command is the grip's, not
    the measured positions (which would relax the press until grip control took over)."""
    clock = FakeClock()
    q = LO + 0.5 * (HI - LO)
    hand = FakeHand(clock, q)
    loop = ControlLoop(hand, SETTINGS, LO, HI, clock_ns=clock)
    press = q.copy()
    press[3] += 0.3
    loop.begin(hand.state(), hold_at=press)
    loop.tick()
    assert np.allclose(hand.commands[0], press)


def test_a_hand_lagging_its_command_that_stalls_comes_back_in_place() -> None:
    """Far from its command (pressing on an object) is not "elsewhere": only a jump from
    where the hand was last seen means a new device."""
    loop, hand, clock, events = make()
    press = LO + 0.8 * (HI - LO)
    j = ACTUATED_JOINTS.index("index_mcp_pitch")
    hand.blocked = {j: float(LO[j] + 0.3 * (HI[j] - LO[j]))}  # the object stops the finger
    hand.contact[1] = 5.0
    loop.set_target(press)
    run(loop, clock, 3000)
    hand.frozen_at = clock()
    run(loop, clock, int(SETTINGS.control.stale_state_ms) + 20)
    hand.frozen_at = None
    run(loop, clock, 100)
    (back,) = [e for e in events if e.kind == EventKind.STATE_BACK]
    assert back.detail == "in place"
    assert np.allclose(loop.commanded, press, atol=1e-9)  # still pressing


def test_a_stall_in_mid_motion_holds_the_hand_where_it_is_when_it_comes_back() -> None:
    """The simulator stalls while the hand moves fast: the command runs on unseen until the
    stall is noticed. Back in place, the moving joints are held where the hand is (not driven
    blind to where the command got), the finger in contact keeps pressing, and the hand's lag
    behind a command it never saw is no tracking error. (A CI run's daemon faulted this way.)"""
    loop, hand, clock, events = make(LO.copy())
    j = ACTUATED_JOINTS.index("index_mcp_pitch")
    hand.blocked = {j: float(LO[j] + 0.2 * (HI[j] - LO[j]))}  # pressing on an object
    hand.contact[1] = 5.0
    loop.set_target(HI.copy())
    run(loop, clock, 40)  # under way, fast
    hand.stalled, hand.frozen_at = True, clock()
    seen = hand.q.copy()
    run(loop, clock, int(SETTINGS.control.stale_state_ms) + 300)  # the hold has braked
    ran_ahead = np.abs(loop.commanded - seen)
    ran_ahead[j] = 0.0
    assert ran_ahead.max() > SETTINGS.control.tracking_error_max_rad  # the staged condition
    pressed = loop.commanded[j]
    hand.stalled, hand.frozen_at = False, None
    run(loop, clock, 300)
    kinds = [e.kind for e in events]
    assert EventKind.STALE_STATE in kinds and EventKind.TRACKING_ERROR not in kinds
    (back,) = [e for e in events if e.kind == EventKind.STATE_BACK]
    assert back.detail == "in place"
    free = np.arange(len(ACTUATED_JOINTS)) != j
    assert np.allclose(loop.commanded[free], seen[free], atol=1e-9)
    assert loop.commanded[j] == pytest.approx(pressed)  # still pressing
    assert EventKind.TARGET_REACHED not in kinds  # the motion ended at the stall


class ServoHand(FakeHand):
    """A servo that moves toward its latest command no faster than the actuators' speed
    limit (the simulated hand's), so a hand that fell behind a command cruising at that
    speed stays behind until the command slows."""

    def command(self, positions_rad: np.ndarray) -> None:
        self.commands.append(np.array(positions_rad))
        if self.stalled:
            return
        step = SETTINGS.actuators.max_velocity_rad_s / SETTINGS.control.hand_command_rate_hz
        self.q = self.q + np.clip(np.asarray(positions_rad) - self.q, -step, step)
        for j, v in self.blocked.items():
            self.q[j] = v


def test_a_servo_catching_up_after_a_hiccup_is_no_tracking_error() -> None:
    """The servo (a loaded simulator) stops for 150 ms, under `stale_state_ms`, while the
    thumb swings at full speed. It then trails the command by 0.45 rad, and as the command
    slows to a stop it is still catching up (the old bound, 0.25 rad plus the speed now times
    `tracking_lag_s`, faulted it: a CI run's daemon did so). It is where the command was a
    moment ago and gets there. Blocked, it is an error."""
    clock = FakeClock()
    hand = ServoHand(clock, LO.copy())
    events: list = []
    loop = ControlLoop(hand, SETTINGS, LO, HI, on_event=events.append, clock_ns=clock)
    loop.begin(hand.state())
    j = ACTUATED_JOINTS.index("thumb_cmc_yaw")
    goal = LO.copy()
    goal[j] = HI[j]
    loop.set_target(goal)
    run(loop, clock, 250)  # at full speed
    hand.stalled, hand.frozen_at = True, clock()
    run(loop, clock, 150)
    hand.stalled, hand.frozen_at = False, None
    worst = 0.0
    for _ in range(1000):
        loop.tick()
        clock.advance()
        worst = max(worst, abs(loop.commanded[j] - hand.q[j]))
    assert worst > 0.4  # the staged condition: far behind, for a while
    kinds = [e.kind for e in events]
    assert EventKind.TRACKING_ERROR not in kinds and EventKind.STALE_STATE not in kinds
    assert EventKind.TARGET_REACHED in kinds
    assert hand.q[j] == pytest.approx(goal[j])
    hand.blocked = {j: float(hand.q[j])}  # now something holds the thumb where it is
    loop.set_target(LO.copy())
    run(loop, clock, 1000)
    assert EventKind.TRACKING_ERROR in [e.kind for e in events]


def test_a_state_late_by_less_than_the_stale_bound_is_judged_against_its_own_time() -> None:
    """States stop for 180 ms (under `stale_state_ms`) as a fast motion comes to rest: the
    last one is far behind the command by then, but it was where the command was when it
    arrived. (The old bound shrank with the command's speed, and faulted it.)"""

    def swing(freeze: range | None):
        loop, hand, clock, events = make(LO.copy())
        j = ACTUATED_JOINTS.index("thumb_cmc_yaw")
        goal = LO.copy()
        goal[j] = HI[j]
        loop.set_target(goal)
        rest, far = None, 0.0
        for k in range(2000):
            if freeze is not None and k == freeze.start:
                hand.stalled, hand.frozen_at = True, clock()
            if freeze is not None and k == freeze.stop:
                hand.stalled, hand.frozen_at = False, None
            loop.tick()
            clock.advance()
            far = max(far, abs(loop.commanded[j] - hand.q[j]))
            if rest is None and abs(loop.commanded[j] - goal[j]) < 1e-9:
                rest = k
        return rest, far, [e.kind for e in events]

    rest, _, _ = swing(None)
    _, far, kinds = swing(range(rest - 220, rest - 40))
    assert far > SETTINGS.control.tracking_error_max_rad  # the staged condition
    assert EventKind.TRACKING_ERROR not in kinds and EventKind.STALE_STATE not in kinds
    assert EventKind.TARGET_REACHED in kinds
