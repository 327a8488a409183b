"""The notify protocol against a real datagram socket standing in for systemd."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from service import systemd


def test_messages_reach_the_notify_socket(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(str(path))
        env = {"NOTIFY_SOCKET": str(path)}
        assert systemd.notify("READY=1\nSTATUS=idle", env)
        assert server.recv(1024) == b"READY=1\nSTATUS=idle"


def test_an_abstract_socket_address() -> None:
    name = f"graspd-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(b"\0" + name.encode())
        assert systemd.notify("WATCHDOG=1", {"NOTIFY_SOCKET": "@" + name})
        assert server.recv(64) == b"WATCHDOG=1"


def test_outside_systemd_nothing_is_sent_and_nothing_raises(tmp_path: Path) -> None:
    assert systemd.notify("READY=1", {}) is False
    assert systemd.notify("READY=1", {"NOTIFY_SOCKET": str(tmp_path / "absent")}) is False


def test_the_watchdog_interval_is_half_of_watchdog_usec() -> None:
    assert systemd.watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 1.0
    assert systemd.watchdog_interval_s({}) is None
    assert systemd.watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    other = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert systemd.watchdog_interval_s(other) is None
    mine = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert systemd.watchdog_interval_s(mine) == 1.0


def test_the_unit_is_type_notify_with_a_watchdog() -> None:
    unit = (Path(__file__).parents[2] / "config" / "systemd" / "graspd.service").read_text()
    for line in ("Type=notify", "WatchdogSec=", "ExecStart=", "ExecReload=/bin/kill -HUP"):
        assert line in unit, line
