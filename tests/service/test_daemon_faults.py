"""Killing the daemon's parts (`graspd run --sim`, its own daemon): the perception worker, the
planning process, a planning pool worker, a hung planner and the simulator. Each is reported,
holds the grip (the commanded targets never open), and recovers where the design says: workers
are restarted and the next grasp works; the simulator's loss is a hardware fault that waits for
the person's `stop`. Last, SIGTERM stops everything: no child process is left."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest

from config import load_settings
from config.o7 import ACTUATED_JOINTS
from tests.service.conftest import (
    GRASP_S,
    RunningDaemon,
    grasp_and_hold,
    release,
    running_daemon,
)

SETTINGS = load_settings(env={})
CLOSING = [j for j in ACTUATED_JOINTS if j.endswith("mcp_pitch") or j == "thumb_cmc_yaw"]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    with running_daemon(tmp_path_factory.mktemp("fault_daemon")) as d:
        yield d


@pytest.fixture(autouse=True)
def idle_again(daemon: RunningDaemon) -> Iterator[None]:
    """Whatever a test leaves, the next starts idle with the scene as it began."""
    yield
    c = daemon.client
    if daemon.proc.poll() is not None:
        return
    c.command("stop")  # acknowledges a fault, ends a grasp in progress
    release(c, f"cleanup-{time.monotonic_ns()}")  # open, and the scene put back


def _targets_since(client, n: int) -> np.ndarray:
    return np.array([[s["targets_rad"][j] for j in CLOSING] for s in client.states[n:]])


def _never_opened(client, n: int, tol: float = 1e-3) -> None:
    """The commanded closing joints never moved toward open after state sample n."""
    t = _targets_since(client, n)
    assert len(t) > 2
    assert np.all(np.diff(t, axis=0) >= -tol), np.diff(t, axis=0).min()


def _settled(client) -> None:
    """Holding is declared once the fingers rest on the object; the commanded joints finish
    their re-anchoring a moment later (a finger that reached past its felt contact has its
    command brought back to `grip.press_rad` past it, still pressing under the force limit).
    The fault tests watch the commands from then on."""
    time.sleep(1.0)


def _event(client, n: int, what, timeout_s: float = GRASP_S) -> dict:
    return client.wait_event(what, timeout_s, n)


def _status(client) -> dict:
    return client.command("status")


def test_killing_the_perception_worker_while_holding_keeps_the_grip(daemon) -> None:
    c = daemon.client
    grasp_and_hold(c, "f-perc")
    _settled(c)
    pid = _status(c)["processes"]["perception"]
    n_ev, n_st = len(c.events), len(c.states)
    os.kill(pid, signal.SIGKILL)
    lost = _event(c, n_ev, lambda e: e["event"] == "worker_lost")
    assert lost["worker"] == "perception"
    back = _event(c, n_ev, lambda e: e["event"] == "restarted" and e["worker"] == "perception")
    assert back["pid"] != pid
    # Holding again: a stall of the simulator's state while the new worker starts (its
    # imports take seconds of CPU) faults and recovers by itself.
    status = c.wait_for(lambda: s if (s := _status(c))["mode"] == "holding" else None, 10.0)
    assert status["restarts"]["perception"] >= 1
    _never_opened(c, n_st)
    release(c, "f-perc-release")


def test_killing_the_planning_process_restarts_it_and_the_next_grasp_works(daemon) -> None:
    c = daemon.client
    pid = _status(c)["processes"]["planner"]
    n = len(c.events)
    os.kill(pid, signal.SIGKILL)
    assert _event(c, n, lambda e: e["event"] == "worker_lost")["worker"] == "planner"
    _event(c, n, lambda e: e["event"] == "restarted" and e["worker"] == "planner")
    grasp_and_hold(c, "f-plan")  # waits for the new planner to be warm
    assert _status(c)["processes"]["planner"] != pid
    release(c, "f-plan-release")


def test_a_dead_pool_worker_costs_nothing_the_grasp_can_see(daemon) -> None:
    c = daemon.client
    pool = _status(c)["processes"]["planner_pool"]
    os.kill(pool[0], signal.SIGKILL)
    events = grasp_and_hold(c, "f-pool")
    assert any(e["event"] == "plan" for e in events)
    assert pool[0] not in _status(c)["processes"]["planner_pool"]  # replaced
    release(c, "f-pool-release")


def test_a_hung_planner_is_late_replaced_and_the_grasp_still_holds(daemon) -> None:
    c = daemon.client
    pid = _status(c)["processes"]["planner"]
    os.kill(pid, signal.SIGSTOP)  # frozen: alive, silent
    try:
        n = len(c.events)
        events = grasp_and_hold(c, "f-hung")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    lost = [e for e in c.events[n:] if e["event"] == "worker_lost"]
    assert lost and lost[0]["worker"] == "planner" and "late" in lost[0]["detail"]
    # The watchdog replans at once on a fresh scene ("planning"), or, when the latest scene was
    # planned on already or went stale (perception stalled on a loaded machine), on the next
    # one ("replanning on the next scene"). Either way the reason is the late plan.
    replans = ("planning", "replanning on the next scene")
    assert any(e["event"] in replans and e["why"] == "the plan is late" for e in events), [
        (e["event"], e.get("why")) for e in events
    ]
    release(c, "f-hung-release")


def test_a_simulator_stalled_in_mid_approach_recovers_and_the_grasp_holds(daemon) -> None:
    """A stall longer than `stale_state_ms` while the hand pre-shapes (a CI machine's stall
    did this): a fault that clears itself when the same hand is back, then a new plan from
    where the hand stopped, and the grasp holds. The command that ran on unseen during the
    stall is not chased: no tracking error."""
    c = daemon.client
    sim = _status(c)["processes"]["simulator"]
    n = len(c.events)
    assert c.grasp(id="f-stall")["ok"]
    _event(c, n, lambda e: e.get("id") == "f-stall" and e["event"] == "first_command")
    os.kill(sim, signal.SIGSTOP)
    try:
        time.sleep(2 * SETTINGS.control.stale_state_ms / 1e3)
    finally:
        os.kill(sim, signal.SIGCONT)
    end = _event(c, n, lambda e: e.get("id") == "f-stall" and e["event"] in ("holding", "gave_up"))
    seen = "; ".join(
        f"{e['event']} {e.get('detail') or e.get('reason') or e.get('why') or ''}"
        for e in c.events[n:]
    )
    assert end["event"] == "holding", seen
    faults = [e["detail"] for e in c.events[n:] if e["event"] == "fault"]
    assert faults and all(f.startswith("stale_state") for f in faults), seen
    assert any(e["event"] == "recovered" for e in c.events[n:]), seen
    release(c, "f-stall-release")


def test_a_simulator_stalled_in_mid_closing_closes_on_without_a_new_plan(daemon) -> None:
    """The same stall while the fingers close: the closing goes on once the state is back.
    A replan there perceived an object the fingers hid (its primitive gone) and started
    again from a half-closed hand; nothing is planned again, and the grasp holds."""
    c = daemon.client
    sim = _status(c)["processes"]["simulator"]
    n = len(c.events)
    assert c.grasp(id="f-stall-close")["ok"]
    closing = _event(c, n, lambda e: e.get("id") == "f-stall-close" and e["event"] == "closing")
    os.kill(sim, signal.SIGSTOP)
    try:
        time.sleep(2 * SETTINGS.control.stale_state_ms / 1e3)
    finally:
        os.kill(sim, signal.SIGCONT)
    end = _event(
        c, n, lambda e: e.get("id") == "f-stall-close" and e["event"] in ("holding", "gave_up")
    )
    after = c.events[c.events.index(closing) + 1 :]
    seen = "; ".join(f"{e['event']} {e.get('detail') or e.get('why') or ''}" for e in after)
    assert end["event"] == "holding", seen
    faults = [e for e in after if e["event"] == "fault"]
    assert faults, seen
    if faults[0]["was"] != "closing":  # this machine delivered the event after the closing
        release(c, "f-stall-close-release")
        pytest.skip(f"the stall came {faults[0]['was']}, not during the closing: {seen}")
    assert any(e["event"] == "recovered" for e in after), seen
    assert not any(e["event"].startswith(("planning", "replanning")) for e in after), seen
    release(c, "f-stall-close-release")


def test_killing_the_simulator_is_a_fault_that_holds_and_waits_for_stop(daemon) -> None:
    c = daemon.client
    grasp_and_hold(c, "f-sim")
    _settled(c)
    sim = _status(c)["processes"]["simulator"]
    n_ev, n_st = len(c.events), len(c.states)
    os.kill(sim, signal.SIGKILL)
    fault = _event(c, n_ev, lambda e: e["event"] == "fault")
    assert fault["was"] == "holding"
    _event(c, n_ev, lambda e: e["event"] == "restarted" and e["worker"] == "simulator")
    back = _event(c, n_ev, lambda e: e["event"] == "control" and e["kind"] == "state_back")
    assert back["detail"].startswith("rebased")  # the new world's hand is not where it was
    time.sleep(0.5)  # the states published up to then have arrived
    # Until the new simulator's hand appeared, the daemon kept commanding the grip. The cut is
    # 200 ms before the event's stamp: the loop rebases on its own thread and the event is
    # stamped when asyncio takes it up, so a state published in between (a make test run
    # caught one) already carries the new hand's targets under an earlier stamp.
    cut_ns = back["stamp_ns"] - 200_000_000
    upto = next(k for k, s in enumerate(c.states[n_st:], start=n_st) if s["stamp_ns"] >= cut_ns)
    t = _targets_since(c, n_st)[: upto - n_st]
    # The grip was still pressing in when the simulator died: the hold brakes that motion
    # (returning to where the fault found it, never more open) and then keeps the targets.
    assert len(t) > 20 and np.all(t.min(axis=0) >= t[0] - 1e-3), t.min(axis=0) - t[0]
    assert np.all(np.abs(t[len(t) // 2 :] - t[-1]) < 1e-3)
    # The new simulator's hand is held where it is (open: a new world), never driven to the
    # old grip; the daemon stays in its fault until the person says stop.
    time.sleep(1.0)
    state = c.latest_state()
    assert state["mode"] == "fault"
    gap = max(abs(state["targets_rad"][j] - state["positions_rad"][j]) for j in ACTUATED_JOINTS)
    assert gap < 0.05, state
    assert c.command("grasp", id="f-sim-2")["error"]["code"] == "wrong_state"
    assert c.command("stop", id="f-sim-stop")["mode"] == "idle"
    grasp_and_hold(c, "f-sim-3")  # recovered: the new world's cylinder
    release(c, "f-sim-release")


def test_sigterm_stops_the_daemon_and_every_child(daemon) -> None:
    pids = [p for p in daemon.pids() if p != daemon.proc.pid]
    status = _status(daemon.client)
    pids = [status["processes"][k] for k in ("perception", "planner", "simulator")] + status[
        "processes"
    ]["planner_pool"]
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(timeout=120) == 0
    deadline = time.monotonic() + 30
    alive = pids
    while alive and time.monotonic() < deadline:
        alive = [p for p in pids if _running(p)]
        time.sleep(0.2)
    assert not alive, alive


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
