"""The perception worker process: reads the camera continuously and perceives every frame.

It runs in its own process because open3d holds the GIL while it works (the field notes: a
1 kHz thread beside it had 1 s periods). In simulated-hardware mode the camera is the
simulator's, over zenoh (this process connects to the daemon's endpoint as a client); the
hand's joint state (for masking the fingers out of the depth) and the wrist's pose (to place
the object in the world while the wrist moves) come the same way.

To the daemon, over the pipe:
- ("ready", pid) once the camera is subscribed;
- ("scene", meta, scene_bytes) per frame: `meta` is the small summary the daemon's supervisor
  needs (`SceneRef` fields), `scene_bytes` the pickled `SceneModel` for the planner, passed
  on without being unpickled in the daemon (its process stays light);
- ("heartbeat", info) at least every `daemon.worker_heartbeat_s` when no frame comes;
- ("error", text) when a frame could not be perceived (the worker goes on).
From the daemon: ("seed", (u, v) or None), ("stop",). EOF on the pipe also stops it.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import Connection

import numpy as np

from config import GraspdSettings
from drivers import wire
from drivers.interfaces import DeviceError


class _Recent:
    """A device's recent messages by their arrival on this process's monotonic clock (the
    frames' clock too), to look up what the hand and the wrist were doing when a frame was
    taken. The hand's own stamps are on the hand's clock and cannot be compared."""

    def __init__(self, decode, size: int = 64) -> None:
        self._decode = decode
        self._lock = threading.Lock()
        self._ring: deque[tuple[int, object]] = deque(maxlen=size)

    def add(self, data: bytes) -> None:
        try:
            value = self._decode(data)
        except wire.WireError:
            return
        with self._lock:
            self._ring.append((time.monotonic_ns(), value))

    def at(self, stamp_ns: int, max_gap_ns: int = 50_000_000):
        with self._lock:
            if not self._ring:
                return None
            stamp, value = min(self._ring, key=lambda sv: abs(sv[0] - stamp_ns))
        return value if abs(stamp - stamp_ns) <= max_gap_ns else None


def _meta(scene, frame, seed, world_T_hand, perceive_ms: float) -> dict:
    target = scene.target
    centre_hand = None if target is None else np.asarray(target.centre_hand, dtype=float)
    centre_world = None
    if centre_hand is not None and world_T_hand is not None:
        centre_world = (world_T_hand[:3, :3] @ centre_hand + world_T_hand[:3, 3]).tolist()
    return {
        "stamp_ns": int(frame.stamp_ns),
        "done_ns": time.monotonic_ns(),
        "found": target is not None,
        "centre_hand": None if centre_hand is None else centre_hand.tolist(),
        "centre_world": centre_world,
        "seed_pixel": seed,
        "failure": None if scene.failure is None else scene.failure.value,
        "reason": scene.reason,
        "perceive_ms": perceive_ms,
    }


def perception_main(conn: Connection, settings: GraspdSettings) -> None:
    # Lowered before the imports: open3d's take seconds of CPU, and a restarted worker
    # importing at the daemon's priority would take it from the simulator while the hand holds.
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, settings.daemon.perception_nice)
    from perception.pipeline import perceive
    from service.perceive_cli import hand_model
    from service.remote_devices import RemoteCamera
    from service.zenoh_io import session

    zs = settings.zenoh
    keys = wire.DeviceKeys(zs.key_prefix)
    beat_s = settings.daemon.worker_heartbeat_s
    model = hand_model(settings)
    seed: tuple[int, int] | None = None
    frames = 0
    with session(zs.client_config(zs.listen, int(settings.daemon.start_timeout_s * 1000))) as z:
        camera = RemoteCamera(z, keys, beat_s)
        states = _Recent(wire.decode_hand_state)
        poses = _Recent(lambda data: wire.decode_pose(data)[1])
        subs = [
            z.declare_subscriber(keys.hand_state, lambda s: states.add(s.payload.to_bytes())),
            z.declare_subscriber(keys.wrist_pose, lambda s: poses.add(s.payload.to_bytes())),
        ]
        try:
            conn.send(("ready", os.getpid()))
            while True:
                try:
                    while conn.poll():
                        message = conn.recv()
                        if message[0] == "stop":
                            return
                        if message[0] == "seed":
                            seed = None if message[1] is None else tuple(message[1])
                except (EOFError, OSError):
                    return  # the daemon is gone
                try:
                    frame = camera.read()
                except DeviceError as exc:
                    conn.send(("heartbeat", {"frames": frames, "camera": str(exc)}))
                    continue
                frames += 1
                state = states.at(frame.stamp_ns)
                if state is None:
                    # Without the fingers' pose at the frame's time they cannot be masked out
                    # of the depth, and would be taken for the object: skip the frame.
                    conn.send(("heartbeat", {"frames": frames, "camera": "no hand state"}))
                    continue
                try:
                    hand = model.hand_shape(model.clamp(np.asarray(state.positions_rad)))
                    t0 = time.perf_counter()
                    scene = perceive(frame, settings.for_perception(), hand, seed).scene
                    ms = (time.perf_counter() - t0) * 1e3
                    meta = _meta(scene, frame, seed, poses.at(frame.stamp_ns), ms)
                    conn.send(("scene", meta, pickle.dumps(scene, pickle.HIGHEST_PROTOCOL)))
                except (EOFError, OSError, BrokenPipeError):
                    return
                except Exception as exc:  # a bad frame costs that frame, not the worker
                    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                    conn.send(("error", f"perception failed on a frame: {text}"))
        finally:
            for sub in subs:
                sub.undeclare()
            camera.close()
