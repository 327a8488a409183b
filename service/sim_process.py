"""Starting and stopping the real-time simulator as a child process (`graspd sim run`), the way
hardware would be plugged in: it connects to the given zenoh endpoint."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Sequence
from typing import IO


def spawn_simulator(
    endpoint: str,
    objects: Sequence[str] = ("cylinder",),
    camera: str = "front",
    stdout: int | IO[str] | None = subprocess.PIPE,
    stderr: int | IO[str] | None = subprocess.PIPE,
    env: dict[str, str] | None = None,
    extra_args: Sequence[str] = (),
) -> subprocess.Popen[str]:
    args = [
        sys.executable,
        "-m",
        "service.cli",
        "sim",
        "run",
        "--connect",
        endpoint,
        "--camera",
        camera,
    ]
    for obj in objects:
        args += ["--object", obj]
    args += list(extra_args)
    return subprocess.Popen(args, stdout=stdout, stderr=stderr, text=True, env=env)


def stop_process(proc: subprocess.Popen, timeout_s: float) -> int:
    """SIGTERM, then SIGKILL if it has not exited in time; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)
