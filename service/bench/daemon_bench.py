"""`graspd bench control --daemon`: the control loop's timing inside the running daemon, and the
latency from a grasp request to the first joint command of its plan.

It starts `graspd run --sim` (the simulator, the perception worker and the planning process
with it, all on this machine's cores), then:
- idle: no command for `seconds` (at least 10.5 s, so that the loop's 10 000-tick window
  holds only idle ticks); the simulator and perception still run, as they always do;
- loaded: grasp cycles back to back (grasp the cylinder, hold, release, the simulator puts it
  back) for `seconds` and at least `grasps` grasps: perception and planning running;
- the latency of each grasp as the daemon measures it: from the command's arrival in the
  daemon's zenoh callback to the control loop's first command to the hand that carries the new
  plan (validation, the supervisor, the scene hand-off, planning in the planning process, the
  plan's return, the loop's pick-up, up to one 100 Hz hand period). Perception is already
  running: the grasp uses the latest scene.

With `kill_pool_worker`, each grasp cycle first SIGKILLs the planning pool's first worker (the
CI failure of test_a_dead_pool_worker_costs_nothing_the_grasp_can_see, repeated): the notes
count the grasps whose approach a tracking error halted, those a stall of the hand's state
interrupted, and those that gave up.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Sequence

import numpy as np

from config import GraspdSettings
from service.bench.stats import Summary, summarize
from service.control.timing import TimingSummary

_WINDOW_S = 10.5  # the loop's timing window is its last 10 000 ticks (10 s at 1 kHz)
_START_S = 240.0
_GRASP_S = 90.0


def _summary(status: dict) -> TimingSummary:
    t = status["control"]["timing"]
    return TimingSummary(t["ticks"], t["p50_us"], t["p99_us"], t["max_us"], t["overruns"])


def _grasp_cycle(client, k: int, kill_pool_worker: bool) -> tuple[float | None, str, set[str]]:
    """One grasp, hold, release and scene reset: the grasp's latency, how it ended, and which
    of "tracking_error" / "stale_state" it met."""
    cid = f"bench-{k}"
    n = len(client.events)
    if kill_pool_worker:
        # The status may name a worker the pool replaced a moment ago.
        with contextlib.suppress(ProcessLookupError):
            os.kill(client.command("status")["processes"]["planner_pool"][0], signal.SIGKILL)
    client.grasp(id=cid)
    end = client.wait_event(
        lambda e: e.get("id") == cid and e["event"] in ("holding", "gave_up", "out_of_reach"),
        _GRASP_S,
        n,
    )
    first = [e for e in client.events[n:] if e.get("id") == cid and e["event"] == "first_command"]
    met = {e.get("kind") for e in client.events[n:] if e["event"] == "control"}
    met &= {"tracking_error", "stale_state"}
    rid = f"bench-release-{k}"
    m = len(client.events)
    client.command("release", id=rid)
    client.wait_event(lambda e: e.get("id") == rid and e["event"] == "released", _GRASP_S, m)
    client.reset_scene()
    return (first[0]["latency_ms"] if first else None), end["event"], met


def run(
    settings: GraspdSettings,
    seconds: float,
    grasps: int,
    overrides: Sequence[str] = (),
    kill_pool_worker: bool = False,
) -> tuple[list[tuple[str, TimingSummary]], list[Summary], list[str]]:
    from service.daemon.client import (
        DaemonClient,
        free_endpoint,
        start_daemon,
        stop_daemon,
        wait_ready,
    )

    endpoint = free_endpoint()
    phase_s = max(seconds, _WINDOW_S)
    proc = start_daemon(endpoint, overrides=overrides)
    client = None
    notes: list[str] = []
    try:
        client = DaemonClient(endpoint, timeout_s=_START_S)
        wait_ready(client, proc, _START_S)
        time.sleep(3.0)  # let start-up settle
        o0 = client.command("status")["control"]["timing"]["overruns"]
        time.sleep(phase_s)
        idle_status = client.command("status")
        idle = _summary(idle_status)
        idle = TimingSummary(idle.ticks, idle.p50_us, idle.p99_us, idle.max_us, idle.overruns - o0)
        latencies: list[float] = []
        outcomes: dict[str, int] = {}
        met: dict[str, int] = {"tracking_error": 0, "stale_state": 0}
        o1 = idle_status["control"]["timing"]["overruns"]
        t_end = time.monotonic() + phase_s
        k = 0
        loaded = None
        while k < grasps or time.monotonic() < t_end:
            latency, outcome, seen = _grasp_cycle(client, k, kill_pool_worker)
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            for kind in seen:
                met[kind] += 1
            if latency is not None:
                latencies.append(latency)
            k += 1
            if time.monotonic() >= t_end and loaded is None:
                # The last 10 s of ticks are all grasp cycles from here on.
                s = client.command("status")
                loaded = _summary(s)
                loaded = TimingSummary(
                    loaded.ticks, loaded.p50_us, loaded.p99_us, loaded.max_us, loaded.overruns - o1
                )
        if loaded is None:
            s = client.command("status")
            loaded = _summary(s)
        sim = client.next_sim_status()
        notes.append(
            f"simulator: real-time factor {sim['realtime_factor']:.2f} since its start, "
            f"{sim['dropped_s']:.1f} s of lag dropped in {sim['wall_time_s']:.0f} s (it runs at "
            "a lower CPU priority than the daemon, daemon.sim_nice)"
        )
        telemetry = client.telemetry[-1] if client.telemetry else {}
        stages = telemetry.get("stages", {})
        killed = ", a pool worker killed before each" if kill_pool_worker else ""
        notes.append(
            f"{k} grasp cycles{killed}: {outcomes}; grasps that met a tracking error "
            f"{met['tracking_error']}, a stall of the hand's state {met['stale_state']}"
        )
        notes.append(
            f"perception {stages.get('perception_ms', {})} ms, "
            f"planning {stages.get('plan_ms', {})} ms (the daemon's telemetry)"
        )
        notes.append(
            f"timing window: the loop's last 10 000 ticks at the end of each phase; overruns "
            f"counted within the phase; the loop's thread: {idle_status['control']['scheduling']}"
            f" (control.sched_fifo = {str(settings.control.sched_fifo).lower()})"
        )
    finally:
        if client is not None:
            client.close()
        stop_daemon(proc)
    rows = [("daemon idle (simulator + perception running)", idle)]
    rows.append(("daemon grasping (perception + planning running)", loaded))
    if not latencies:
        raise RuntimeError(f"no grasp reached its first joint command: {outcomes}")
    name = "grasp request -> first joint command"
    return rows, [summarize(name, np.array(latencies) / 1e3)], notes
