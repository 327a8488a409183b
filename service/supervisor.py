"""The supervisor: the daemon's state machine and watchdog, as pure bookkeeping (issue 6).

Modes: idle, perceiving, planning, approaching, closing, holding, releasing, fault. Inputs are
validated commands (`service.api.Command`), scene models from perception, plan results, the
control loop's events, the wrist's progress, the grip controller's outputs and the devices'
comings and goings; each returns the `Action`s for the daemon to carry out (plan, follow
waypoints, move the wrist, grip, tighten, hold, open, preshape) and the events to publish.
Nothing here touches a device, a process or the clock (times come in).

A grasp: the latest scene (fresh enough, perceived with the requested seed pixel) is planned;
the fingers go to the plan's pre-shape with contact guarded (a touch on the way means the
object is not where the plan thinks); a planned wrist then moves along its path; then grip
control closes each finger until it feels the object and holds it with the chosen force.

Rules a person relies on:
- Only `release` opens the hand. A fault, a failed plan, `stop`, a dead worker or device and
  a refused command hold it.
- `grasp` is taken when idle; holding, it is refused ("release first"): re-grasping would open
  the hand around what it holds. It uses the latest scene model if fresher than
  `scene_fresh_ms` (by the camera frame's stamp), else waits for the next one.
- Watchdog replanning: a failed plan (timeout, no feasible grasp, no object, a crashed
  planner), a plan later than `plan_late_ms`, the object moving more than `moved_bound_m`
  while the hand approaches (`moved_frames` frames running), or the control loop halting the
  motion (tracking bound, unexpected contact): plan again on the latest scene (waiting for a
  newer one when the latest was already tried), with relaxation 1 then 2 (the shape-based
  fallback first), at most `max_replans` times; then give up, idle, holding. Out of reach is
  not retried: the person must move, and the event says how far. A stall of the hand's state
  in mid-approach replans too, but it was not the plan's fault: it keeps the relaxation, and
  such replans are counted apart (at most `max_replans` of them as well).
- Holding, the object perceived more than `slip_bound_m` from where it was first seen gripped
  (in the hand frame), `slip_frames` frames running, is slip: the grip tightens (within its
  limits) and the event says so.
- A hand fault, a lost hand state or a lost device is a fault: the loop holds, the supervisor
  waits for `stop` (acknowledge, stay where it is) or `release`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from config.schema import SupervisorSettings
from service.api import ApiError, Command
from service.control.grip import GripOutput
from service.control.loop import EXECUTION_HALTS, ControlEvent, EventKind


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
# Plan failures that say nothing about the scene: it is planned on again, not waited past.
_SCENE_NOT_TO_BLAME = frozenset({"planning_timeout", "planner_lost", "plan_error"})
# The grip controller is in charge of the fingers in these modes (in a fault it only keeps
# the force limits: the control loop refuses new targets until the fault is acknowledged).
GRIPPING = frozenset({Mode.CLOSING, Mode.HOLDING})


@dataclass(frozen=True)
class Action:
    """What the daemon must do: kind
    - "plan" (data: scene, wrist, seed_pixel, relaxation, attempt),
    - "follow" (data: waypoints (k, 7), tag, guard_contact; the control loop's faults are
      acknowledged first: the supervisor has decided to go on),
    - "wrist" ({"poses": (k, 4, 4) in the hand frame at plan time, from identity, "attempt"}),
    - "grip" (q_grasp, fingers, force_n), "tighten" (a finger or None for all),
    - "hold" (the fingers and the wrist; data "release_blocked" after a failed closing:
      `ControlLoop.hold`), "stop_wrist", "open", "preshape"
      (`service.api.PreshapeArgs`), "acknowledge" (the faults),
    - "seed" (the seed pixel perception must use, or None),
    - "event" (a dict to publish)."""

    kind: str
    data: Any = None


@dataclass(frozen=True)
class PlannerLost:
    """The result standing in for a plan whose planner died or hung."""

    reason: str
    ok: bool = False
    code: str = "planner_lost"


def _centre(scene: Any, frame: str) -> np.ndarray | None:
    target = getattr(scene, "target", None)
    if target is None:
        return None
    value = getattr(target, f"centre_{frame}", None)
    return None if value is None else np.asarray(value, dtype=float)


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
    _planned_stamp: int | None = None  # the stamp of the scene the last attempt planned on
    _attempt: int = 0
    _replans: int = 0
    _stall_replans: int = 0  # replans after a stall of the hand's state: not the plan's fault
    _grip_failed: bool = False  # the last closing failed; its replan has not moved the hand yet
    _plan_ns: int = 0
    _plan: Any = None
    _planned_scene: Any = None
    _wrist_pending: bool = False
    _grip_centre: np.ndarray | None = None  # holding: where the object was in the hand
    _slipping: int = 0  # frames in a row with the object away from _grip_centre
    _grip_lost: bool = False  # holding: grip control said the grip no longer holds (told once)
    _moved_frames: int = 0  # approaching: frames in a row with the object away from the plan's
    _fault_from: Mode = Mode.IDLE  # the mode a fault interrupted
    _waiting_since: int | None = None  # perceiving, or planning without a planner, since
    _release_ids: list[str] = field(default_factory=list)  # the releases the opening serves
    # The fingers were sent away from open (an approach, a closing) since the hand last opened:
    # they may rest on the object, and a hand moved like that drags it along.
    _fingers_moved: bool = False

    # --- commands ----------------------------------------------------------------------------

    def on_command(self, cmd: Command, now_ns: int) -> tuple[dict[str, Any], list[Action]]:
        """The reply's fields for an accepted command and the actions; ApiError (code
        "wrong_state") for a command the current mode does not take: nothing changes."""
        if cmd.verb == "status":
            return self.status(), []
        if cmd.verb == "grasp":
            return self._grasp(cmd, now_ns)
        if cmd.verb == "release":
            was, interrupted = self.mode, self._interrupted(cmd.id, "release")
            # Every release waiting on the opening hears "released" with its own id.
            waiting = self._release_ids if was == Mode.RELEASING else []
            self._reset(Mode.RELEASING)
            self.command_id = cmd.id
            self._release_ids = [*waiting, cmd.id]
            acts = [Action("stop_wrist"), Action("acknowledge"), Action("open", self.open_q)]
            acts.append(Action("seed", None))
            release = self._event("release", was=was.value)
            return {"mode": self.mode.value}, [*acts, *interrupted, release]
        if cmd.verb == "stop":
            # Halt, hold where it is. Holding stays holding; a fault is acknowledged.
            was, grasp_id = self.mode, self.command_id
            # A fault that interrupted holding leaves the hand holding: acknowledged, it is
            # holding again (and a new grasp stays refused until `release`).
            held = self.mode == Mode.HOLDING or (
                self.mode == Mode.FAULT and self._fault_from == Mode.HOLDING
            )
            self.mode = Mode.HOLDING if held else Mode.IDLE
            self.fault = ""
            self._plan = None
            self._wrist_pending = False
            if self.mode != Mode.HOLDING:
                self.command_id = None
            acts = [Action("acknowledge"), Action("hold"), Action("seed", None)]
            event = self._event("stopped", cid=grasp_id or cmd.id, was=was.value, by=cmd.id)
            return {"mode": self.mode.value}, [*acts, event]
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
        self._replans = self._stall_replans = 0
        self._grip_failed = False
        self._planned_stamp = None
        seed = [Action("seed", args.seed_pixel)]
        if self._usable(self._scene, now_ns):
            return {"mode": Mode.PLANNING.value}, [*seed, *self._start_plan(now_ns, "grasp")]
        self.mode = Mode.PERCEIVING
        return {"mode": self.mode.value}, [*seed, self._event("waiting for a fresh scene")]

    def _interrupted(self, by: str, verb: str) -> list[Action]:
        """A "stopped" event for the grasp a command cuts short (its waiter must hear)."""
        if self.command_id is None or self.mode not in MOVING:
            return []
        return [self._event("stopped", was=self.mode.value, by=by, reason=verb)]

    def _usable(self, scene: Any, now_ns: int) -> bool:
        """Fresh enough, perceived with the requested seed, and not planned on already."""
        if scene is None:
            return False
        stamp = int(getattr(scene, "stamp_ns", self._scene_ns))
        if now_ns - stamp > self.settings.scene_fresh_ms * 1e6:
            return False
        if getattr(scene, "seed_pixel", None) != self._request.get("seed"):
            return False
        return stamp != self._planned_stamp

    def status(self) -> dict[str, Any]:
        return {
            "mode": self.mode.value,
            "command_id": self.command_id,
            "fault": self.fault or None,
            "replans": self._replans,
            "stall_replans": self._stall_replans,
        }

    # --- inputs ------------------------------------------------------------------------------

    def on_scene(self, scene: Any, now_ns: int) -> list[Action]:
        """A new scene model: `perception.types.SceneModel` or anything with `stamp_ns`,
        `target.centre_hand` (and optionally `target.centre_world`, `seed_pixel`)."""
        self._scene, self._scene_ns = scene, now_ns
        if self.mode == Mode.PERCEIVING and self._usable(scene, now_ns):
            return self._start_plan(now_ns, "scene")
        if self.mode == Mode.APPROACHING:
            # One frame is no evidence: an irregular object's fitted centre can flip 3 cm
            # between frames (the primitive fit and its prior depth change with the view).
            self._moved_frames = self._moved_frames + 1 if self._moved(scene) else 0
            if self._moved_frames >= self.settings.moved_frames:
                return [Action("hold"), *self._replan(now_ns, "the object moved")]
        if self.mode == Mode.HOLDING:
            return self._check_slip(scene)
        return []

    def on_plan(self, attempt: int, result: Any, now_ns: int) -> list[Action]:
        """A planner's answer (`GraspPlan`, `PlanFailure` or `PlannerLost`) to `attempt`."""
        if self.mode != Mode.PLANNING or attempt != self._attempt:
            return []  # a late answer to an attempt the watchdog already replaced
        if result.ok:
            self._plan = result
            self._grip_failed = False  # the new plan's motion starts from here
            self.mode = Mode.APPROACHING
            self._wrist_pending = result.wrist == "planned"
            summary = self._event(
                "plan",
                plan_mode=result.mode,
                wrist=result.wrist,
                timings_ms={k: round(float(v), 2) for k, v in result.timings_ms.items()},
                fingers=[f for f, fp in result.fingers.items() if fp.touching],
            )
            path = np.asarray(result.thumb_path)
            waypoints = list(path[1:])
            preshape = np.asarray(getattr(result, "q_preshape", path[-1]))
            if not waypoints or not np.allclose(waypoints[-1], preshape):
                waypoints.append(preshape)
            follow = {"waypoints": np.array(waypoints), "tag": self.command_id, "guard": True}
            self._fingers_moved = True
            return [summary, Action("follow", follow)]
        if result.code == "out_of_reach":
            cid = self.command_id
            self._reset(Mode.IDLE)
            offset = [round(float(v), 4) for v in result.offset_m]
            # Only `release` opens the hand; the person is told to send one before moving it.
            return [
                self._event(
                    "out_of_reach",
                    cid=cid,
                    offset_m=offset,
                    reason=result.reason,
                    release_first=self._fingers_moved,
                ),
                Action("seed", None),
            ]
        # Out of time or out of a planner, the scene itself was fine: plan it again at once.
        again = result.code in _SCENE_NOT_TO_BLAME
        return self._replan(now_ns, f"{result.code}: {result.reason}", same_scene=again)

    def on_control(self, event: ControlEvent, now_ns: int) -> list[Action]:
        """An event of the control loop."""
        if event.kind == EventKind.TARGET_REACHED:
            if self.mode == Mode.APPROACHING and self._plan is not None:
                if self._wrist_pending:
                    path = {"poses": np.asarray(self._plan.wrist_path), "attempt": self._attempt}
                    return [Action("wrist", path), self._event("moving the wrist")]
                return self._close()
            if self.mode == Mode.RELEASING:
                ids, self._release_ids = self._release_ids or [self.command_id], []
                self._reset(Mode.IDLE)
                self._fingers_moved = False
                return [self._event("released", cid=cid) for cid in ids]
            return []
        if event.kind == EventKind.STATE_BACK:
            return self._state_back(event, now_ns)
        if event.kind in EXECUTION_HALTS and self.mode in (Mode.APPROACHING, Mode.CLOSING):
            return self._replan(now_ns, f"execution halted: {event.kind}: {event.detail}")
        if (
            event.kind == EventKind.TRACKING_ERROR
            and self.mode in (Mode.PERCEIVING, Mode.PLANNING)
            and self._grip_failed
        ):
            # The hand waits, still, for the plan that follows a failed closing. A finger that
            # pressed on the object, then lost its contact reading (it slid off, or the touch
            # is too light to count), is now short of its command: hold it where it is
            # measured and go on with the replan. Faulting here ended a trial's grasp on a
            # pinky 0.47 rad short of a press it no longer felt. Anywhere else a tracking
            # error of a hand at rest is a fault: something moved it.
            return [
                Action("hold", "release_blocked"),
                self._event("held_short", detail=event.detail),
            ]
        if event.kind == EventKind.COMMAND_REFUSED and self.mode in (
            Mode.APPROACHING,
            Mode.CLOSING,
        ):
            # The plan's motion cannot be run as it is: the approach stopped short.
            return [Action("hold"), *self._replan(now_ns, f"a motion was refused: {event.detail}")]
        if event.is_fault and self.mode != Mode.FAULT:
            return self._to_fault(f"{event.kind}: {event.detail}")
        return []

    def on_wrist(self, reached: bool, detail: str, now_ns: int, attempt: int) -> list[Action]:
        """The wrist finished its path for plan `attempt` (reached) or could not (refused,
        lost, off its path). A late answer for an attempt since replaced is ignored."""
        if self.mode != Mode.APPROACHING or not self._wrist_pending or attempt != self._attempt:
            return []
        self._wrist_pending = False
        if reached:
            return self._close()
        return [Action("hold"), *self._replan(now_ns, f"the wrist stopped: {detail}")]

    def on_grip(self, out: GripOutput, now_ns: int) -> list[Action]:
        acts = [self._event("grip", detail=e) for e in out.events]
        if self.mode == Mode.CLOSING and out.failed:
            # Closing is over and too few fingers hold: the object is not where the plan
            # put it. Plan again from here (the grip stays as it is until the new plan moves).
            # A finger still closing on something too lightly to count as contact is held
            # where it is: driven on, it would trip the tracking check (`release_blocked`).
            self._grip_failed = True
            return [
                *acts,
                Action("hold", "release_blocked"),
                *self._replan(now_ns, f"the grip failed: {out.failed}"),
            ]
        if self.mode == Mode.CLOSING and out.holding:
            self.mode = Mode.HOLDING
            # The reference is the first scene seen with the hand closed: the fingers hide
            # part of the object, which moves its perceived centre.
            self._grip_centre, self._slipping, self._grip_lost = None, 0, False
            acts.append(self._event("holding"))
        elif self.mode == Mode.HOLDING and bool(out.failed) != self._grip_lost:
            # The object left the grip (the thumb's contact or every other finger's gone, the
            # fingers at rest): the person is told once, and again should it come back. The hand
            # keeps holding where it is: only a release opens it.
            self._grip_lost = bool(out.failed)
            kind = "grip_lost" if out.failed else "grip_back"
            acts.append(self._event(kind, detail=out.failed or "the grip holds again"))
        return acts

    def on_resume(self, fingers: tuple[str, ...]) -> list[Action]:
        """At start the hand was found gripping (contact on `fingers`): hold it."""
        self.mode = Mode.HOLDING
        self._grip_centre, self._grip_lost = None, False
        return [self._event("holding", resumed=True, fingers=list(fingers))]

    def on_device(
        self, device: str, up: bool, detail: str, now_ns: int, world_lost: bool = False
    ) -> list[Action]:
        """A device (the hand's link, the simulator) was lost or came back. `world_lost`:
        what the hand held is gone with it (a simulator's world), so acknowledging the fault
        leaves the hand idle, not holding."""
        del now_ns
        if not up:
            acts = self._to_fault(f"{device} lost: {detail}")
            if world_lost:
                self._fault_from = Mode.IDLE
            return acts
        return [self._event("device_back", device=device, detail=detail)]

    def on_tick(self, now_ns: int, planner_up: bool = True) -> list[Action]:
        """The watchdog: a plan later than plan_late_ms is replaced. The plan's clock runs
        only while a planner has it (`planner_up`): a restarting planner is not late. A grasp
        that has waited `give_up_after_ms` for a usable scene or for a planner gives up."""
        waiting = self.mode == Mode.PERCEIVING or (self.mode == Mode.PLANNING and not planner_up)
        if not waiting:
            self._waiting_since = None
        elif self._waiting_since is None:
            self._waiting_since = now_ns
        elif now_ns - self._waiting_since > self.settings.give_up_after_ms * 1e6:
            self._waiting_since = None
            what = "a usable scene" if self.mode == Mode.PERCEIVING else "a planner"
            return self._give_up(f"no {what} within {self.settings.give_up_after_ms:.0f} ms")
        if self.mode != Mode.PLANNING:
            return []
        if not planner_up:
            self._plan_ns = now_ns
            return []
        if now_ns - self._plan_ns > self.settings.plan_late_ms * 1e6:
            return self._replan(now_ns, "the plan is late")
        return []

    @property
    def attempt(self) -> int:
        """The plan attempt being waited for (0: none yet)."""
        return self._attempt if self.mode == Mode.PLANNING else 0

    # --- internals ---------------------------------------------------------------------------

    def _close(self) -> list[Action]:
        self.mode = Mode.CLOSING
        self._fingers_moved = True
        fingers = tuple(f for f, fp in self._plan.fingers.items() if fp.touching)
        limit = getattr(self._plan, "close_limit_rad", None)
        grip = (np.asarray(self._plan.q_grasp), fingers, self._request["force_n"], limit)
        return [Action("grip", grip), self._event("closing", fingers=list(fingers))]

    def _state_back(self, event: ControlEvent, now_ns: int) -> list[Action]:
        """The hand's state flows again after a stale spell. Back in place (a stall of the
        link or the machine), the interrupted mode resumes: idle and holding stay so, a
        closing closes on (grip control kept its bookkeeping through the fault; a replan
        would perceive an object the fingers now hide, and start again from a half-closed
        hand), a grasp waiting for a scene waits on, an approach or a plan in flight (its
        answer was dropped in the fault) is planned again, a release goes on. Back elsewhere (a new
        device), the fault stays for the person to acknowledge."""
        if self.mode != Mode.FAULT:
            return []
        if not event.detail.startswith("in place"):
            # A new device: whatever the old one held, this one does not (a restarted
            # simulator's world is new). Acknowledged, it is idle.
            self.fault = f"{self.fault}; {event.detail}"
            self._fault_from = Mode.IDLE
            return [self._event("device_back", detail=event.detail)]
        if not self.fault.startswith(str(EventKind.STALE_STATE)):
            return []  # back in place, but the fault is another one: it stays
        was, self.fault = self._fault_from, ""
        back = self._event("recovered", detail="the hand's state is back in place", was=was.value)
        if was in (Mode.IDLE, Mode.HOLDING, Mode.PERCEIVING, Mode.CLOSING):
            # Grip control stays on through a fault (the daemon's and the trials' grip step
            # run in `fault` too), so a closing goes on where it paused; a grasp waiting for
            # a scene still waits for one.
            self.mode = was
            return [Action("acknowledge"), back]
        if was == Mode.RELEASING:
            self.mode = was
            return [Action("acknowledge"), Action("open", self.open_q), back]
        return [
            Action("acknowledge"),
            back,
            *self._replan(now_ns, "the hand's state stalled", stalled=True),
        ]

    def _to_fault(self, why: str) -> list[Action]:
        was = self.mode
        if was != Mode.FAULT:
            self._fault_from = was
        self.mode, self.fault = Mode.FAULT, why
        self._wrist_pending = False
        return [Action("hold"), self._event("fault", detail=why, was=was.value)]

    def _start_plan(self, now_ns: int, why: str) -> list[Action]:
        self._attempt += 1
        self._plan_ns = now_ns
        self._planned_scene = self._scene
        self._planned_stamp = int(getattr(self._scene, "stamp_ns", self._scene_ns))
        self._moved_frames = 0
        self.mode = Mode.PLANNING
        self._plan = None
        relaxation = min(self._replans, 2)
        data = {
            "scene": self._scene,
            "wrist": self._request["wrist"],
            "seed_pixel": self._request["seed"],
            "relaxation": relaxation,
            "attempt": self._attempt,
        }
        return [Action("plan", data), self._event("planning", why=why, relaxation=relaxation)]

    def _replan(
        self, now_ns: int, why: str, same_scene: bool = False, stalled: bool = False
    ) -> list[Action]:
        acts = [Action("stop_wrist")] if self._wrist_pending else []
        return [*acts, *self._plan_again(now_ns, why, same_scene, stalled)]

    def _plan_again(self, now_ns: int, why: str, same_scene: bool, stalled: bool) -> list[Action]:
        # A stall says nothing about the plan: no wider tolerances for it (the relaxation
        # follows `_replans`), but a hand that keeps stalling still ends the grasp.
        if stalled:
            self._stall_replans += 1
        else:
            self._replans += 1
        self._wrist_pending = False
        if max(self._replans, self._stall_replans) > self.settings.max_replans:
            return self._give_up(why)
        if same_scene:
            self._planned_stamp = None  # the scene may be planned on again
        if self._usable(self._scene, now_ns):
            return self._start_plan(now_ns, why)
        # The latest scene was planned on already (or is stale): the next one decides.
        self.mode = Mode.PERCEIVING
        self._plan = None
        return [self._event("replanning on the next scene", why=why)]

    def _give_up(self, why: str) -> list[Action]:
        """End the grasp where the hand is (it holds), and say why; `release_first` as for
        `out_of_reach`: a grasp that gives up after its fingers moved (an approach halted on
        the object, a failed closing) may leave them resting on it, and a hand moved so drags
        it along."""
        cid = self.command_id
        self._reset(Mode.IDLE)
        gave_up = self._event("gave_up", cid=cid, reason=why, release_first=self._fingers_moved)
        return [Action("hold"), gave_up, Action("seed", None)]

    def on_action_failed(self, kind: str, detail: str) -> list[Action]:
        """The daemon could not carry out an action: a fault (it holds), with the grasp's id."""
        if self.mode == Mode.FAULT:
            return []
        return self._to_fault(f"the daemon could not {kind}: {detail}")

    def _moved(self, scene: Any) -> bool:
        """The object's centre now against where it was in the scene the plan was made on:
        in the world frame when both scenes have it (the wrist may be moving), else in the
        hand frame."""
        for frame in ("world", "hand"):
            now, then = _centre(scene, frame), _centre(self._planned_scene, frame)
            if now is not None and then is not None:
                return float(np.linalg.norm(now - then)) > self.settings.moved_bound_m
        return False

    def _check_slip(self, scene: Any) -> list[Action]:
        centre = _centre(scene, "hand")
        if centre is None:
            return []  # the hand hides the object, or perception failed: no evidence
        if self._grip_centre is None:
            self._grip_centre = centre
            return []
        shift = float(np.linalg.norm(centre - self._grip_centre))
        if shift <= self.settings.slip_bound_m:
            self._slipping = 0
            return []
        self._slipping += 1
        if self._slipping < self.settings.slip_frames:
            return []
        self._grip_centre, self._slipping = centre, 0  # tighten once per step of slip
        return [
            Action("tighten", None),
            self._event("slip", detail=f"the object moved {shift * 1e3:.0f} mm in the hand"),
        ]

    def _reset(self, mode: Mode) -> None:
        self.mode = mode
        self.command_id = None if mode == Mode.IDLE else self.command_id
        self._plan = None
        self._wrist_pending = False
        self._grip_centre = None
        self._grip_failed = False
        self.fault = ""

    def _event(self, kind: str, cid: str | None = None, **fields: Any) -> Action:
        return Action(
            "event",
            {"event": kind, "mode": self.mode.value, "id": cid or self.command_id, **fields},
        )
