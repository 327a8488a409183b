"""The planning process: owns the grasp planner and its per-finger worker pool.

The planner's own stages (the whole-hand selection, the FCL consistency pass, Ruckig) hold the
GIL for several milliseconds at a time, so they run here and not in the daemon's process,
whose control loop must keep a 1 ms period. The finger jobs run in the pool this process owns
(`planning.pool.WorkerPool`: a dead finger worker, or one hung past `planning.pool_hang_s`, is
killed and replaced, its finger planned by the fallback).

To the daemon, over the pipe:
- ("ready", pid, pool_pids) once the pool is warm;
- ("plan", attempt, result_bytes, info) per request: the pickled `GraspPlan` / `PlanFailure`;
- ("plan_error", attempt, text) when the request itself was unusable;
- ("pids", pid, pool_pids) on request, and whenever the pool replaced a worker between plans.
From the daemon: ("plan", attempt, scene_bytes, q_start, wrist, relaxation, seed),
("settings", GraspdSettings) (rebuild the planner with new live settings), ("pids",),
("stop",). EOF on the pipe also stops it.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import time
import traceback
from multiprocessing.connection import Connection

import numpy as np

from config import GraspdSettings

# Between requests the pool is looked after this often (s).
_IDLE_POLL_S = 0.25


def _planner(settings: GraspdSettings, pool):
    from planning.planner import GraspPlanner
    from service.perceive_cli import hand_model

    return GraspPlanner(
        settings.for_planning(),
        model=hand_model(settings),
        pool=pool,
        leaf_size=settings.perception.bvh_leaf_size,
        point_radius_m=settings.perception.voxel_size_m / 2,
    )


def _pool(settings: GraspdSettings):
    from service.perceive_cli import finger_pool

    if settings.planning.pool_workers < 1:
        return None
    pool = finger_pool(settings, settings.daemon.start_timeout_s)
    pool.warm_up()
    return pool


def _pids(pool) -> list[int]:
    return [] if pool is None else pool.worker_pids()


def planning_main(conn: Connection, settings: GraspdSettings) -> None:
    from planning.grasp_types import PlanRequest

    pool = _pool(settings)
    try:
        planner = _planner(settings, pool)
        pids = _pids(pool)
        conn.send(("ready", os.getpid(), pids))
        while True:
            try:
                # Between plans the pool is looked after too: a worker hung past its grace
                # (or dead) is replaced now, not inside the next plan's budget, and the
                # daemon's status hears of its new pid.
                while not conn.poll(_IDLE_POLL_S):
                    if pool is not None:
                        pool.poll()
                        if _pids(pool) != pids:
                            pids = _pids(pool)
                            conn.send(("pids", os.getpid(), pids))
                message = conn.recv()
            except (EOFError, OSError):
                return  # the daemon is gone
            kind = message[0]
            if kind == "stop":
                return
            if kind == "pids":
                conn.send(("pids", os.getpid(), _pids(pool)))
            elif kind == "settings":
                settings = message[1]
                planner = _planner(settings, pool)
            elif kind == "plan":
                _, attempt, scene_bytes, q_start, wrist, relaxation, seed = message
                t0 = time.perf_counter()
                try:
                    scene = pickle.loads(scene_bytes)
                    request = PlanRequest(wrist=wrist, relaxation=relaxation, seed=seed)
                    result = planner.plan(scene, np.asarray(q_start, dtype=float), request)
                except ValueError as exc:
                    conn.send(("plan_error", attempt, str(exc)))
                    continue
                except Exception as exc:
                    text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                    conn.send(("plan_error", attempt, f"the planner failed: {text}"))
                    continue
                pids = _pids(pool)
                info = {"process_ms": (time.perf_counter() - t0) * 1e3, "pool": pids}
                conn.send(("plan", attempt, pickle.dumps(result, pickle.HIGHEST_PROTOCOL), info))
    finally:
        if pool is not None:
            with contextlib.suppress(Exception):
                pool.close()
