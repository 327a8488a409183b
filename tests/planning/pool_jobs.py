"""Jobs and initializers for tests/planning/test_pool.py.

They live in an importable module, not in the test file, because spawned workers unpickle
functions by module and name: the child imports this module, never the test itself.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any


def init_state(scale: float) -> dict[str, Any]:
    """A stand-in for loading a hand model: the state every job on this worker receives."""
    return {"scale": scale, "pid": os.getpid()}


def init_raises(message: str) -> dict[str, Any]:
    """An initializer that fails, as a missing URDF would."""
    raise RuntimeError(message)


def scaled(state: dict[str, Any], x: float) -> float:
    """Reads the initializer's state: proves the job ran with it."""
    return float(state["scale"] * x)


def worker_pid(state: dict[str, Any]) -> int:
    """The pid of the worker that ran the job (and that warmed up the state)."""
    assert state["pid"] == os.getpid()
    return os.getpid()


def raises(state: dict[str, Any], message: str) -> None:
    """An exception inside a job: the pool reports it and keeps the worker."""
    raise ValueError(message)


def hard_exit(state: dict[str, Any], code: int) -> None:
    """A worker dying mid-job without a word, as a segfault in native code would."""
    os._exit(code)


def segfault(state: dict[str, Any]) -> None:
    """A worker killed by SIGSEGV mid-job, as a crash in a native library would."""
    os.kill(os.getpid(), signal.SIGSEGV)


def sleep_then(state: dict[str, Any], seconds: float, value: float) -> float:
    """A job that takes `seconds`: past its deadline it must be stopped from outside."""
    time.sleep(seconds)
    return value


def wait_for_file(state: dict[str, Any], path: str, value: float) -> float:
    """A job that runs until the test creates `path` (60 s at most): late for as long as the
    test wants, whatever the machine's speed."""
    deadline = time.monotonic() + 60.0
    while not os.path.exists(path) and time.monotonic() < deadline:
        time.sleep(0.01)
    return value


def finger_job_crashing(state: Any, job: Any, *clock: Any) -> Any:
    """The index finger's job kills its worker, as a crash in native code would; the other
    fingers plan normally."""
    from planning.finger_jobs import run_finger_job

    if job.finger == "index":
        os._exit(3)
    return run_finger_job(state, job, *clock)


def finger_job_hanging(state: Any, job: Any, *clock: Any) -> Any:
    """The thumb's job never returns (a hung worker); the other fingers plan normally."""
    from planning.finger_jobs import run_finger_job

    if job.finger == "thumb":
        time.sleep(3600)
    return run_finger_job(state, job, *clock)
