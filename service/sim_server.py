"""The simulator as a device on a wire: `graspd sim run`.

The pybullet world runs in its own process in real time (physics at 1 / sim.time_step_s, sim
time locked to wall time on average, catching up after each render) and speaks the device
protocol of `drivers.wire` over zenoh on loopback: it publishes hand state, wrist pose and
camera frames, and takes joint targets, grip force limits and wrist poses. It connects to the
daemon's endpoint like hardware on a bus; the daemon never shares a process with pybullet
(which holds the GIL while it works)."""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import zenoh

from config import GraspdSettings
from drivers import wire
from sim.cameras import render, with_depth_noise
from sim.scene import SceneRequest, build_scene
from sim.transforms import invert

STATUS_PERIOD_S = 1.0


@dataclass
class RealtimeStats:
    """How well sim time kept to wall time."""

    steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    dropped_s: float = 0.0
    frames: int = 0
    bad_messages: int = 0
    max_lag_s: float = 0.0
    recent_realtime_factor: float = 0.0  # over the last status period

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0

    def as_dict(self) -> dict[str, float | int]:
        return {**asdict(self), "realtime_factor": self.realtime_factor}


class _Inbox:
    """The latest command of each kind, handed from zenoh's threads to the physics loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[str, object] = {}
        self.bad = 0

    def put(self, kind: str, value: object) -> None:
        with self._lock:
            self._items[kind] = value

    def take(self) -> dict[str, object]:
        with self._lock:
            items, self._items = self._items, {}
        return items


class SimServer:
    def __init__(
        self,
        settings: GraspdSettings,
        request: SceneRequest,
        camera: str,
        noise: bool = False,
        renderer: str | None = None,
    ) -> None:
        self.settings = settings
        self.keys = wire.DeviceKeys(settings.zenoh.key_prefix)
        self.camera = camera
        self.world, self.objects = build_scene(settings, request, renderer)
        self._rng = np.random.default_rng(request.seed) if noise else None
        self._inbox = _Inbox()
        self._start_poses = [self.world.object_pose(o) for o in self.objects]
        self._start_wrist = self.world.wrist_pose()

    def _subscriber(
        self, kind: str, decode: Callable[[bytes], object]
    ) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                self._inbox.put(kind, decode(sample.payload.to_bytes()))
            except wire.WireError as exc:
                self._inbox.bad += 1
                print(f"graspd sim: ignored a bad {kind} message: {exc}", file=sys.stderr)

        return on_sample

    def _apply(self, items: dict[str, object]) -> None:
        w = self.world
        try:
            if "targets" in items:
                w.command_hand(items["targets"][1])  # type: ignore[index]
            if "force" in items:
                w.set_force_limits(items["force"])  # type: ignore[arg-type]
            if "wrist" in items:
                w.command_wrist(items["wrist"][1])  # type: ignore[index]
            if "reset" in items:
                w.place_hand(self._start_wrist)
                for obj, pose in zip(self.objects, self._start_poses, strict=True):
                    w.place_object(obj, pose)
        except ValueError as exc:  # a decodable but unusable command changes nothing
            self._inbox.bad += 1
            print(f"graspd sim: refused a command: {exc}", file=sys.stderr)

    def serve(
        self, session: zenoh.Session, stop: threading.Event, duration_s: float | None = None
    ) -> RealtimeStats:
        s = self.settings
        w = self.world
        subs = [
            session.declare_subscriber(
                self.keys.hand_command, self._subscriber("targets", wire.decode_joint_targets)
            ),
            session.declare_subscriber(
                self.keys.hand_force_limits, self._subscriber("force", wire.decode_force_limits)
            ),
            session.declare_subscriber(
                self.keys.wrist_command, self._subscriber("wrist", wire.decode_pose)
            ),
            session.declare_subscriber(
                self.keys.sim_reset, self._subscriber("reset", lambda data: True)
            ),
        ]
        pubs = {
            k: session.declare_publisher(getattr(self.keys, k))
            for k in ("hand_state", "wrist_pose", "camera_frame", "sim_status")
        }
        stats = RealtimeStats()
        dt = w.dt
        state_every = max(1, round(1.0 / (s.control.hand_command_rate_hz * dt)))
        status_every = max(1, round(STATUS_PERIOD_S / dt))
        frame_period = 1.0 / min(s.sim.realtime_camera_rate_hz, s.camera.frame_rate_hz)
        next_frame = 0.0
        t0 = time.monotonic()
        last_sim, last_wall = 0.0, 0.0
        try:
            while not stop.is_set() and (duration_s is None or stats.sim_time_s < duration_s):
                self._apply(self._inbox.take())
                w.step()
                stats.steps += 1
                stats.sim_time_s = stats.steps * dt
                if stats.steps % state_every == 0:
                    now_ns = time.monotonic_ns()
                    pubs["hand_state"].put(wire.encode_hand_state(w.hand_state()))
                    pubs["wrist_pose"].put(wire.encode_pose(w.wrist_pose(), now_ns))
                if stats.sim_time_s >= next_frame:
                    pubs["camera_frame"].put(
                        wire.encode_frame(self._frame(), s.camera.depth_scale_m)
                    )
                    stats.frames += 1
                    next_frame += frame_period
                stats.wall_time_s = time.monotonic() - t0
                lag = stats.wall_time_s - stats.dropped_s - stats.sim_time_s
                stats.max_lag_s = max(stats.max_lag_s, lag)
                if lag < 0:
                    time.sleep(-lag)
                elif lag > s.sim.realtime_max_lag_s:
                    stats.dropped_s += lag  # give up on catching up this far: report it
                if stats.steps % status_every == 0:
                    stats.bad_messages = self._inbox.bad
                    span = stats.wall_time_s - last_wall
                    stats.recent_realtime_factor = (stats.sim_time_s - last_sim) / span
                    last_sim, last_wall = stats.sim_time_s, stats.wall_time_s
                    pubs["sim_status"].put(json.dumps(self._status(stats)).encode())
        finally:
            for sub in subs:
                sub.undeclare()
            for pub in pubs.values():
                pub.undeclare()
        stats.bad_messages = self._inbox.bad
        stats.wall_time_s = time.monotonic() - t0
        return stats

    def _status(self, stats: RealtimeStats) -> dict[str, object]:
        """Timing, and the simulator's ground truth (no real device has it): each object's
        pose in the hand frame, and whether the hand touches the table."""
        hand_T_world = invert(self.world.wrist_pose())
        truth = [
            {
                "name": o.spec.name,
                "label": o.label,
                "hand_T_obj": (hand_T_world @ self.world.object_pose(o)).tolist(),
            }
            for o in self.objects
        ]
        return {
            **stats.as_dict(),
            "objects": truth,
            "hand_touches_table": self.world.hand_touches_table(),
        }

    def _frame(self):
        # The frame is stamped when it is taken: the world as it is when rendering starts
        # (a render takes 30-70 ms, during which nothing else happens here), on this
        # machine's monotonic clock, which the daemon's processes share.
        stamp = time.monotonic_ns()
        frame = render(self.world, self.camera).frame
        frame = type(frame)(
            stamp,
            frame.color,
            frame.depth_m,
            frame.intrinsics,
            frame.hand_T_cam,
            frame.meta,
        )
        if self._rng is not None:
            frame = with_depth_noise(frame, self.settings, self._rng)
        return frame

    def close(self) -> None:
        self.world.close()
