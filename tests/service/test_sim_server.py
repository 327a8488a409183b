"""The real-time simulator as a device on a wire: a stand-in daemon listens on a free loopback
port, `graspd sim run` connects to it, and the remote devices drive it over zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest

from config import load_settings
from drivers import wire
from service.remote_devices import RemoteCamera, RemoteHand, RemoteWrist
from service.sim_process import spawn_simulator, stop_process
from service.zenoh_io import session

ENV = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
# Generous: the simulator starts in 2-5 s here; every wait allows ten times that.
TIMEOUT_S = 60.0


def wait_until(predicate, timeout_s: float = TIMEOUT_S, period_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(period_s)
    raise AssertionError("condition not met in time")


@pytest.fixture
def daemon_side(loopback_endpoint: str) -> Iterator[tuple[object, wire.DeviceKeys, str]]:
    zs = load_settings(env={}, overrides=[f"zenoh.listen={json.dumps(loopback_endpoint)}"]).zenoh
    with session(zs.session_config()) as s:
        yield s, wire.DeviceKeys(zs.key_prefix), loopback_endpoint


@pytest.fixture
def simulator(daemon_side) -> Iterator[subprocess.Popen[str]]:
    _, _, endpoint = daemon_side
    proc = spawn_simulator(endpoint, ("cylinder",), "front", env=ENV)
    try:
        yield proc
    finally:
        stop_process(proc, TIMEOUT_S)


def test_remote_devices_drive_the_realtime_simulator(daemon_side, simulator) -> None:
    z, keys, _ = daemon_side
    hand, camera, wrist = (
        RemoteHand(z, keys),
        RemoteCamera(z, keys, TIMEOUT_S),
        RemoteWrist(z, keys),
    )
    statuses: list[dict] = []
    status_sub = z.declare_subscriber(
        keys.sim_status, lambda s: statuses.append(json.loads(s.payload.to_bytes()))
    )
    try:
        first = hand.wait_state(TIMEOUT_S)
        assert np.allclose(first.positions_rad, 0.0, atol=0.02)  # starts open
        # A malformed command is refused and moves nothing.
        z.put(keys.hand_command, b'{"positions_rad": {"index_mcp_pitch": NaN}}')
        target = np.array([0.0, 0.0, 0.0, 0.6, 0.6, 0.6, 0.6])
        hand.command(target)
        reached = wait_until(
            lambda: (
                (st := hand.state()) is not None
                and np.allclose(st.positions_rad, target, atol=0.02)
                and st
            )
        )
        assert reached.stamp_ns > first.stamp_ns
        frame = camera.read()
        assert frame.depth_m.shape == (480, 640) and np.count_nonzero(frame.depth_m) > 10000
        assert frame.meta["camera"] == "front"
        assert np.allclose(frame.hand_T_cam[3], [0, 0, 0, 1])
        wait_until(lambda: wrist.pose() is not None)
        start = wrist.pose()
        goal = start.copy()
        goal[:3, 3] += [0.0, -0.02, 0.03]
        wrist.command_pose(goal)
        wait_until(lambda: np.linalg.norm(wrist.pose()[:3, 3] - goal[:3, 3]) < 1e-3)
        status = wait_until(lambda: statuses and statuses[-1])
        assert status["steps"] > 0 and status["bad_messages"] >= 1
    finally:
        status_sub.undeclare()
        for device in (hand, camera, wrist):
            device.close()
    simulator.send_signal(signal.SIGTERM)
    out, err = simulator.communicate(timeout=TIMEOUT_S)
    assert simulator.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["steps"] > 0 and stats["frames"] > 0
