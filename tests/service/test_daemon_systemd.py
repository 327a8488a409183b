"""The daemon's start: under a stand-in for systemd's notify socket, STATUS= lines while it starts,
READY=1 only once the hand, the camera (a perceived frame), the planning pool and the API are
up (a status query answers ready), WATCHDOG=1 while the control loop runs, STOPPING=1 on
SIGTERM, and a clean exit; and the starts it refuses (remote access it cannot secure, no
hardware driver)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from service.daemon.client import DaemonClient, free_endpoint, start_daemon, stop_daemon
from tests.service.conftest import START_S, log_tail


def _read(sock: socket.socket, into: list[tuple[float, str]], until: float) -> None:
    sock.settimeout(0.1)
    while time.monotonic() < until:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        into.append((time.monotonic(), data.decode()))


def test_notify_ready_watchdog_status_stopping(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    endpoint = free_endpoint()
    log = tmp_path / "daemon.log"
    messages: list[tuple[float, str]] = []
    env = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"}
    with log.open("w") as log_file:
        proc = start_daemon(endpoint, stderr=log_file, env=env)
        client = None
        try:
            deadline = time.monotonic() + START_S
            while not any("READY=1" in m for _, m in messages):
                assert time.monotonic() < deadline and proc.poll() is None, log_tail(log)
                _read(sock, messages, time.monotonic() + 0.5)
            ready_at = next(t for t, m in messages if "READY=1" in m)
            client = DaemonClient(endpoint, timeout_s=30)
            status = client.command("status")
            assert status["ready"] and status["control"]["running"]
            assert status["processes"]["planner_pool"]  # the pool was up before READY
            _read(sock, messages, time.monotonic() + 5.0)
            before = [m for t, m in messages if t < ready_at]
            assert any(m.startswith("STATUS=starting") for m in before)
            assert not any("WATCHDOG=1" in m for m in before)  # nothing to vouch for yet
            beats = [t for t, m in messages if m == "WATCHDOG=1" and t > ready_at]
            assert len(beats) >= 2  # every 0.5 s (a quarter of WATCHDOG_USEC) while healthy
            client.close()
            client = None
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=120) == 0
            _read(sock, messages, time.monotonic() + 0.5)
            assert any(m == "STOPPING=1" for _, m in messages)
        finally:
            if client is not None:
                client.close()
            stop_daemon(proc)
            sock.close()


def test_the_daemon_refuses_remote_access_it_cannot_secure(graspd_bin: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
    out = subprocess.run(
        [
            str(graspd_bin),
            "run",
            "--sim",
            "--set",
            'zenoh.listen="tcp/192.168.1.5:7447"',
            "--set",
            "zenoh.allow_remote=true",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    assert "TLS with access control" in out.stderr and "Traceback" not in out.stderr


def test_without_sim_the_daemon_says_no_hardware_driver_exists(graspd_bin: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
    out = subprocess.run(
        [str(graspd_bin), "run"], capture_output=True, text=True, env=env, timeout=120, check=False
    )
    assert out.returncode == 2 and "no hardware driver exists yet" in out.stderr
