"""`graspd bench rrt`: planning/rrt_star.py on two box worlds at fingertip scale, with the
shipped `[planning.rrt]` settings, at fixed time budgets on the real clock.

- "fingertip3d": an index fingertip in the hand frame (+x out of the palm, +z along the
  fingers) curling from its open pose over the top of an object, a box standing in front of
  the palm, to a contact point behind it. The shortest path runs over the box's far top edge.
- "wall2d": a 10 cm square with a 1 cm wall and a 1 cm gap; the shortest path runs through
  both corners of the gap.

Both optima are computed by hand (`OPTIMUM_M`). The planner gets exact segment-vs-box checks,
so the timings are the planner's own, not a collision checker's.

Rows, per world: "first solution" (time to the first path, over the runs at the largest
budget that solved; its n says how many did); per budget: "plan call" (wall time of `plan`,
shortcut included, so an overrun of the budget shows) and "length" (the returned path's
length, entered as if metres were seconds: the table's ms column reads mm, its us column um).
`excess` turns the length rows into median length / optimum. Nothing is printed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np

from config import load_settings
from planning.rrt_star import RRTStarProblem, RRTStarResult, plan
from service.bench.stats import Summary, summarize, time_calls

Box = tuple[tuple[float, ...], tuple[float, ...]]

# Fingertip world, metres in the hand frame: the tip starts straight out (fingers open) and
# ends 1 cm beyond the object's far face, 4 cm below its top; the object spans the whole y
# range of the workspace, so the tip must go over it, not round it.
FINGER_LOWER = (-0.01, -0.05, 0.08)
FINGER_UPPER = (0.11, 0.0, 0.24)
FINGER_START = (0.0, -0.027, 0.215)
FINGER_GOAL = (0.09, -0.027, 0.16)
FINGER_OBJECT: list[Box] = [((0.03, -0.06, 0.0), (0.08, 0.02, 0.20))]

# Wall world: x in [0.045, 0.055] blocked except y in (0.06, 0.07).
WALL_LOWER, WALL_UPPER = (0.0, 0.0), (0.1, 0.1)
WALL_START, WALL_GOAL = (0.01, 0.01), (0.09, 0.01)
WALL: list[Box] = [((0.045, 0.0), (0.055, 0.06)), ((0.045, 0.07), (0.055, 0.1))]

LENGTH = "length (1s=1m)"

OPTIMUM_M = {
    # Start sees the far top edge (0.08, z 0.20) over the near one; then straight down to goal.
    "fingertip3d": math.hypot(0.08, 0.015) + math.hypot(0.01, 0.04),
    # start -> (0.045, 0.06) -> (0.055, 0.06) -> goal.
    "wall2d": 2 * math.hypot(0.035, 0.05) + 0.01,
}


def box_checks(boxes: Sequence[Box]):
    """Exact batch checks against closed boxes: point-in-box, and segment-vs-box by the slab
    method (a segment is free if, for every box, its parameter intervals inside the slabs of
    each axis do not overlap within [0, 1])."""
    lo = np.array([b[0] for b in boxes], dtype=float)
    hi = np.array([b[1] for b in boxes], dtype=float)

    def state_valid(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)[:, None, :]
        return ~np.all((x >= lo) & (x <= hi), axis=2).any(axis=1)

    def edges_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.atleast_2d(a)[:, None, :]
        d = np.atleast_2d(b)[:, None, :] - a
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - a) / d, (hi - a) / d
        flat = d == 0.0  # parallel to a slab: inside it for all t or for none
        inside = (a >= lo) & (a <= hi)
        t_in = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        t_out = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        enter = np.maximum(t_in.max(axis=2), 0.0)
        leave = np.minimum(t_out.min(axis=2), 1.0)
        return ~(enter <= leave).any(axis=1)

    return state_valid, edges_valid


def problems() -> dict[str, RRTStarProblem]:
    """The two benchmark worlds by name."""
    out = {}
    for name, boxes, start, goal, lower, upper in (
        ("fingertip3d", FINGER_OBJECT, FINGER_START, FINGER_GOAL, FINGER_LOWER, FINGER_UPPER),
        ("wall2d", WALL, WALL_START, WALL_GOAL, WALL_LOWER, WALL_UPPER),
    ):
        sv, ev = box_checks(boxes)
        out[name] = RRTStarProblem(
            start=start, goal=goal, lower=lower, upper=upper, state_valid=sv, edges_valid=ev
        )
    return out


def run(
    seed: int = 0,
    *,
    runs: int = 20,
    budgets_ms: Sequence[float] | None = None,
    warmup: int = 2,
) -> list[Summary]:
    """Rows as the module docstring says. `budgets_ms` defaults to 5 ms, 20 ms and the
    configured per-finger budget; each run plans with its own seed drawn from `seed`."""
    settings = load_settings()
    rrt = settings.planning.rrt
    if budgets_ms is None:
        budgets_ms = (5.0, 20.0, settings.budgets.finger_plan_ms)
    budgets_ms = sorted(budgets_ms)
    seeds = np.random.default_rng(seed).integers(0, 2**31, size=runs + warmup)
    rows: list[Summary] = []
    for name, problem in problems().items():
        world_rows: list[Summary] = []
        first: list[float] = []
        for budget_ms in budgets_ms:
            results: list[RRTStarResult] = []
            seed_iter = itertools.cycle(int(s) for s in seeds)

            def one(
                budget_s: float = budget_ms * 1e-3, p=problem, it=seed_iter, out=results
            ) -> None:
                s = dataclasses.replace(rrt, seed=next(it))
                out.append(plan(p, s, budget_s=budget_s))

            times = time_calls(one, runs, warmup)
            del results[:warmup]
            tag = f"rrt {name} {budget_ms:g}ms"
            world_rows.append(summarize(f"{tag}: plan call", times))
            lengths = [r.cost for r in results if r.solved]
            if lengths:
                world_rows.append(summarize(f"{tag}: {LENGTH}", lengths))
            # The first solution does not depend on the budget once the budget allows it, so
            # it is taken from the runs with the most time.
            first = [r.time_to_first_solution_s for r in results if r.solved]
        if first:
            rows.append(summarize(f"rrt {name}: first solution", first))
        rows += world_rows
    return rows


def excess(rows: Sequence[Summary]) -> dict[str, float]:
    """Median path length over the hand-computed optimum for each "<world> <budget>" row
    (1.0 is optimal)."""
    out: dict[str, float] = {}
    for r in rows:
        if not r.name.endswith(f": {LENGTH}"):
            continue
        case = r.name[len("rrt ") : -len(f": {LENGTH}")]
        world = case.split(" ")[0]
        # summarize scaled the metres by 1e6, as it does seconds to microseconds.
        out[case] = r.median_us * 1e-6 / OPTIMUM_M[world]
    return out
