"""systemd's notify protocol, without libsystemd: `READY=1`, `WATCHDOG=1`, `STATUS=...`,
`STOPPING=1` as datagrams to `$NOTIFY_SOCKET` (a filesystem path, or an abstract socket written
with a leading "@"). Outside systemd (no NOTIFY_SOCKET) every call is a no-op that returns
False, so the daemon runs the same by hand.

The daemon (issue 6) sends READY=1 only once the hand, camera, pool and API are up, WATCHDOG=1
only while the control loop is healthy (`watchdog_interval_s` says how often), STATUS= lines on
mode changes and STOPPING=1 on SIGTERM. The unit is config/systemd/graspd.service.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


def _address(env: Mapping[str, str]) -> str | bytes | None:
    path = env.get("NOTIFY_SOCKET", "")
    if not path:
        return None
    if path.startswith("@"):
        return b"\0" + path[1:].encode()  # Linux abstract namespace
    return path


def notify(message: str, env: Mapping[str, str] | None = None) -> bool:
    """Send one notify message (e.g. "READY=1\\nSTATUS=holding"); True if it was sent. Never
    raises: a supervisor that cannot be told is no reason to stop controlling the hand."""
    address = _address(os.environ if env is None else env)
    if address is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.sendto(message.encode(), address)
        return True
    except OSError:
        return False


def ready(status: str = "") -> bool:
    return notify("READY=1" + (f"\nSTATUS={status}" if status else ""))


def watchdog() -> bool:
    return notify("WATCHDOG=1")


def status(text: str) -> bool:
    return notify(f"STATUS={text}")


def stopping() -> bool:
    return notify("STOPPING=1")


def watchdog_interval_s(env: Mapping[str, str] | None = None) -> float | None:
    """How often to send WATCHDOG=1: half of `$WATCHDOG_USEC` (systemd's advice), or None when
    the unit has no watchdog (or it is meant for another process: `$WATCHDOG_PID`)."""
    e = os.environ if env is None else env
    usec = e.get("WATCHDOG_USEC", "")
    pid = e.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) <= 0:
        return None
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    return int(usec) / 2e6
