"""Grip control: close each finger until it feels the object, then hold it with a force, not a
position.

The O7 (and the simulated servo) holds a position target under a torque / current limit, so
force is commanded as "a target past the contact, under the limit": the finger presses with
the limit and moves no further. Per finger:

- closing: its closing joint's target is the planned touch plus `reach_rad`; the finger runs
  until its contact signal c_i(t) reaches `contact_threshold_n` (the paper's c_thresh). The
  reach goes well past the plan: where the camera saw only the object's front, the plan's
  touch lies on the deepest back the object could have, and the real one comes later;
- holding: the target is re-anchored `press_rad` past where the finger measured its contact,
  so it keeps pressing there with the force limit; the fingers not in the plan stay open;
- slip: a holding finger whose contact falls below half the threshold for `slip_ticks`
  updates (contact lost, the object sliding out) has its force raised by `slip_step_n`, up to
  the strongest level, and is reported; it keeps pressing;
- the verdict: closing is over when no finger is still closing; it holds with the thumb and
  `min_fingers` in contact in all, or every finger of a grasp planned with fewer (a pinch of
  the thumb and one finger, which the planner makes of a small object, is held when both
  press), declared once those fingers have come to rest (closing joint slower than
  `settled_speed_rad_s`), that is once the squeeze has built up, and while the thumb and
  another finger still feel the object: fingers that felt contact, then lost it (`slip_ticks`
  updates below half the threshold) and came to rest may rest on it too lightly to feel,
  but with the thumb's or every finger's contact gone the object has left the grip;
- faults: a finger with an over-current or over-temperature fault holds with
  `fault_force_scale` of its force (never zero: a fault never opens the hand).

`GripController.update(state)` is pure bookkeeping over one `HandState`: it returns the joint
targets (for the control loop) and the per-finger force limits (for the hand), and the events.
It runs at the hand's rate in the daemon (100 Hz), or lock-step in the evaluation's trials.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from config.o7 import ACTUATED_JOINTS, FINGERS
from config.schema import GripSettings
from drivers.types import HandState, JointFault

# Each finger's closing joint (the curl fingers' MCP pitch, the thumb's CMC yaw).
CLOSING_JOINT = {
    "thumb": ACTUATED_JOINTS.index("thumb_cmc_yaw"),
    "index": ACTUATED_JOINTS.index("index_mcp_pitch"),
    "middle": ACTUATED_JOINTS.index("middle_mcp_pitch"),
    "ring": ACTUATED_JOINTS.index("ring_mcp_pitch"),
    "pinky": ACTUATED_JOINTS.index("pinky_mcp_pitch"),
}
_FINGER_JOINTS = {
    "thumb": [ACTUATED_JOINTS.index(n) for n in ACTUATED_JOINTS if n.startswith("thumb")],
    **{f: [CLOSING_JOINT[f]] for f in FINGERS if f != "thumb"},
}
_WEAKENING = JointFault.OVER_CURRENT | JointFault.OVER_TEMPERATURE | JointFault.OVERLOAD


class Phase(StrEnum):
    IDLE = "idle"  # not part of the grasp: left where it is
    CLOSING = "closing"
    HOLDING = "holding"
    MISSED = "missed"  # closed to its target and felt nothing: it stays there


@dataclass
class _Finger:
    phase: Phase = Phase.IDLE
    force_n: float = 0.0
    quiet: int = 0  # consecutive updates with its contact below half the threshold
    moving: bool = False  # holding, its closing joint still moving faster than settled
    weakened: bool = False


@dataclass(frozen=True)
class GripOutput:
    targets_rad: np.ndarray  # (7,) ACTUATED_JOINTS order
    force_n: np.ndarray  # (5,) FINGERS order
    events: tuple[str, ...] = ()
    holding: bool = False  # closing is over and the grip holds (the thumb, min_fingers in all)
    # (or every finger of a grasp planned with fewer)
    failed: str = ""  # closing is over and the grip does not hold: why


@dataclass
class GripController:
    """See the module docstring."""

    settings: GripSettings
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    _fingers: dict[str, _Finger] = field(default_factory=lambda: {f: _Finger() for f in FINGERS})
    _targets: np.ndarray | None = None
    _max_force: float = 0.0
    _updates: int = 0  # since close(), with a new hand state each
    _last_stamp: int | None = None  # the hand state of the last update
    _resumed: bool = False  # taken over by resume(), not started by close()
    _needed: int = 0  # fingers in contact that hold (the thumb among them); set by close()
    _cap: np.ndarray | None = None  # no target past this (7,): the plan's limit, the joints'

    def close(
        self,
        q_grasp: np.ndarray,
        fingers: tuple[str, ...],
        force_n: float,
        limit_rad: np.ndarray | None = None,
    ) -> None:
        """Start closing `fingers` toward their planned touch in q_grasp (7,), pressing with
        force_n each; the other fingers keep q_grasp's joints (the plan leaves them open).
        No target goes past `limit_rad` (7,), the plan's bound short of the support (a
        finger reaching on for the object must not close into the table), nor past the
        joint limits."""
        if not np.isfinite(force_n) or force_n <= 0.0:
            raise ValueError(f"force_n must be finite and > 0, got {force_n}")
        unknown = [f for f in fingers if f not in FINGERS]
        if unknown:
            raise ValueError(f"unknown fingers {unknown}")
        self._cap = np.array(self.joint_upper, dtype=np.float64)
        if limit_rad is not None:
            limit = np.asarray(limit_rad, dtype=np.float64)
            if limit.shape != self._cap.shape or not np.all(np.isfinite(limit)):
                raise ValueError(f"limit_rad must be 7 finite angles, got {limit_rad!r}")
            self._cap = np.maximum(np.minimum(self._cap, limit), self.joint_lower)
        self._max_force = max(max(self.settings.levels_n.values()), force_n)
        self._targets = np.clip(
            np.array(q_grasp, dtype=np.float64), self.joint_lower, self.joint_upper
        )
        self._updates = 0
        self._last_stamp = None
        self._resumed = False
        # A grasp planned with fewer fingers than min_fingers holds with all of them (never
        # with the thumb alone).
        self._needed = max(2, min(self.settings.min_fingers, len(set(fingers))))
        for f in FINGERS:
            g = self._fingers[f] = _Finger()
            if f in fingers:
                g.phase, g.force_n = Phase.CLOSING, float(force_n)
                j = CLOSING_JOINT[f]
                reach = min(self._targets[j] + self.settings.reach_rad, self._cap[j])
                self._targets[j] = max(reach, self._targets[j])

    def resume(self, state: HandState, force_n: float) -> tuple[str, ...]:
        """Take over a grip found in place (the daemon restarted while the hand held
        something): each finger whose contact signal passes the threshold holds, pressing
        `press_rad` past where it is measured; the others stay where they are. Nothing opens.
        The fingers now holding."""
        if not np.isfinite(force_n) or force_n <= 0.0:
            raise ValueError(f"force_n must be finite and > 0, got {force_n}")
        self._max_force = max(max(self.settings.levels_n.values()), force_n)
        self._targets = np.clip(
            np.array(state.positions_rad, dtype=np.float64), self.joint_lower, self.joint_upper
        )
        self._updates = 0
        self._last_stamp = None
        self._resumed = True
        self._cap = np.array(self.joint_upper, dtype=np.float64)
        self._needed = self.settings.min_fingers
        held = []
        for i, f in enumerate(FINGERS):
            g = self._fingers[f] = _Finger()
            if float(state.contact_n[i]) >= self.settings.contact_threshold_n:
                g.phase, g.force_n = Phase.HOLDING, float(force_n)
                j = CLOSING_JOINT[f]
                self._targets[j] = min(
                    self._targets[j] + self.settings.press_rad, self.joint_upper[j]
                )
                held.append(f)
        return tuple(held)

    def tighten(self) -> list[str]:
        """Slip seen from outside (perception): every holding finger presses `slip_step_n`
        harder, within the strongest level, and half a `press_rad` further. What changed."""
        changed = []
        if self._targets is None:
            return changed
        for f in FINGERS:
            g = self._fingers[f]
            if g.phase != Phase.HOLDING:
                continue
            before = g.force_n
            g.force_n = min(g.force_n + self.settings.slip_step_n, self._max_force)
            j = CLOSING_JOINT[f]
            self._targets[j] = min(self._targets[j] + 0.5 * self.settings.press_rad, self._cap[j])
            changed.append(f"{f}: force {before:.1f} -> {g.force_n:.1f} N")
        return changed

    def phase(self, finger: str) -> Phase:
        return self._fingers[finger].phase

    def update(self, state: HandState) -> GripOutput:
        if self._targets is None:
            raise RuntimeError("close() first: there is no grasp to control")
        thr = self.settings.contact_threshold_n
        events: list[str] = []
        # Counts (the closing's timeout, a slip's quiet updates) go by hand states, not by
        # calls: through a stall of the hand's state the same state comes again and again,
        # and counted, it timed out a closing that the stall had merely paused.
        fresh = state.stamp_ns != self._last_stamp
        self._last_stamp = state.stamp_ns
        if fresh:
            self._updates += 1
        for i, f in enumerate(FINGERS):
            g = self._fingers[f]
            c = float(state.contact_n[i])
            j = CLOSING_JOINT[f]
            if g.phase == Phase.CLOSING and c >= thr:
                g.phase = Phase.HOLDING
                # Press on from where the contact was felt, not from the plan's guess of it.
                self._targets[j] = min(
                    float(state.positions_rad[j]) + self.settings.press_rad, self._cap[j]
                )
                events.append(f"{f}: contact {c:.1f} N")
            elif g.phase == Phase.CLOSING and (
                abs(float(state.positions_rad[j]) - self._targets[j])
                <= self.settings.missed_tolerance_rad
            ):
                g.phase = Phase.MISSED  # it closed all the way to its target: nothing there
                events.append(f"{f}: no contact at the end of its closing")
            elif g.phase == Phase.HOLDING and fresh:
                g.quiet = g.quiet + 1 if c < 0.5 * thr else 0
                if g.quiet == self.settings.slip_ticks:
                    before = g.force_n
                    g.force_n = min(g.force_n + self.settings.slip_step_n, self._max_force)
                    self._targets[j] = min(
                        self._targets[j] + 0.5 * self.settings.press_rad, self._cap[j]
                    )
                    events.append(
                        f"{f}: slip (contact {c:.1f} N), force {before:.1f} -> {g.force_n:.1f} N"
                    )
            if g.phase == Phase.HOLDING:
                # Still closing in: the squeeze is building (the verdict waits for it).
                speed = abs(float(state.velocities_rad_s[j]))
                g.moving = speed > self.settings.settled_speed_rad_s
            faulted = (
                any(int(state.faults[k]) & int(_WEAKENING) for k in _FINGER_JOINTS[f])
                if state.faults
                else False
            )
            if faulted and not g.weakened and g.phase != Phase.IDLE:
                g.weakened = True
                events.append(
                    f"{f}: joint fault, holding with {self.settings.fault_force_scale:.0%} force"
                )
            elif not faulted:
                g.weakened = False
        idle_force = self.settings.levels_n[self.settings.default_level]
        force = np.array(
            [
                (g.force_n * (self.settings.fault_force_scale if g.weakened else 1.0))
                if g.phase != Phase.IDLE
                else idle_force  # a finger left open moves freely under the default limit
                for g in self._fingers.values()
            ]
        )
        holding, failed = self._verdict()
        return GripOutput(self._targets.copy(), force, tuple(events), holding, failed)

    def _verdict(self) -> tuple[bool, str]:
        """Whether closing is over, and if so whether the grip holds (else why not)."""
        phases = {f: g.phase for f, g in self._fingers.items()}
        closing = [f for f, p in phases.items() if p == Phase.CLOSING]
        timed_out = self._updates >= self.settings.close_timeout_updates
        if closing and not timed_out:
            return False, ""
        held = [f for f, p in phases.items() if p == Phase.HOLDING]
        # A holding finger whose contact has gone (slip_ticks updates below half the
        # threshold) and that has come to rest may be resting on the object too lightly to
        # feel (bars held by the thumb and index, the others at 0 N, are carried), or the
        # object may have left the grip (random_urdfs/629: every contact gone, "holding"
        # said). The grip holds while the thumb and another finger still feel it.
        lost = [
            f
            for f in held
            if self._fingers[f].quiet >= self.settings.slip_ticks and not self._fingers[f].moving
        ]
        touching = [f for f in held if f not in lost]
        if "thumb" in touching and len(touching) >= 2 and len(held) >= self._needed:
            # Holding once the pressing fingers have come to rest: until then the force is
            # still building, and an object lifted at once slides in the hand (2 cm measured).
            settling = any(self._fingers[f].moving for f in held)
            return (not settling or timed_out), ""
        if not any(p != Phase.IDLE for p in phases.values()):
            if self._resumed:
                return False, ""  # a resumed grip with nothing in contact: nothing to close
            return False, "the grasp names no finger"
        why = f"contact on {', '.join(held)} only" if held else "no finger in contact"
        if lost:
            on = f"contact on {', '.join(touching)}" if touching else "no finger in contact"
            why = f"{on}; lost on {', '.join(lost)}"
        if closing:
            why += f"; {', '.join(closing)} still closing after {self._updates} updates"
        return False, why
