"""Driving a running daemon from Python, as `graspctl` does from a shell: commands, events,
state, telemetry; and, for simulated hardware, the simulator's side of the wire (the user's
arm moving the wrist, the simulator's ground truth). The demo, the benchmark and the tests
use it. `start_daemon` launches `graspd run --sim` on a loopback endpoint.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from typing import IO, Any, overload

import numpy as np
import zenoh

from drivers import wire


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class RollingLog(Sequence[Any]):
    """An append-only record that keeps only its newest `keep` items (or all, `keep=None`)
    but counts and indexes them as if it kept everything: `len()` is the number ever
    recorded, so a bookmark taken as `n = len(log)` marks the same item however many come
    after it (a plain list trimmed at its front shifts them: a test watching the states since
    `n` saw only the newest few once 2000 had arrived). Items older than the kept ones are
    gone: a slice from before them starts at the oldest kept. Thread-safe."""

    def __init__(self, keep: int | None = None) -> None:
        self._keep = keep
        self._items: list[Any] = []
        self._dropped = 0
        self._lock = threading.Lock()

    def append(self, item: Any) -> None:
        with self._lock:
            self._items.append(item)
            if self._keep is not None and len(self._items) > 2 * self._keep:
                cut = len(self._items) - self._keep  # trimmed in chunks: appends stay O(1)
                del self._items[:cut]
                self._dropped += cut

    def __len__(self) -> int:
        with self._lock:
            return self._dropped + len(self._items)

    @overload
    def __getitem__(self, index: int) -> Any: ...
    @overload
    def __getitem__(self, index: slice) -> list[Any]: ...
    def __getitem__(self, index: int | slice) -> Any:
        with self._lock:
            total = self._dropped + len(self._items)
            if isinstance(index, slice):
                start, stop, step = index.indices(total)
                if step != 1:
                    raise ValueError("a RollingLog slices with step 1 only")
                lo = max(start - self._dropped, 0)
                return self._items[lo : max(stop - self._dropped, lo)]
            i = index + total if index < 0 else index
            if not 0 <= i < total:
                raise IndexError(f"index {index} of a log of {total}")
            if i < self._dropped:
                raise IndexError(f"item {index} is no longer kept (the oldest is {self._dropped})")
            return self._items[i - self._dropped]


class DaemonClient:
    """A zenoh client of one daemon. Events, states and telemetry are recorded as they come
    (thread-safe); `wait_event` blocks until one matches."""

    def __init__(
        self, endpoint: str, hand: str = "left", prefix: str = "graspd", timeout_s: float = 30.0
    ) -> None:
        self.endpoint = endpoint
        self.base = f"{prefix}/{hand}"
        self.keys = wire.DeviceKeys(prefix)
        from config import load_settings

        conf_dict = load_settings(env={}).zenoh.client_config(endpoint, 5000)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                conf = zenoh.Config.from_json5(json.dumps(conf_dict))
                self.z = zenoh.open(conf)
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self._cond = threading.Condition()
        self.events: list[dict[str, Any]] = []
        # The streams keep their newest samples (the state comes at 50 Hz for hours), indexed
        # as if they kept all: `n = len(client.states)` stays a valid bookmark.
        self.states = RollingLog(keep=6000)
        self.telemetry = RollingLog(keep=1000)
        self.sim_status = RollingLog(keep=100)
        self._subs = [
            self.z.declare_subscriber(f"{self.base}/events", self._recorder(self.events)),
            self.z.declare_subscriber(f"{self.base}/state", self._recorder(self.states)),
            self.z.declare_subscriber(
                f"{self.base}/telemetry/timing", self._recorder(self.telemetry)
            ),
            self.z.declare_subscriber(self.keys.sim_status, self._recorder(self.sim_status)),
        ]
        self._wrist_pub = self.z.declare_publisher(self.keys.wrist_command)
        self._wrist_pose: np.ndarray | None = None
        self._subs.append(self.z.declare_subscriber(self.keys.wrist_pose, self._on_pose))

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            _, pose = wire.decode_pose(sample.payload.to_bytes())
        except wire.WireError:
            return
        self._wrist_pose = pose

    def wrist_pose(self, timeout_s: float = 10.0) -> np.ndarray:
        """The simulated wrist's world_T_hand, as the simulator publishes it."""
        return self.wait_for(lambda: self._wrist_pose, timeout_s)

    def _recorder(self, into: list | RollingLog) -> Callable[[zenoh.Sample], None]:
        def record(sample: zenoh.Sample) -> None:
            try:
                value = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            with self._cond:
                into.append(value)
                self._cond.notify_all()

        return record

    def command(self, verb: str, timeout_s: float = 10.0, **body: Any) -> dict[str, Any]:
        """Send a command ({"v": 1} added unless given), return the reply."""
        payload = json.dumps({"v": 1, **body})
        return self.raw(verb, payload.encode(), timeout_s)

    def raw(self, verb: str, payload: bytes, timeout_s: float = 10.0) -> dict[str, Any]:
        replies = list(self.z.get(f"{self.base}/cmd/{verb}", payload=payload, timeout=timeout_s))
        for r in replies:
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
        raise TimeoutError(f"no reply to {verb} within {timeout_s} s")

    def grasp(self, **body: Any) -> dict[str, Any]:
        return self.command("grasp", id=body.pop("id", uuid.uuid4().hex), **body)

    def wait_event(
        self,
        predicate: Callable[[dict[str, Any]], bool],
        timeout_s: float,
        since: int = 0,
    ) -> dict[str, Any]:
        """The first event (from index `since`) that matches; TimeoutError naming the last
        events seen otherwise."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for e in self.events[since:]:
                    if predicate(e):
                        return e
                left = deadline - time.monotonic()
                if left <= 0:
                    tail = [
                        (e.get("event"), e.get("detail") or e.get("reason"))
                        for e in self.events[-8:]
                    ]
                    raise TimeoutError(f"no matching event in {timeout_s} s; last: {tail}")
                self._cond.wait(left)

    def wait_for(self, what: Callable[[], Any], timeout_s: float) -> Any:
        """Poll `what` until it returns a value that is not None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = what()
            if value is not None:
                return value
            time.sleep(0.05)
        raise TimeoutError(f"not within {timeout_s} s")

    def latest_state(self) -> dict[str, Any] | None:
        with self._cond:
            return self.states[-1] if self.states else None

    def next_sim_status(self, timeout_s: float = 10.0) -> dict[str, Any]:
        with self._cond:
            n = len(self.sim_status)
        return self.wait_for(
            lambda: self.sim_status[-1] if len(self.sim_status) > n else None, timeout_s
        )

    def reset_scene(self, timeout_s: float = 10.0) -> None:
        """The simulator puts the objects and the wrist back where its scene began (the
        hand's joints stay as the daemon commands them: open it first)."""
        self.z.put(self.keys.sim_reset, b"{}")
        self.next_sim_status(timeout_s)  # a status after the reset
        time.sleep(1.0)  # older than a grasp's freshness bound: scenes after it decide

    def move_wrist(self, world_T_hand: np.ndarray) -> None:
        """The user's arm (the simulator's wrist carrier) moving the hand."""
        self._wrist_pub.put(wire.encode_pose(np.asarray(world_T_hand), time.monotonic_ns()))

    def move_wrist_to(
        self, world_T_hand: np.ndarray, timeout_s: float = 30.0, tolerance_m: float = 3e-3
    ) -> None:
        """Move the wrist and wait until the simulator reports it there."""
        target = np.asarray(world_T_hand)
        self.move_wrist(target)
        self.wait_for(
            lambda: (
                True
                if np.linalg.norm(self.wrist_pose()[:3, 3] - target[:3, 3]) < tolerance_m
                else None
            ),
            timeout_s,
        )

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._wrist_pub.undeclare()
        self.z.close()

    def __enter__(self) -> DaemonClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def daemon_command(
    endpoint: str, sim: str = "spawn", overrides: Sequence[str] = (), config: str | None = None
) -> list[str]:
    args = [sys.executable, "-m", "service.cli", "run", "--sim", sim]
    if config is not None:
        args += ["--config", config]
    args += ["--set", f"zenoh.listen={json.dumps(endpoint)}"]
    for o in overrides:
        args += ["--set", o]
    return args


def start_daemon(
    endpoint: str,
    sim: str = "spawn",
    overrides: Sequence[str] = (),
    stderr: int | IO[str] | None = None,
    config: str | None = None,
    env: dict[str, str] | None = None,
) -> subprocess.Popen[str]:
    """`graspd run --sim` as a child; GRASPD_* variables of this process are not passed on
    (the daemon's settings come from `overrides`), `env` is added."""
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}, **(env or {})}
    return subprocess.Popen(
        daemon_command(endpoint, sim, overrides, config),
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
        env=env,
    )


def stop_daemon(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    """SIGTERM and wait; SIGKILL if it does not stop in time. Its exit code."""
    from service.sim_process import stop_process

    return stop_process(proc, timeout_s)


def wait_ready(client: DaemonClient, proc: subprocess.Popen, timeout_s: float) -> dict[str, Any]:
    """Poll status until the daemon says it is ready (or it exits)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the daemon exited with code {proc.returncode}")
        try:
            status = client.command("status", timeout_s=2.0)
        except TimeoutError:
            continue
        if status.get("ready"):
            return status
        time.sleep(0.2)
    raise TimeoutError(f"the daemon was not ready within {timeout_s} s")
