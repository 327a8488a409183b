"""Fixtures that run the daemon: one shared `graspd run --sim` for the tests of a module that
only command and watch it (module-scoped: two daemons with their simulators at once would
crowd 2 cores), and helpers for the tests that need their own (they kill its parts)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from subprocess import Popen

import pytest

from service.daemon.client import (
    DaemonClient,
    free_endpoint,
    start_daemon,
    stop_daemon,
    wait_ready,
)

# Generous: a daemon starts in 10-30 s on a quiet 2-core machine (spawned workers import
# open3d, pinocchio and FCL; the simulator loads EGL); a grasp takes 1-3 s.
START_S = 240.0
GRASP_S = 90.0


@dataclass
class RunningDaemon:
    proc: Popen
    client: DaemonClient
    endpoint: str
    config: Path
    log: Path
    status: dict

    def pids(self) -> list[int]:
        p = self.status["processes"]
        out = [p["daemon"], p["perception"], p["planner"], *p["planner_pool"]]
        if p.get("simulator"):
            out.append(p["simulator"])
        return [pid for pid in out if pid]


def log_tail(path: Path, lines: int = 40) -> str:
    with contextlib.suppress(OSError):
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    return ""


@contextlib.contextmanager
def running_daemon(
    tmp: Path, sim: str = "spawn", overrides: tuple[str, ...] = (), config_text: str = ""
) -> Iterator[RunningDaemon]:
    """A daemon on a free loopback port, stopped on every exit path (SIGTERM, then SIGKILL)."""
    endpoint = free_endpoint()
    config = tmp / "site.toml"
    config.write_text(config_text or "# site config for the daemon under test\n")
    log = tmp / "daemon.log"
    with log.open("w") as log_file:
        proc = start_daemon(endpoint, sim, overrides, stderr=log_file, config=str(config))
        client = None
        try:
            client = DaemonClient(endpoint, timeout_s=START_S)
            status = wait_ready(client, proc, START_S)
            yield RunningDaemon(proc, client, endpoint, config, log, status)
        except Exception:
            print(log_tail(log))
            raise
        finally:
            if client is not None:
                client.close()
            stop_daemon(proc)


@pytest.fixture(scope="module")
def sim_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    with running_daemon(tmp_path_factory.mktemp("daemon")) as d:
        yield d


def grasp_and_hold(client: DaemonClient, cid: str, **body) -> list[dict]:
    """Grasp, wait until holding; the events of that grasp. A stall of the simulator's hand
    state (this machine is shared: the simulator lags now and then) faults and recovers by
    itself; the grasp then goes on, which is what a person would see too."""
    n = len(client.events)
    reply = client.grasp(id=cid, **body)
    assert reply["ok"], reply
    end = client.wait_event(
        lambda e: e.get("id") == cid and e["event"] in ("holding", "gave_up", "out_of_reach"),
        GRASP_S,
        n,
    )
    events = [e for e in client.events[n:] if e.get("id") == cid]
    if end["event"] != "holding":
        # Every event, untruncated: the assertion rewriter would cut the list after a few.
        summary = "\n".join(
            f"  {e['event']}: {e.get('detail') or e.get('reason') or ''}" for e in client.events[n:]
        )
        pytest.fail(f"the grasp {cid!r} ended {end['event']!r}, not holding:\n{summary}")
    return events


def release(client: DaemonClient, cid: str, reset: bool = True) -> None:
    """Release and wait until open; then (by default) put the scene back as it began: a grasp
    and its release nudge the object, and the next test wants it where the scene put it."""
    n = len(client.events)
    reply = client.command("release", id=cid)
    assert reply["ok"], reply
    client.wait_event(lambda e: e.get("id") == cid and e["event"] == "released", GRASP_S, n)
    if reset:
        client.reset_scene()


def settle(seconds: float) -> None:
    time.sleep(seconds)
