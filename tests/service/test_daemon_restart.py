"""SIGTERM while holding, and a restart while holding, with the simulator outliving the daemon
(`graspd sim run` started on its own, `graspd run --sim external`), as real hardware would:
by the simulator's ground truth the lifted cylinder stays in the hand while no daemon runs,
the daemon exits cleanly with no child left, and the new daemon reads the hand first, finds it
gripping and keeps holding; it never opens the hand until told to."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np

from service.daemon.client import DaemonClient, free_endpoint, start_daemon, stop_daemon, wait_ready
from service.sim_process import spawn_simulator, stop_process
from tests.service.conftest import START_S, grasp_and_hold, log_tail, release


def _object_in_hand(status: dict) -> np.ndarray:
    return np.asarray(status["objects"][0]["hand_T_obj"])[:3, 3]


def _object_height(client: DaemonClient, status: dict) -> float:
    return float((client.wrist_pose() @ np.asarray(status["objects"][0]["hand_T_obj"]))[2, 3])


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_sigterm_and_restart_while_holding_keep_the_grip(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    sim_log = (tmp_path / "sim.log").open("w")
    sim = spawn_simulator(endpoint, ("cylinder",), "front", subprocess.DEVNULL, sim_log)
    logs = [tmp_path / "daemon1.log", tmp_path / "daemon2.log"]
    daemon = client = None
    try:
        with logs[0].open("w") as log:
            daemon = start_daemon(endpoint, "external", stderr=log)
            client = DaemonClient(endpoint, timeout_s=START_S)
            status = wait_ready(client, daemon, START_S)
            start = client.wrist_pose()
            grasp_and_hold(client, "r-grasp")
            lifted = start.copy()
            lifted[2, 3] += 0.10
            client.move_wrist_to(lifted)
            before = client.next_sim_status()
            status = client.command("status")
            children = [status["processes"][k] for k in ("perception", "planner")]
            children += status["processes"]["planner_pool"]
            assert status["processes"]["simulator"] is None  # not the daemon's child here
            client.close()
            client = None
            assert stop_daemon(daemon, 120) == 0  # SIGTERM: a clean exit
        deadline = time.monotonic() + 30
        while not all(_gone(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert all(_gone(p) for p in children), [p for p in children if not _gone(p)]
        time.sleep(3.0)  # no daemon: the simulated hand holds its last targets
        with logs[1].open("w") as log:
            daemon = start_daemon(endpoint, "external", stderr=log)
            client = DaemonClient(endpoint, timeout_s=START_S)
            status = wait_ready(client, daemon, START_S)
            # It read the hand first, found it gripping, and holds on (pressing where each
            # finger is measured, not where the old daemon had it).
            assert status["mode"] == "holding" and status["grip"]["thumb"] == "holding"
            time.sleep(2.0)
            after = client.next_sim_status()
            # By the simulator's truth: still lifted, still in the same place in the hand.
            assert _object_height(client, after) > _object_height(client, before) - 0.01
            assert np.linalg.norm(_object_in_hand(after) - _object_in_hand(before)) < 0.02
            state = client.latest_state()
            touching = [f for f, c in state["contacts"].items() if c >= 0.3]
            assert "thumb" in touching and len(touching) >= 3
            client.move_wrist_to(start)
            release(client, "r-release", reset=False)
    except Exception:
        for path in logs:
            print(path.name, log_tail(path))
        raise
    finally:
        if client is not None:
            client.close()
        if daemon is not None:
            stop_daemon(daemon)
        stop_process(sim, 60)
        sim_log.close()
