"""The `Hand`, `Camera` and `Wrist` of a device on the far side of zenoh (the real-time
simulator today): the daemon's view of hardware it does not share a process with."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from drivers import wire
from drivers.interfaces import Camera, DeviceError, Hand, Wrist
from drivers.types import HandState, RGBDFrame


class Latest:
    """The newest sample of a subscription, decoded when it is asked for, with a way to wait
    for a newer one.

    Decoding happens in the reader's thread, not in zenoh's callback: in the daemon the reader
    is the control loop, and a callback decoding 100 hand states a second would take the GIL
    from it at random moments (62 us each); storing the bytes takes a few microseconds. A
    sample that does not decode is counted in `bad` and skipped: the last good one stays."""

    def __init__(self, session: zenoh.Session, key: str, decode) -> None:
        self._decode = decode
        self._cond = threading.Condition()
        self._raw: bytes | None = None
        self._received = 0  # samples received
        self._looked = 0  # the received count last decoded (or found bad)
        self._value = None  # decoded from the newest good sample
        self._count = 0  # good samples so far, as of the last decode
        self.bad = 0

        def on_sample(sample: zenoh.Sample) -> None:
            raw = sample.payload.to_bytes()
            with self._cond:
                self._raw, self._received = raw, self._received + 1
                self._cond.notify_all()

        self._sub = session.declare_subscriber(key, on_sample)

    def _refresh(self) -> None:
        """Decode the newest sample if it is new (the lock held)."""
        if self._looked == self._received:
            return
        self._looked = self._received
        try:
            value = self._decode(self._raw)
        except wire.WireError:
            self.bad += 1
            return
        self._value, self._count = value, self._count + 1

    def get(self):
        with self._cond:
            self._refresh()
            return self._value, self._count

    def wait_newer(self, count: int, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._refresh()
                if self._count > count:
                    return self._value, self._count
                left = deadline - time.monotonic()
                if left <= 0 or not self._cond.wait_for(
                    lambda: self._received > self._looked, left
                ):
                    return None, count

    def close(self) -> None:
        self._sub.undeclare()


class RemoteHand(Hand):
    def __init__(self, session: zenoh.Session, keys: wire.DeviceKeys) -> None:
        self._state = Latest(session, keys.hand_state, wire.decode_hand_state)
        self._cmd = session.declare_publisher(keys.hand_command)
        self._force = session.declare_publisher(keys.hand_force_limits)

    def command(self, positions_rad: np.ndarray) -> None:
        q = np.asarray(positions_rad, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 7 finite joint targets, got {q!r}")
        self._cmd.put(wire.encode_joint_targets(q, time.monotonic_ns()))

    def state(self) -> HandState:
        value, _ = self._state.get()
        if value is None:
            raise DeviceError("no hand state received yet")
        return value

    def wait_state(self, timeout_s: float) -> HandState:
        """The next state published after this call."""
        _, count = self._state.get()
        value, _ = self._state.wait_newer(count, timeout_s)
        if value is None:
            raise DeviceError(f"no hand state within {timeout_s} s")
        return value

    def set_force_limits(self, force_n: Sequence[float]) -> None:
        f = np.asarray(force_n, dtype=float)
        if f.shape != (5,) or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValueError(f"expected 5 finite, non-negative forces, got {f!r}")
        self._force.put(wire.encode_force_limits(f))

    def close(self) -> None:
        self._state.close()
        self._cmd.undeclare()
        self._force.undeclare()


class RemoteCamera(Camera):
    def __init__(
        self, session: zenoh.Session, keys: wire.DeviceKeys, timeout_s: float = 2.0
    ) -> None:
        self._frames = Latest(session, keys.camera_frame, wire.decode_frame)
        self._seen = 0
        self._timeout_s = timeout_s

    def read(self) -> RGBDFrame:
        value, self._seen = self._frames.wait_newer(self._seen, self._timeout_s)
        if value is None:
            raise DeviceError(f"no camera frame within {self._timeout_s} s")
        return value

    def close(self) -> None:
        self._frames.close()


class RemoteWrist(Wrist):
    def __init__(self, session: zenoh.Session, keys: wire.DeviceKeys) -> None:
        self._pose = Latest(session, keys.wrist_pose, wire.decode_pose)
        self._cmd = session.declare_publisher(keys.wrist_command)

    @property
    def commandable(self) -> bool:
        return True

    def pose(self) -> np.ndarray | None:
        value, _ = self._pose.get()
        return None if value is None else value[1]

    def command_pose(self, world_T_hand: np.ndarray) -> None:
        self._cmd.put(wire.encode_pose(np.asarray(world_T_hand, dtype=float), time.monotonic_ns()))

    def close(self) -> None:
        self._pose.close()
        self._cmd.undeclare()
