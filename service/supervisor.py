"""The supervisor: the daemon's state machine and watchdog, as pure bookkeeping (issue 6).

Modes: idle, perceiving, planning, approaching, closing, holding, releasing, fault. Inputs are
validated commands (`service.api.Command`), scene models from perception, plan results, the
control loop's events and the grip controller's outputs; each returns the `Action`s for the
daemon to carry out (plan, follow waypoints, grip, hold, open, preshape) and the events to
publish. Nothing here touches a device, a process or the clock (times come in).

Rules a person relies on:
- Only `release` opens the hand. A fault, a failed plan, `stop` or a refused command hold it.
- `grasp` is taken when idle; holding, it is refused ("release first"): re-grasping would open
  the hand around what it holds. It uses the latest scene model if fresher than
  `scene_fresh_ms`, else waits for the next one.
- Watchdog replanning: a failed plan (timeout, no feasible grasp, no object), a plan later than
  `plan_late_ms`, the object moving more than `moved_bound_m` while the hand approaches, or the
  control loop halting on its tracking bound: plan again on the latest scene, with relaxation
  1 then 2 (the shape-based fallback first), at most `max_replans` times; then give up, idle,
  holding. Out of reach is not retried: the person must move, and the event says how far.
- A hand fault or a lost hand state (stale) is a fault: the loop holds, the supervisor waits for
  `stop` (acknowledge, stay where it is) or `release`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from config.schema import SupervisorSettings
from service.api import ApiError, Command
from service.control.grip import GripOutput
from service.control.loop import ControlEvent, EventKind


class Mode(StrEnum):
    IDLE = "idle"
    PERCEIVING = "perceiving"
    PLANNING = "planning"
    APPROACHING = "approaching"
    CLOSING = "closing"
    HOLDING = "holding"
    RELEASING = "releasing"
    FAULT = "fault"


MOVING = frozenset({Mode.PERCEIVING, Mode.PLANNING, Mode.APPROACHING, Mode.CLOSING})


@dataclass(frozen=True)
class Action:
    """What the daemon must do: kind "plan" (data: scene, wrist, relaxation, attempt),
    "follow" (waypoints (k, 7); the control loop's faults are acknowledged first: the
    supervisor has decided to go on), "wrist" (poses (k, 4, 4)), "grip" (q_grasp, fingers,
    force_n), "hold", "open", "preshape" (`service.api.PreshapeArgs`), "event" (a dict to
    publish)."""

    kind: str
    data: Any = None


@dataclass
class Supervisor:
    settings: SupervisorSettings
    open_q: np.ndarray  # the open hand, for `release`
    mode: Mode = Mode.IDLE
    command_id: str | None = None  # the grasp being served
    fault: str = ""
    _request: dict[str, Any] = field(default_factory=dict)
    _scene: Any = None
    _scene_ns: int = -(10**18)
    _attempt: int = 0
    _replans: int = 0
    _plan_ns: int = 0
    _plan: Any = None
    _planned_centre: np.ndarray | None = None

    # --- commands ----------------------------------------------------------------------------

    def on_command(self, cmd: Command, now_ns: int) -> tuple[dict[str, Any], list[Action]]:
        """The reply's fields for an accepted command and the actions; ApiError (code
        "wrong_state") for a command the current mode does not take: nothing changes."""
        if cmd.verb == "status":
            return self.status(), []
        if cmd.verb == "grasp":
            return self._grasp(cmd, now_ns)
        if cmd.verb == "release":
            self._reset(Mode.RELEASING)
            return {"mode": self.mode.value}, [Action("open", self.open_q), self._event("release")]
        if cmd.verb == "stop":
            # Halt, hold where it is. Holding stays holding; a fault is acknowledged.
            self.mode = Mode.HOLDING if self.mode == Mode.HOLDING else Mode.IDLE
            self.fault = ""
            self.command_id = None
            return {"mode": self.mode.value}, [Action("hold"), self._event("stopped")]
        if cmd.verb == "preshape":
            if self.mode != Mode.IDLE:
                raise ApiError("wrong_state", f"preshape only when idle; the hand is {self.mode}")
            return {"mode": self.mode.value}, [Action("preshape", cmd.args)]
        raise ApiError("unknown_verb", f"unknown command {cmd.verb!r}")

    def _grasp(self, cmd: Command, now_ns: int) -> tuple[dict[str, Any], list[Action]]:
        if self.mode == Mode.HOLDING:
            raise ApiError("wrong_state", "the hand is holding something: release it first")
        if self.mode == Mode.FAULT:
            raise ApiError("wrong_state", f"the hand is in a fault ({self.fault}): stop or release")
        if self.mode != Mode.IDLE:
            raise ApiError("wrong_state", f"busy ({self.mode}): stop first")
        args = cmd.args
        self.command_id = cmd.id
        self._request = {"wrist": args.wrist, "force_n": args.force_n, "seed": args.seed_pixel}
        self._replans = 0
        fresh = now_ns - self._scene_ns <= self.settings.scene_fresh_ms * 1e6
        if fresh and self._scene is not None:
            return {"mode": Mode.PLANNING.value}, self._start_plan(now_ns, "grasp")
        self.mode = Mode.PERCEIVING
        return {"mode": self.mode.value}, [self._event("waiting for a fresh scene")]

    def status(self) -> dict[str, Any]:
        return {
            "mode": self.mode.value,
            "command_id": self.command_id,
            "fault": self.fault or None,
            "replans": self._replans,
        }

    # --- inputs ------------------------------------------------------------------------------

    def on_scene(self, scene: Any, now_ns: int) -> list[Action]:
        """A new scene model (`perception.types.SceneModel`)."""
        self._scene, self._scene_ns = scene, now_ns
        if self.mode == Mode.PERCEIVING:
            return self._start_plan(now_ns, "scene")
        if self.mode == Mode.APPROACHING and self._moved(scene):
            return [Action("hold"), *self._replan(now_ns, "the object moved")]
        return []

    def on_plan(self, attempt: int, result: Any, now_ns: int) -> list[Action]:
        """A planner's answer (`GraspPlan` or `PlanFailure`) to plan attempt `attempt`."""
        if self.mode != Mode.PLANNING or attempt != self._attempt:
            return []  # a late answer to an attempt the watchdog already replaced
        if result.ok:
            self._plan = result
            self.mode = Mode.APPROACHING
            acts = [self._event("plan", plan_mode=result.mode, timings_ms=dict(result.timings_ms))]
            if result.wrist == "planned":
                acts.append(Action("wrist", np.asarray(result.wrist_path)))
            waypoints = [*np.asarray(result.thumb_path)[1:], np.asarray(result.q_grasp)]
            return [*acts, Action("follow", np.array(waypoints))]
        if result.code == "out_of_reach":
            self._reset(Mode.IDLE)
            return [
                self._event("out_of_reach", offset_m=list(result.offset_m), reason=result.reason)
            ]
        return self._replan(now_ns, f"{result.code}: {result.reason}")

    def on_control(self, event: ControlEvent, now_ns: int) -> list[Action]:
        """An event of the control loop."""
        if event.kind == EventKind.TARGET_REACHED:
            if self.mode == Mode.APPROACHING and self._plan is not None:
                self.mode = Mode.CLOSING
                fingers = tuple(f for f, fp in self._plan.fingers.items() if fp.touching)
                grip = (np.asarray(self._plan.q_grasp), fingers, self._request["force_n"])
                return [Action("grip", grip), self._event("closing")]
            if self.mode == Mode.RELEASING:
                self._reset(Mode.IDLE)
                return [self._event("released")]
            return []
        if event.kind == EventKind.TRACKING_ERROR and self.mode in (Mode.APPROACHING, Mode.CLOSING):
            return self._replan(now_ns, f"execution halted: {event.detail}")
        if event.is_fault:
            self.mode, self.fault = Mode.FAULT, f"{event.kind}: {event.detail}"
            return [Action("hold"), self._event("fault", detail=self.fault)]
        return []

    def on_grip(self, out: GripOutput, now_ns: int) -> list[Action]:
        del now_ns
        acts = [self._event("grip", detail=e) for e in out.events]
        if self.mode == Mode.CLOSING and out.holding:
            self.mode = Mode.HOLDING
            acts.append(self._event("holding"))
        return acts

    def on_tick(self, now_ns: int) -> list[Action]:
        """The watchdog: a plan later than plan_late_ms is replaced."""
        if self.mode == Mode.PLANNING and now_ns - self._plan_ns > self.settings.plan_late_ms * 1e6:
            return self._replan(now_ns, "the plan is late")
        return []

    # --- internals ---------------------------------------------------------------------------

    def _start_plan(self, now_ns: int, why: str) -> list[Action]:
        self._attempt += 1
        self._plan_ns = now_ns
        target = getattr(self._scene, "target", None)
        self._planned_centre = None if target is None else np.asarray(target.centre_hand)
        self.mode = Mode.PLANNING
        relaxation = min(self._replans, 2)
        data = {
            "scene": self._scene,
            "wrist": self._request["wrist"],
            "seed_pixel": self._request["seed"],
            "relaxation": relaxation,
            "attempt": self._attempt,
        }
        return [Action("plan", data), self._event("planning", why=why, relaxation=relaxation)]

    def _replan(self, now_ns: int, why: str) -> list[Action]:
        self._replans += 1
        if self._replans > self.settings.max_replans:
            self._reset(Mode.IDLE)
            return [Action("hold"), self._event("gave_up", reason=why)]
        return self._start_plan(now_ns, why)

    def _moved(self, scene: Any) -> bool:
        """The object's centre now against where it was in the scene the plan was made on."""
        if scene is None or scene.target is None or self._planned_centre is None:
            return False
        shift = np.asarray(scene.target.centre_hand) - self._planned_centre
        return float(np.linalg.norm(shift)) > self.settings.moved_bound_m

    def _reset(self, mode: Mode) -> None:
        self.mode = mode
        self.command_id = None if mode in (Mode.IDLE, Mode.RELEASING) else self.command_id
        self._plan = None
        self.fault = ""

    def _event(self, kind: str, **fields: Any) -> Action:
        return Action(
            "event", {"event": kind, "mode": self.mode.value, "id": self.command_id, **fields}
        )
