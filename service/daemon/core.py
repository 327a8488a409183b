"""The daemon's main process: asyncio composes the parts; the control loop keeps its own time.

What runs here, and why nothing heavy does:
- the control loop on its own thread (`service.control.loop`: 1 kHz-bounded, Ruckig, safety
  holds, 100 Hz to the hand), with the GIL switch interval shortened;
- on the asyncio loop, in order of urgency: the zenoh commands (validated, answered, handed to
  the supervisor), the control loop's events, grip control at the hand's rate, the watchdog
  (supervisor timers, child liveness, systemd), the state publisher, telemetry;
- perception (open3d) and planning (FCL, the finger pool) run in worker processes
  (`perception_worker`, `planning_worker`), the simulator in its own (`graspd sim run`): all
  of them hold the GIL for milliseconds, which a 1 ms period cannot share.

Every fault holds the grip (the supervisor's rules, `service.supervisor`); a dead or hung
worker is reported and restarted; the simulator's loss is a hardware fault (the hand's state
goes stale) and, in `--sim` mode, it is restarted; a hand that comes back somewhere else is held
where it is measured. SIGTERM stops cleanly with the hand holding; SIGHUP reloads the live part
of the config.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from collections import OrderedDict, deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from config import ConfigError, GraspdSettings, load_settings
from config.o7 import FINGERS
from drivers import wire
from drivers.o7_units import PositionMap
from service import systemd
from service.api import (
    ApiError,
    ReplyCache,
    error_reply,
    id_of_payload,
    limits_from,
    ok_reply,
    parse_command,
)
from service.control.grip import GripController
from service.control.loop import ControlEvent, ControlLoop, EventKind
from service.control.poses import pose_reached
from service.daemon.children import Child
from service.daemon.messages import (
    SceneRef,
    clean,
    dumps,
    event_message,
    percentiles,
    state_message,
)
from service.daemon.perception_worker import perception_main
from service.daemon.planning_worker import planning_main
from service.remote_devices import RemoteHand, RemoteWrist
from service.supervisor import GRIPPING, Action, Mode, PlannerLost, Supervisor

# Sections of the config that SIGHUP applies to a running daemon; the others need a restart.
LIVE_SECTIONS = ("grip", "api", "supervisor", "planning", "budgets", "daemon")
# Keys of a live section that only a restart applies: the planning pool's.
POOL_KEYS = ("pool_workers", "pool_hang_s", "pool_respawn_nice")
_STAGE_WINDOW = 200  # recent stage latencies kept for telemetry


class StartError(RuntimeError):
    """The daemon could not bring its parts up; the message says which and why."""


class _StoppedWhileStartingError(Exception):
    """SIGTERM came while starting."""


def _now() -> int:
    return time.monotonic_ns()


class Daemon:
    def __init__(
        self,
        settings: GraspdSettings,
        *,
        sim: str | None,
        config_path: Path | None = None,
        overrides: Sequence[str] = (),
    ) -> None:
        if sim not in ("spawn", "external"):
            raise StartError(
                "no hardware driver exists yet: the O7 over CAN and the real cameras come in a "
                "later issue; run with --sim (simulated hardware) or --sim external"
            )
        if settings.zenoh.allow_remote:
            # The design's rule: remote access only with TLS and access control, so that a
            # client without rights cannot command the hand. graspd does not set those up
            # yet, so it does not listen beyond the loopback at all.
            raise StartError(
                "zenoh.allow_remote = true: remote access needs TLS with access control, which "
                "graspd does not configure yet; keep zenoh.listen on the loopback"
            )
        self.settings = settings
        self._sim_mode = sim
        self._config_path = config_path
        self._overrides = tuple(overrides)
        zs = settings.zenoh
        self._keys = wire.DeviceKeys(zs.key_prefix)
        base = f"{zs.key_prefix}/{settings.hand.side}"
        self.key_cmd = f"{base}/cmd"
        self.key_state = f"{base}/state"
        self.key_events = f"{base}/events"
        self.key_telemetry = f"{base}/telemetry/timing"
        self.key_alive = f"{base}/alive"
        limits = PositionMap.from_urdf(settings.hand.urdf)
        self._lo, self._hi = np.asarray(limits.lower_rad), np.asarray(limits.upper_rad)
        self._limits = limits_from(settings, self._lo, self._hi)
        self._replies = ReplyCache(settings.api.id_cache)
        self.supervisor = Supervisor(settings.supervisor, self._lo.copy())
        self._grip = GripController(settings.grip, self._lo, self._hi)
        self._grip_on = False
        self._force_sent: list[float] | None = None
        self._stop = asyncio.Event()
        self._closing = False
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._z: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._hand: RemoteHand | None = None
        self._wrist: RemoteWrist | None = None
        self.control: ControlLoop | None = None
        self._tasks: list[asyncio.Task] = []
        self._wrist_task: asyncio.Task | None = None
        self._sim: subprocess.Popen | None = None
        self._sim_starts = 0
        self._sim_down_since: float | None = None
        self._perception: Child | None = None
        self._planner: Child | None = None
        self._restart_at: dict[str, float] = {}
        self._planner_ready = False
        self._planner_pids: list[int] = []
        self._perception_ready = False
        self._frames_seen = 0
        self._pending_plan: tuple[Any, ...] | None = None
        self._outstanding: tuple[int, int] | None = None  # (attempt, sent_ns)
        self._seed: tuple[int, int] | None = None
        self._requests: OrderedDict[str, int] = OrderedDict()  # command id -> arrival ns
        self._stages: dict[str, deque[float]] = {
            k: deque(maxlen=_STAGE_WINDOW)
            for k in ("perception_ms", "plan_ms", "request_to_command_ms", "scene_age_ms")
        }
        self._ready = False
        self._last_ticks = 0
        self._last_watchdog = 0.0
        self._last_mode = ""
        self._started_ns = _now()
        self._restarts: dict[str, int] = {"perception": 0, "planner": 0, "simulator": 0}

    # --- life cycle --------------------------------------------------------------------------

    async def run(self) -> int:
        self._aloop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._aloop.add_signal_handler(sig, self._stop.set)
        self._aloop.add_signal_handler(signal.SIGHUP, self.reload)
        try:
            await self._start()
            await self._stop.wait()
            return 0
        except StartError as exc:
            self._log(f"could not start: {exc}")
            return 1
        except _StoppedWhileStartingError:
            return 0
        finally:
            await self._shutdown()

    async def _start(self) -> None:
        s = self.settings
        # Before any thread or child exists: they inherit it (Linux nice is per thread).
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, s.daemon.nice)
        systemd.status("starting: zenoh")
        try:
            self._z = zenoh.open(zenoh.Config.from_json5(json.dumps(s.zenoh.session_config())))
        except zenoh.ZError as exc:
            raise StartError(f"zenoh cannot listen on {s.zenoh.listen}: {exc}") from None
        z = self._z
        if self._sim_mode == "spawn":
            self._spawn_sim()
        self._perception = Child(
            "perception", perception_main, (s,), self._on_perception, self._perception_exit
        )
        self._planner = Child("planner", planning_main, (s,), self._on_planner, self._planner_exit)
        self._perception.start()
        self._planner.start()
        self._hand = RemoteHand(z, self._keys)
        self._wrist = RemoteWrist(z, self._keys)
        systemd.status("starting: waiting for the hand")
        await self._first_state(s.daemon.start_timeout_s)
        self.control = ControlLoop(
            self._hand, s, self._lo, self._hi, on_event=self._control_event_threadsafe
        )
        resumed: list[tuple[str, ...]] = []
        self.control.start(s.daemon.start_timeout_s, lambda st: self._resume(st, resumed))
        self._declare_publishers(z)
        if resumed:
            self._do(self.supervisor.on_resume(resumed[0]))
        self._declare_api(z)
        for coro in (
            self._grip_task(),
            self._watchdog_task(),
            self._state_task(),
            self._telemetry_task(),
        ):
            self._tasks.append(asyncio.create_task(coro))
        systemd.status("starting: waiting for the camera and the planner")
        deadline = time.monotonic() + s.daemon.start_timeout_s
        while not (self._planner_ready and self._perception_ready and self._frames_seen > 0):
            if time.monotonic() > deadline:
                missing = [
                    name
                    for name, ok in (
                        ("planner", self._planner_ready),
                        ("perception worker", self._perception_ready),
                        ("camera frames", self._frames_seen > 0),
                    )
                    if not ok
                ]
                raise StartError(f"not up within {s.daemon.start_timeout_s} s: {missing}")
            if self._stop.is_set():
                return
            await asyncio.sleep(0.05)
        self._ready = True
        systemd.ready(f"ready: {self.supervisor.mode}")
        self._note("ready")
        self._log(f"ready: listening on {s.zenoh.listen}, commands on {self.key_cmd}/<verb>")

    async def _first_state(self, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while True:
            if self._stop.is_set():
                raise _StoppedWhileStartingError
            try:
                return self._hand.state()  # type: ignore[union-attr]
            except Exception:
                if time.monotonic() > deadline:
                    raise StartError(f"the hand gave no state within {timeout_s} s") from None
                if self._sim is not None and self._sim.poll() is not None:
                    raise StartError(
                        f"the simulator exited (code {self._sim.returncode}) before the hand "
                        "gave a state"
                    ) from None
                await asyncio.sleep(0.02)

    def _resume(self, state, resumed: list) -> np.ndarray | None:
        """The hand may already hold something (the daemon restarted): the command that
        keeps holding it, from the loop's first tick (None: hold the measured state)."""
        touching = int(np.count_nonzero(state.contact_n >= self.settings.grip.contact_threshold_n))
        if touching < self.settings.daemon.resume_min_contacts:
            return None
        force = self.settings.grip.levels_n[self.settings.grip.default_level]
        resumed.append(self._grip.resume(state, force))
        self._grip_on = True
        return self._grip.update(state).targets_rad

    def _declare_publishers(self, z: zenoh.Session) -> None:
        for name, key in (
            ("state", self.key_state),
            ("events", self.key_events),
            ("telemetry", self.key_telemetry),
        ):
            self._pubs[name] = z.declare_publisher(key)

    def _declare_api(self, z: zenoh.Session) -> None:
        self._declared.append(z.declare_queryable(f"{self.key_cmd}/**", self._on_query))
        self._declared.append(z.liveliness().declare_token(self.key_alive))

    async def _shutdown(self) -> None:
        self._closing = True
        systemd.stopping()
        systemd.status("stopping: the hand holds its grip")
        if self.control is not None:
            self.control.hold()
            await asyncio.sleep(0.05)
            self.control.stop()  # the hand keeps its last targets: it holds
        self._stop_wrist(command=True)
        self._note("stopping")
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        for item in [*self._declared, *self._pubs.values()]:
            with contextlib.suppress(Exception):
                item.undeclare()
        self._declared.clear()
        self._pubs.clear()
        timeout = self.settings.daemon.stop_timeout_s
        for child in (self._planner, self._perception):
            if child is not None:
                try:
                    await child.stop(timeout)
                except Exception as exc:  # the others must still be stopped
                    self._log(f"stopping the {child.name}: {type(exc).__name__}: {exc}")
        if self._sim is not None:
            from service.sim_process import stop_process

            try:
                await asyncio.to_thread(stop_process, self._sim, timeout)
            except Exception as exc:
                self._log(f"stopping the simulator: {type(exc).__name__}: {exc}")
        for device in (self._hand, self._wrist):
            if device is not None:
                with contextlib.suppress(Exception):
                    device.close()
        if self._z is not None:
            self._z.close()
            self._z = None

    # --- the simulator (--sim) ---------------------------------------------------------------

    def _spawn_sim(self) -> None:
        from service.sim_process import spawn_simulator

        d = self.settings.daemon
        camera = self.settings.camera.mount if d.sim_camera == "default" else d.sim_camera
        extra: list[str] = []
        if self._config_path is not None:
            extra += ["--config", str(self._config_path)]
        for o in self._overrides:
            extra += ["--set", o]
        self._sim = spawn_simulator(
            self.settings.zenoh.listen,
            d.sim_objects,
            camera,
            subprocess.DEVNULL,
            None,  # the simulator's messages go to the daemon's stderr (the journal)
            extra_args=extra,
        )
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, self._sim.pid, d.sim_nice)
        self._sim_starts += 1

    def _check_sim(self) -> None:
        if self._sim_mode != "spawn" or self._sim is None or self._closing:
            return
        code = self._sim.poll()
        if code is None:
            return
        now = time.monotonic()
        if self._sim_down_since is None:
            self._sim_down_since = now
            self._restarts["simulator"] += 1
            lost = self.supervisor.on_device(
                "simulator", False, f"exit code {code}", _now(), world_lost=True
            )
            self._do(lost)
        if now - self._sim_down_since >= self.settings.daemon.restart_backoff_s:
            self._log(f"the simulator exited (code {code}); restarting it")
            self._spawn_sim()
            self._sim_down_since = None
            self._event(
                {
                    "event": "restarted",
                    "worker": "simulator",
                    "mode": self.supervisor.mode.value,
                    "id": None,
                    "pid": self._sim.pid,
                }
            )

    # --- workers -----------------------------------------------------------------------------

    def _on_perception(self, message: tuple[Any, ...]) -> None:
        kind = message[0]
        if kind == "ready":
            self._perception_ready = True
            if self._seed is not None:
                self._perception.send(("seed", self._seed))  # type: ignore[union-attr]
        elif kind == "scene":
            _, meta, payload = message
            scene = SceneRef.from_worker(meta, payload)
            self._frames_seen += 1
            self._stages["perception_ms"].append(scene.perceive_ms)
            self._stages["scene_age_ms"].append((_now() - scene.stamp_ns) / 1e6)
            self._do(self.supervisor.on_scene(scene, _now()))
        elif kind == "heartbeat":
            info = message[1]
            if info.get("frames", 0) == 0 and self._frames_seen == 0:
                return
        elif kind == "error":
            self._note("perception_error", detail=message[1])

    def _perception_exit(self, how: str) -> None:
        self._worker_lost("perception", how)

    def _on_planner(self, message: tuple[Any, ...]) -> None:
        kind = message[0]
        if kind in ("ready", "pids"):
            self._planner_ready = True
            self._planner_pids = list(message[2])
            if kind == "ready" and self._pending_plan is not None:
                pending, self._pending_plan = self._pending_plan, None
                self._send_plan(pending)
            return
        if kind not in ("plan", "plan_error"):
            return
        attempt = int(message[1])
        if self._outstanding is not None and self._outstanding[0] == attempt:
            self._outstanding = None
        if kind == "plan_error":
            result: Any = PlannerLost(message[2])
            result = dataclasses.replace(result, code="plan_error")
        else:
            result = pickle.loads(message[2])
            self._planner_pids = list(message[3].get("pool", self._planner_pids))
            total = result.timings_ms.get("total") if result.timings_ms else None
            if total is not None:
                self._stages["plan_ms"].append(float(total))
        self._do(self.supervisor.on_plan(attempt, result, _now()))

    def _planner_exit(self, how: str) -> None:
        self._worker_lost("planner", how)

    def _worker_lost(self, name: str, how: str) -> None:
        if self._closing:
            return
        self._restarts[name] += 1
        self._note("worker_lost", worker=name, detail=how)
        child = self._perception if name == "perception" else self._planner
        if child is not None:
            child.kill()
        if name == "perception":
            self._perception_ready = False
        else:
            self._planner_ready = False
            if self._outstanding is not None:
                attempt, _ = self._outstanding
                self._outstanding = None
                lost = PlannerLost(f"the planning process was lost ({how})")
                self._do(self.supervisor.on_plan(attempt, lost, _now()))
        self._restart_at[name] = time.monotonic() + self.settings.daemon.restart_backoff_s

    def _check_children(self) -> None:
        if self._closing:
            return
        now_ns = _now()
        d = self.settings.daemon
        for name, child in (("perception", self._perception), ("planner", self._planner)):
            if child is None:
                continue
            due = self._restart_at.get(name)
            if due is not None:
                if time.monotonic() >= due:
                    del self._restart_at[name]
                    child.start()
                    self._event(
                        {
                            "event": "restarted",
                            "worker": name,
                            "pid": child.pid,
                            "mode": self._mode(),
                            "id": None,
                        }
                    )
                continue
            if name == "perception" and child.silent_s(now_ns) > d.worker_hang_s:
                self._worker_lost(name, f"silent for {child.silent_s(now_ns):.1f} s (hung)")
            elif not child.alive and child.pid is not None:
                self._worker_lost(name, "the process is gone")
        if self._outstanding is not None:
            attempt, sent = self._outstanding
            if (now_ns - sent) / 1e9 > d.plan_hang_s:
                self._worker_lost("planner", f"plan {attempt} outstanding for {d.plan_hang_s} s")

    def _request_plan(self, data: dict[str, Any]) -> None:
        scene: SceneRef = data["scene"]
        q_start = np.clip(self.control.commanded, self._lo, self._hi)  # type: ignore[union-attr]
        message = (
            "plan",
            int(data["attempt"]),
            scene.payload,
            q_start,
            data["wrist"],
            int(data["relaxation"]),
            int(data["attempt"]),
        )
        late_ns = self.settings.supervisor.plan_late_ms * 1e6
        if self._outstanding is not None and _now() - self._outstanding[1] > late_ns:
            # The planner still works on an attempt the watchdog gave up on: it is late, and a
            # planning process serves one request at a time. Replace it. (An attempt dropped
            # by `stop` a moment ago is not late: the new request queues behind it.)
            self._worker_lost("planner", f"plan {self._outstanding[0]} was late")
        self._send_plan(message)

    def _send_plan(self, message: tuple[Any, ...]) -> None:
        if not self._planner_ready or not self._planner.send(message):  # type: ignore[union-attr]
            self._pending_plan = message  # sent when the planner (re)starts
            return
        self._outstanding = (int(message[1]), _now())

    # --- commands ----------------------------------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        """On a zenoh thread: hand the query to asyncio (answered there)."""
        arrived = _now()
        verb = str(query.key_expr).split("/cmd/", 1)[-1]
        payload = b"" if query.payload is None else query.payload.to_bytes()
        try:
            if self._aloop is None or self._closing:
                raise RuntimeError("not running")
            self._aloop.call_soon_threadsafe(self._command, query, verb, payload, arrived)
        except RuntimeError:
            cid = id_of_payload(payload, self.settings.api.max_id_chars)
            _answer(query, error_reply(cid, "shutting_down", "the daemon is stopping"))

    def _command(self, query: zenoh.Query, verb: str, payload: bytes, arrived: int) -> None:
        try:
            reply = self.handle_command(verb, payload, arrived)
        except Exception as exc:  # a bug must still answer, and hold
            self._log(f"command {verb} failed: {type(exc).__name__}: {exc}")
            cid = id_of_payload(payload, self.settings.api.max_id_chars)
            reply = error_reply(cid, "internal", f"the daemon failed on it: {exc}")
            self._do([Action("hold")])
        _answer(query, reply)

    def handle_command(self, verb: str, payload: bytes, arrived: int | None = None) -> bytes:
        """Validate, answer and act on one command (on the asyncio loop); the reply's bytes."""
        arrived = _now() if arrived is None else arrived
        api = self.settings.api
        try:
            cmd = parse_command(verb, payload, self._limits)
        except ApiError as exc:
            return error_reply(id_of_payload(payload, api.max_id_chars), exc.code, exc.message)
        # Keyed by verb and id: an id reused for another verb (a `stop` after a `grasp`)
        # must not be answered from the cache instead of being carried out.
        key = f"{cmd.verb}/{cmd.id}"
        cached = self._replies.get(key)
        if cached is not None:
            return cached
        try:
            if self._closing:
                raise ApiError("shutting_down", "the daemon is stopping")
            if cmd.verb == "grasp" and cmd.args.wrist == "planned" and not self._wrist.commandable:  # type: ignore[union-attr]
                raise ApiError("bad_field", '"wrist": "planned" needs a commandable wrist')
            fields, actions = self.supervisor.on_command(cmd, _now())
        except ApiError as exc:
            reply = error_reply(cmd.id, exc.code, exc.message)
            actions = []
        else:
            if cmd.verb == "status":
                fields = {**fields, **self.status()}
            reply = ok_reply(cmd.id, **clean(fields))
            self._requests[cmd.id] = arrived
            while len(self._requests) > api.id_cache:
                self._requests.popitem(last=False)
        self._replies.put(key, reply)
        self._do(actions)
        return reply

    def status(self) -> dict[str, Any]:
        loop = self.control
        return {
            "hand": self.settings.hand.side,
            "ready": self._ready,
            "uptime_s": round((_now() - self._started_ns) / 1e9, 1),
            "listen": self.settings.zenoh.listen,
            "processes": {
                "daemon": os.getpid(),
                "perception": None if self._perception is None else self._perception.pid,
                "planner": None if self._planner is None else self._planner.pid,
                "planner_pool": list(self._planner_pids),
                "simulator": None if self._sim is None else self._sim.pid,
            },
            "restarts": dict(self._restarts),
            "control": None
            if loop is None
            else {
                "running": loop.running,
                "scheduling": loop.scheduling,
                "faults": sorted(str(f) for f in loop.faults),
                "timing": loop.stats.summary().as_dict(),
            },
            "grip": {f: str(self._grip.phase(f)) for f in FINGERS} if self._grip_on else None,
        }

    # --- carrying out the supervisor's actions -----------------------------------------------

    def _do(self, actions: list[Action]) -> None:
        for action in actions:
            try:
                self._act(action)
            except Exception as exc:  # an action that fails must not take the daemon down
                self._log(f"action {action.kind} failed: {type(exc).__name__}: {exc}")
                with contextlib.suppress(Exception):
                    self.control.hold()  # type: ignore[union-attr]
                if action.kind not in ("event", "hold", "stop_wrist"):
                    detail = f"{action.kind}: {type(exc).__name__}: {exc}"
                    self._do(self.supervisor.on_action_failed(action.kind, detail))
                self._event(
                    {
                        "event": "action_failed",
                        "action": action.kind,
                        "detail": f"{type(exc).__name__}: {exc}",
                        "mode": self._mode(),
                        "id": None,
                    }
                )
        self._publish_mode()

    def _act(self, action: Action) -> None:
        loop = self.control
        kind, data = action.kind, action.data
        if kind == "event":
            self._event(data)
        elif kind == "plan":
            self._grip_on = False
            self._request_plan(data)
        elif kind == "follow":
            self._grip_on = False
            loop.acknowledge()  # type: ignore[union-attr]
            loop.follow(data["waypoints"], tag=data["tag"], guard_contact=data["guard"])  # type: ignore[union-attr]
        elif kind == "wrist":
            self._stop_wrist(command=False)
            path, attempt = np.asarray(data["poses"]), int(data["attempt"])
            self._wrist_task = asyncio.create_task(self._run_wrist(path, attempt))
        elif kind == "stop_wrist":
            self._stop_wrist(command=True)
        elif kind == "grip":
            q_grasp, fingers, force_n, limit = data
            self._grip.close(q_grasp, fingers, force_n, limit)
            self._grip_on = True
        elif kind == "tighten":
            for line in self._grip.tighten():
                self._note("grip", self.supervisor.command_id, detail=f"tighten: {line}")
        elif kind == "hold":
            loop.hold(release_blocked=data == "release_blocked")  # type: ignore[union-attr]
            self._stop_wrist(command=True)
        elif kind == "open":
            self._grip_on = False
            loop.set_target(np.asarray(data), check_tracking=False)  # type: ignore[union-attr]
        elif kind == "preshape":
            loop.set_target(data.applied_to(loop.commanded))  # type: ignore[union-attr]
        elif kind == "acknowledge":
            loop.acknowledge()  # type: ignore[union-attr]
        elif kind == "seed":
            self._seed = data
            if self._perception is not None:
                self._perception.send(("seed", data))
        else:
            raise ValueError(f"unknown action {kind!r}")

    # --- the wrist ---------------------------------------------------------------------------

    async def _run_wrist(self, path: np.ndarray, attempt: int) -> None:
        try:
            reached, why = await self._follow_wrist(path)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            reached, why = False, f"{type(exc).__name__}: {exc}"
        self._do(self.supervisor.on_wrist(reached, why, _now(), attempt))

    async def _follow_wrist(self, path: np.ndarray) -> tuple[bool, str]:
        wrist, d = self._wrist, self.settings.daemon
        start = None if wrist is None else wrist.pose()
        if start is None or not wrist.commandable:  # type: ignore[union-attr]
            return False, "no wrist pose to start from"
        for k, pose in enumerate(path[1:], start=1):
            target = start @ pose
            wrist.command_pose(target)  # type: ignore[union-attr]
            deadline = time.monotonic() + d.wrist_waypoint_timeout_s
            while not pose_reached(wrist.pose(), target, d.wrist_reached_m, d.wrist_reached_rad):  # type: ignore[union-attr]
                if time.monotonic() > deadline:
                    return False, f"waypoint {k} of {len(path) - 1} not reached in time"
                await asyncio.sleep(0.01)
        return True, ""

    def _stop_wrist(self, command: bool) -> None:
        task, self._wrist_task = self._wrist_task, None
        if task is not None and not task.done():
            task.cancel()
            if command and self._wrist is not None:
                pose = self._wrist.pose()
                if pose is not None:
                    with contextlib.suppress(Exception):
                        self._wrist.command_pose(pose)  # stop where it is

    # --- the control loop's events (from its thread) -----------------------------------------

    def _control_event_threadsafe(self, event: ControlEvent) -> None:
        aloop = self._aloop
        if aloop is None or aloop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            aloop.call_soon_threadsafe(self._on_control, event)

    def _on_control(self, event: ControlEvent) -> None:
        if event.kind == EventKind.MOTION_STARTED:
            # Once per request: a replan starts another motion under the same id, and that
            # is not the request's latency to the hand.
            arrived = self._requests.pop(event.detail, None)
            if arrived is not None:
                ms = (event.stamp_ns - arrived) / 1e6
                self._stages["request_to_command_ms"].append(ms)
                self._event(
                    {
                        "event": "first_command",
                        "latency_ms": round(ms, 2),
                        "mode": self._mode(),
                        "id": event.detail,
                    }
                )
            return
        if event.kind != EventKind.TARGET_REACHED:
            self._event(
                {
                    "event": "control",
                    "kind": str(event.kind),
                    "detail": event.detail,
                    "mode": self._mode(),
                    "id": self.supervisor.command_id,
                }
            )
        self._do(self.supervisor.on_control(event, _now()))

    # --- periodic tasks ----------------------------------------------------------------------

    async def _grip_task(self) -> None:
        while True:
            await asyncio.sleep(1.0 / self.settings.daemon.grip_rate_hz)
            try:
                self._grip_step()
            except Exception as exc:  # the grip task must outlive a bad update
                self._log(f"grip: {type(exc).__name__}: {exc}")
                self._do(self.supervisor.on_action_failed("grip", f"{type(exc).__name__}: {exc}"))

    def _grip_step(self) -> None:
        if not self._grip_on or self.control is None:
            return
        mode = self.supervisor.mode
        if mode not in GRIPPING and mode != Mode.FAULT:
            self._grip_on = False
            return
        state = self.control.last_state
        if state is None:
            return
        out = self._grip.update(state)
        force = [round(float(f), 3) for f in out.force_n]
        if force != self._force_sent:
            with contextlib.suppress(Exception):
                self._hand.set_force_limits(force)  # type: ignore[union-attr]
                self._force_sent = force
        if mode in GRIPPING:
            # Pressing fingers sit press_rad past their contact by design: a contact
            # signal dipping for a tick must not read as a tracking error (grip control
            # has its own verdicts: slip, missed, failed).
            self.control.set_target(out.targets_rad, check_tracking=False)
        self._do(self.supervisor.on_grip(out, _now()))

    async def _watchdog_task(self) -> None:
        while True:
            await asyncio.sleep(1.0 / self.settings.daemon.watchdog_rate_hz)
            try:
                planner_up = self._planner_ready and self._pending_plan is None
                self._do(self.supervisor.on_tick(_now(), planner_up))
                self._check_sim()
                self._check_children()
                self._feed_systemd()
            except Exception as exc:
                self._log(f"watchdog: {type(exc).__name__}: {exc}")

    def _feed_systemd(self) -> None:
        loop = self.control
        if loop is None or not self._ready:
            return
        interval = systemd.watchdog_interval_s()
        ticks = loop.stats.ticks
        healthy = loop.running and ticks > self._last_ticks
        self._last_ticks = ticks
        now = time.monotonic()
        # WATCHDOG=1 only while the loop ticks: a stuck loop lets systemd's watchdog fire.
        if healthy and interval is not None and now - self._last_watchdog >= interval / 2:
            systemd.watchdog()
            self._last_watchdog = now

    async def _state_task(self) -> None:
        while True:
            await asyncio.sleep(1.0 / self.settings.daemon.state_rate_hz)
            loop = self.control
            if loop is None or "state" not in self._pubs:
                continue
            message = state_message(
                self._mode(),
                loop.last_state,
                loop.commanded,
                self.supervisor.fault,
                _now(),
            )
            with contextlib.suppress(Exception):
                self._pubs["state"].put(dumps(message))

    async def _telemetry_task(self) -> None:
        while True:
            await asyncio.sleep(self.settings.daemon.telemetry_period_s)
            loop = self.control
            if loop is None or "telemetry" not in self._pubs:
                continue
            message = {
                "v": 1,
                "stamp_ns": _now(),
                "loop": {
                    "rate_hz": self.settings.control.rate_hz,
                    **loop.stats.summary().as_dict(),
                    "window_ticks": min(loop.stats.ticks, 10000),
                },
                "stages": {k: percentiles(list(v)) for k, v in self._stages.items()},
                "restarts": dict(self._restarts),
            }
            with contextlib.suppress(Exception):
                self._pubs["telemetry"].put(dumps(message))

    # --- SIGHUP ------------------------------------------------------------------------------

    def reload(self) -> None:
        """Reload the config file; apply its live sections, keep the rest (and say so)."""
        try:
            new = load_settings(self._config_path, self._overrides)
        except (ConfigError, OSError) as exc:
            self._note("reload_rejected", detail=str(exc))
            self._log(f"SIGHUP: config rejected, the old one is kept: {exc}")
            return
        old = self.settings
        changed = [
            f.name
            for f in dataclasses.fields(GraspdSettings)
            if f.name != "source" and getattr(new, f.name) != getattr(old, f.name)
        ]
        live = [name for name in changed if name in LIVE_SECTIONS]
        static = [name for name in changed if name not in LIVE_SECTIONS]
        # The planning process's worker pool is built once, at its start.
        static += [
            f"planning.{key}"
            for key in POOL_KEYS
            if getattr(new.planning, key) != getattr(old.planning, key)
        ]
        self.settings = dataclasses.replace(old, **{name: getattr(new, name) for name in live})
        self.supervisor.settings = self.settings.supervisor
        self._grip.settings = self.settings.grip
        self._limits = limits_from(self.settings, self._lo, self._hi)
        if ("planning" in live or "budgets" in live) and self._planner is not None:
            self._planner.send(("settings", self.settings))
        for child in (self._planner, self._perception):
            if child is not None:
                child.args = (self.settings,)  # a restart gets the live settings
        self._event(
            {
                "event": "reloaded",
                "applied": live,
                "needs_restart": static,
                "mode": self._mode(),
                "id": None,
            }
        )
        self._log(f"SIGHUP: applied {live or 'nothing'}; needs a restart: {static or 'nothing'}")

    # --- publishing --------------------------------------------------------------------------

    def _mode(self) -> str:
        return self.supervisor.mode.value

    def _note(self, kind: str, cid: str | None = None, **fields: Any) -> None:
        """An event of the daemon's own (not the supervisor's)."""
        self._event({"event": kind, "mode": self._mode(), "id": cid, **fields})

    def _event(self, fields: dict[str, Any]) -> None:
        pub = self._pubs.get("events")
        if pub is None:
            return
        with contextlib.suppress(Exception):
            pub.put(dumps(event_message(fields, _now())))

    def _publish_mode(self) -> None:
        mode = self._mode()
        if mode != self._last_mode:
            self._last_mode = mode
            fault = self.supervisor.fault
            systemd.status(f"{mode}: {fault}" if fault else mode)

    @staticmethod
    def _log(text: str) -> None:
        print(f"graspd: {text}", file=sys.stderr, flush=True)


def _answer(query: zenoh.Query, reply: bytes) -> None:
    with contextlib.suppress(Exception):
        query.reply(query.key_expr, reply)
    with contextlib.suppress(Exception):
        query.drop()


async def run_daemon(
    settings: GraspdSettings,
    sim: str | None,
    config_path: Path | None,
    overrides: Sequence[str],
) -> int:
    daemon = Daemon(settings, sim=sim, config_path=config_path, overrides=overrides)
    return await daemon.run()
