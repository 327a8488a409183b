"""RRT* on box worlds whose optimal paths are known by hand.

The planner is given exact segment-vs-box checks; every returned path is then re-checked here
independently, by dense sampling of each edge against a point-in-box test, and against the
problem's own edge check. Iteration counts are bounded by `max_iterations` or by a fake clock
that advances one tick per call, so no test depends on the machine's speed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings
from planning.rrt_star import (
    Reason,
    RRTStarProblem,
    RRTStarResult,
    interpolating_edges_valid,
    path_cost,
    plan,
)

Box = tuple[tuple[float, ...], tuple[float, ...]]

BASE = load_settings().planning.rrt
# The unit-square worlds need longer steps and bigger trees than a fingertip's 1 cm and 400.
UNIT = dataclasses.replace(BASE, step_m=0.1, max_nodes=5000, goal_bias=0.05)
NO_LIMIT_S = 1e9  # with max_iterations as the bound, the time budget must not interfere

# 2-D wall across the unit square at x in [0.45, 0.55], with a gap at y in (0.6, 0.7).
WALL: list[Box] = [((0.45, 0.0), (0.55, 0.6)), ((0.45, 0.7), (0.55, 1.0))]
WALL_START, WALL_GOAL = (0.1, 0.1), (0.9, 0.1)
# Taut string: start -> gap corner (0.45, 0.6) -> corner (0.55, 0.6) -> goal.
WALL_OPTIMUM = 2 * math.hypot(0.35, 0.5) + 0.1

# 3-D: a flat box between start and goal; the shortest way is over (or under) its 4 cm top,
# start -> (-0.02, 0, 0.01) -> (0.02, 0, 0.01) -> goal.
SLAB: list[Box] = [((-0.02, -0.03, -0.01), (0.02, 0.03, 0.01))]
SLAB_START, SLAB_GOAL = (-0.05, 0.0, 0.0), (0.05, 0.0, 0.0)
SLAB_LOWER, SLAB_UPPER = (-0.06, -0.05, -0.04), (0.06, 0.05, 0.04)
SLAB_OPTIMUM = 2 * math.hypot(0.03, 0.01) + 0.04

# A square ring around the goal: nothing gets in.
RING: list[Box] = [
    ((0.6, 0.6), (0.9, 0.65)),
    ((0.6, 0.85), (0.9, 0.9)),
    ((0.6, 0.6), (0.65, 0.9)),
    ((0.85, 0.6), (0.9, 0.9)),
]


class FakeClock:
    """Advances `tick_s` per call: the planner reads it once per iteration."""

    def __init__(self, tick_s: float = 1e-3) -> None:
        self.tick_s = tick_s
        self.calls = 0

    def __call__(self) -> float:
        self.calls += 1
        return self.calls * self.tick_s


def box_checks(boxes: list[Box]):
    """Exact batch checks against closed boxes: point-in-box and the slab segment test."""
    if not boxes:
        return (lambda x: np.ones(len(x), bool)), (lambda a, b: np.ones(len(a), bool))
    lo = np.array([b[0] for b in boxes], dtype=float)
    hi = np.array([b[1] for b in boxes], dtype=float)

    def state_valid(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)[:, None, :]
        return ~np.all((x >= lo) & (x <= hi), axis=2).any(axis=1)

    def edges_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.atleast_2d(a)[:, None, :]
        d = np.atleast_2d(b)[:, None, :] - a
        # A tiny d overflows to +-inf: the slab is then as far as "never", which is right.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t1, t2 = (lo - a) / d, (hi - a) / d
        flat = d == 0.0  # parallel to a slab: inside it for all t or for none
        inside = (a >= lo) & (a <= hi)
        t_in = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        t_out = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        enter = np.maximum(t_in.max(axis=2), 0.0)
        leave = np.minimum(t_out.min(axis=2), 1.0)
        return ~(enter <= leave).any(axis=1)

    return state_valid, edges_valid


def make_problem(
    boxes: list[Box], start, goal, lower, upper, *, single_edges: bool = False, **kw
) -> RRTStarProblem:
    sv, ev = box_checks(boxes)
    if single_edges:
        kw["edge_valid"] = lambda a, b: bool(ev(a[None], b[None])[0])
    else:
        kw["edges_valid"] = ev
    return RRTStarProblem(start=start, goal=goal, lower=lower, upper=upper, state_valid=sv, **kw)


def wall_problem(start=WALL_START, goal=WALL_GOAL, **kw) -> RRTStarProblem:
    return make_problem(WALL, start, goal, (0.0, 0.0), (1.0, 1.0), **kw)


def slab_problem(**kw) -> RRTStarProblem:
    return make_problem(SLAB, SLAB_START, SLAB_GOAL, SLAB_LOWER, SLAB_UPPER, **kw)


def in_any_box(points: np.ndarray, boxes: list[Box]) -> np.ndarray:
    """Point-in-closed-box, written apart from `box_checks` so the check is independent."""
    hit = np.zeros(len(points), dtype=bool)
    for lo, hi in boxes:
        hit |= np.all((points >= np.array(lo)) & (points <= np.array(hi)), axis=1)
    return hit


def assert_valid_path(
    result: RRTStarResult, problem: RRTStarProblem, boxes: list[Box], resolution: float = 2e-4
) -> None:
    """States free and in bounds, every edge free by dense sampling and by the problem's check,
    starting at the start, ending in the goal, and the reported cost is the path's length."""
    path = result.path
    assert result.solved and path is not None
    assert path.ndim == 2 and path.shape[1] == problem.dim
    np.testing.assert_array_equal(path[0], problem.start)
    if problem.goal is not None:
        assert problem.distance(path[-1], problem.goal) <= problem.goal_tolerance + 1e-12
    eps = 1e-12
    assert np.all(path >= problem.lower - eps) and np.all(path <= problem.upper + eps)
    assert not in_any_box(path, boxes).any()
    for a, b in itertools.pairwise(path):
        k = max(2, math.ceil(np.linalg.norm(b - a) / resolution) + 1)
        dense = a + np.linspace(0.0, 1.0, k)[:, None] * (b - a)
        assert not in_any_box(dense, boxes).any(), f"edge {a} -> {b} crosses an obstacle"
    if problem.edges_valid is not None:
        assert problem.edges_valid(path[:-1], path[1:]).all()
    else:
        assert all(problem.edge_valid(a, b) for a, b in itertools.pairwise(path))
    assert result.cost == pytest.approx(path_cost(path, problem.metric_weights), rel=1e-12)
    assert result.cost <= result.tree_cost * (1 + 1e-12)


def assert_consistent_tree(result: RRTStarResult, problem: RRTStarProblem) -> None:
    """Root at the start, each cost-to-come = parent's + edge length, no cycles."""
    t = result.tree
    assert len(t.nodes) == len(t.parents) == len(t.costs) == result.nodes
    assert t.parents[0] == -1 and t.costs[0] == 0.0
    np.testing.assert_array_equal(t.nodes[0], problem.start)
    child = np.arange(1, len(t.nodes))
    par = t.parents[1:]
    assert np.all((par >= 0) & (par < len(t.nodes)))
    expected = t.costs[par] + problem.distance(t.nodes[child], t.nodes[par])
    np.testing.assert_allclose(t.costs[1:], expected, rtol=1e-9, atol=1e-12)
    # Costs strictly grow down the tree (no zero-length edges), so there is no cycle either.
    assert np.all(t.costs[1:] > t.costs[par])


def run(problem: RRTStarProblem, iterations: int, s=UNIT, **kw) -> RRTStarResult:
    return plan(problem, s, budget_s=NO_LIMIT_S, max_iterations=iterations, **kw)


# --- optimality ----------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
def test_free_space_cost_reaches_straight_line_and_never_rises(dim: int) -> None:
    start, goal = np.full(dim, 0.1), np.full(dim, 0.9)
    start[0] = 0.5  # off the diagonal, so the straight line is not along a sampling symmetry
    problem = make_problem([], start, goal, np.zeros(dim), np.ones(dim))
    optimum = float(np.linalg.norm(goal - start))
    tree_costs = []
    for it in (200, 800, 3200):
        r = run(problem, it, shortcut=False)
        assert_valid_path(r, problem, [])
        assert_consistent_tree(r, problem)
        assert r.cost == r.tree_cost  # no shortcut: the path is the tree's
        assert r.cost >= optimum * (1 - 1e-12)
        tree_costs.append(r.cost)
    assert tree_costs == sorted(tree_costs, reverse=True)
    assert tree_costs[-1] <= 1.05 * optimum
    smoothed = run(problem, 200)
    assert smoothed.cost == pytest.approx(optimum, rel=1e-9)  # one free straight segment


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wall_gap_cost_falls_toward_the_hand_computed_optimum(seed: int) -> None:
    problem = wall_problem()
    s = dataclasses.replace(UNIT, seed=seed)
    results = [run(problem, it, s) for it in (200, 800, 3200)]
    for r in results:
        assert_valid_path(r, problem, WALL)
        assert_consistent_tree(r, problem)
        # No valid path beats the taut string: anything shorter went through the wall.
        assert r.cost >= WALL_OPTIMUM * (1 - 1e-9)
    tree_costs = [r.tree_cost for r in results]
    assert tree_costs == sorted(tree_costs, reverse=True)
    assert results[-1].tree_cost <= 1.10 * WALL_OPTIMUM
    assert results[-1].cost <= 1.10 * WALL_OPTIMUM


def test_3d_box_obstacle() -> None:
    problem = slab_problem()
    s = dataclasses.replace(BASE, max_nodes=3000)  # the fingertip step, 1 cm
    r = run(problem, 3000, s)
    assert_valid_path(r, problem, SLAB)
    assert_consistent_tree(r, problem)
    assert SLAB_OPTIMUM * (1 - 1e-9) <= r.cost <= 1.10 * SLAB_OPTIMUM
    # The straight line is blocked, so a valid path must leave the box's z band.
    assert np.abs(r.path[:, 2]).max() > 0.01


def test_one_and_seven_dimensions() -> None:
    """A 1-DoF finger's joint (radians) and a 7-D space: the same planner, unchanged."""
    joint = RRTStarProblem(
        start=[0.1],
        goal=[1.2],
        lower=[0.0],
        upper=[1.3607],
        state_valid=lambda q: np.ones(len(q), bool),
        edges_valid=lambda a, b: np.ones(len(a), bool),
    )
    r = run(joint, 300, BASE)
    assert r.solved and r.cost == pytest.approx(1.1)
    assert np.all(np.diff(r.path[:, 0]) > 0)
    seven = make_problem([((0.4,) * 7, (0.6,) * 7)], [0.1] * 7, [0.9] * 7, [0] * 7, [1] * 7)
    r7 = run(seven, 1500)
    assert_valid_path(r7, seven, [((0.4,) * 7, (0.6,) * 7)])


# --- failure modes -------------------------------------------------------------------------


def test_enclosed_goal_fails_with_reason_within_the_fake_budget() -> None:
    problem = make_problem(RING, (0.1, 0.1), (0.75, 0.75), (0.0, 0.0), (1.0, 1.0))
    clock = FakeClock(tick_s=1e-3)
    r = plan(problem, UNIT, budget_s=2.0, clock=clock)
    assert not r.solved and r.path is None and r.cost == math.inf
    assert r.reason is Reason.BUDGET and r.time_to_first_solution_s is None
    assert 0 < r.iterations <= 2000 and clock.calls <= 2002
    # The tree explored outside the ring and never entered it.
    assert r.nodes > 100
    inner = np.all((r.tree.nodes > 0.65) & (r.tree.nodes < 0.85), axis=1)
    assert not inner.any()


def test_max_nodes_stops_the_search() -> None:
    s = dataclasses.replace(UNIT, max_nodes=50)
    r = plan(wall_problem(), s, budget_s=NO_LIMIT_S, clock=FakeClock())
    assert r.reason is Reason.MAX_NODES and r.nodes == 50


@pytest.mark.parametrize(
    ("start", "goal", "reason"),
    [
        ((0.5, 0.3), WALL_GOAL, Reason.START_INVALID),
        ((1.5, 0.3), WALL_GOAL, Reason.START_OUT_OF_BOUNDS),
        (WALL_START, (0.5, 0.3), Reason.GOAL_INVALID),
        (WALL_START, (0.9, -0.1), Reason.GOAL_OUT_OF_BOUNDS),
    ],
)
def test_invalid_start_or_goal_is_a_reason_not_an_exception(start, goal, reason) -> None:
    r = plan(wall_problem(start, goal), UNIT, budget_s=1.0, clock=FakeClock())
    assert not r.solved and r.path is None and r.reason is reason
    assert r.iterations == 0


def test_start_in_goal_is_solved_at_once() -> None:
    r = plan(wall_problem(goal=(0.1, 0.105), goal_tolerance=0.01), UNIT, budget_s=1.0)
    assert r.solved and r.reason is Reason.START_IN_GOAL and r.cost == 0.0
    assert r.path.shape == (1, 2)


@pytest.mark.parametrize(
    "change",
    [
        {"start": (math.nan, 0.1)},
        {"goal": (0.9, math.nan)},
        {"lower": (0.0, math.nan)},
        {"upper": (math.inf, 1.0)},
        {"goal_tolerance": math.nan},
        {"metric_weights": (1.0, math.nan)},
        {"lower": (0.0, 2.0)},  # lower above upper
        {"goal": (0.9, 0.1, 0.0)},  # wrong dimension
        {"goal": None},  # no goal at all
        {"edges_valid": None},  # no edge check at all
    ],
)
def test_bad_problem_raises_value_error(change: dict) -> None:
    sv, ev = box_checks(WALL)
    kw = dict(
        start=WALL_START, goal=WALL_GOAL, lower=(0, 0), upper=(1, 1), state_valid=sv, edges_valid=ev
    )
    kw.update(change)
    with pytest.raises(ValueError):
        RRTStarProblem(**kw)


@pytest.mark.parametrize("budget", [math.nan, -1.0, math.inf])
def test_bad_budget_raises_value_error(budget: float) -> None:
    with pytest.raises(ValueError):
        plan(wall_problem(), UNIT, budget_s=budget)


@pytest.mark.parametrize(
    "change", [{"goal_bias": math.nan}, {"step_m": 0.0}, {"step_m": math.inf}, {"rewire_k": 0}]
)
def test_bad_hand_built_settings_raise_value_error(change: dict) -> None:
    with pytest.raises(ValueError):
        plan(wall_problem(), dataclasses.replace(UNIT, **change), budget_s=1.0)


def test_callbacks_only_see_states_inside_the_bounds() -> None:
    """The geometry behind the callbacks (a BVH, FCL) may assume the workspace box."""
    sv, ev = box_checks(WALL)
    asked: list[np.ndarray] = []

    def recording_sv(x: np.ndarray) -> np.ndarray:
        asked.append(np.array(x))
        return sv(x)

    def recording_ev(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        asked.extend([np.array(a), np.array(b)])
        return ev(a, b)

    problem = RRTStarProblem(
        start=(0.0, 0.0),  # on the corner of the box, where rounding could step outside
        goal=(1.0, 0.0),
        lower=(0, 0),
        upper=(1, 1),
        state_valid=recording_sv,
        edges_valid=recording_ev,
    )
    r = run(problem, 1500)
    assert r.solved
    states = np.concatenate(asked)
    assert np.all(states >= 0.0) and np.all(states <= 1.0)


# --- determinism and forms -----------------------------------------------------------------


def test_deterministic_for_a_seed() -> None:
    problem = wall_problem()
    a, b = run(problem, 1000), run(problem, 1000)
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.tree.nodes, b.tree.nodes)
    np.testing.assert_array_equal(a.tree.parents, b.tree.parents)
    assert a.cost == b.cost
    c = run(problem, 1000, dataclasses.replace(UNIT, seed=UNIT.seed + 1))
    assert not np.array_equal(c.tree.nodes[1:50], a.tree.nodes[1:50])
    # An explicit generator overrides the seed and is just as repeatable.
    d = run(problem, 1000, rng=np.random.default_rng(UNIT.seed))
    np.testing.assert_array_equal(d.tree.nodes, a.tree.nodes)


def test_fake_clock_bounds_iterations_and_times_the_first_solution() -> None:
    clock = FakeClock(tick_s=1e-3)
    r = plan(wall_problem(), UNIT, budget_s=0.5, clock=clock)
    assert r.reason is Reason.BUDGET and r.solved
    assert r.iterations <= 500
    assert 0.0 < r.time_to_first_solution_s <= 0.5


def test_single_edge_form_plans_the_same_tree_as_the_batch_form() -> None:
    batch = run(wall_problem(), 800)
    single_problem = wall_problem(single_edges=True)
    single = run(single_problem, 800)
    assert_valid_path(single, single_problem, WALL)
    np.testing.assert_array_equal(single.tree.nodes, batch.tree.nodes)
    np.testing.assert_array_equal(single.tree.parents, batch.tree.parents)
    np.testing.assert_array_equal(single.path, batch.path)


def test_goal_region_without_a_goal_point() -> None:
    sv, ev = box_checks(WALL)
    problem = RRTStarProblem(
        start=WALL_START,
        goal_region=lambda x: x[:, 0] >= 0.85,
        lower=(0, 0),
        upper=(1, 1),
        state_valid=sv,
        edges_valid=ev,
    )
    r = run(problem, 1500)
    assert_valid_path(r, problem, WALL)
    assert r.path[-1, 0] >= 0.85


def test_metric_weights_scale_the_cost() -> None:
    w = np.array([4.0, 1.0])  # x counts twice as far
    problem = make_problem([], (0.1, 0.1), (0.5, 0.9), (0, 0), (1, 1), metric_weights=w)
    r = run(problem, 400)
    assert_valid_path(r, problem, [])
    assert r.cost == pytest.approx(math.hypot(2 * 0.4, 0.8), rel=1e-9)


def test_interpolating_edge_check_agrees_with_the_exact_one() -> None:
    sv, ev = box_checks(WALL)
    sampled = interpolating_edges_valid(sv, resolution=1e-3)
    rng = np.random.default_rng(7)
    a, b = rng.random((500, 2)), rng.random((500, 2))
    np.testing.assert_array_equal(sampled(a, b), ev(a, b))
    problem = RRTStarProblem(
        start=WALL_START,
        goal=WALL_GOAL,
        lower=(0, 0),
        upper=(1, 1),
        state_valid=sv,
        edges_valid=sampled,
    )
    assert_valid_path(run(problem, 800), problem, WALL)


# --- properties over random queries --------------------------------------------------------

COORD = st.floats(0.0, 1.0, allow_nan=False)
FREE_POINT = st.tuples(COORD, COORD).filter(lambda p: not in_any_box(np.array([p]), WALL)[0])


@settings(max_examples=25, deadline=None)
@given(FREE_POINT, FREE_POINT, st.integers(0, 2**16))
def test_random_queries_in_the_wall_world(start, goal, seed: int) -> None:
    problem = wall_problem(start, goal)
    s = dataclasses.replace(UNIT, seed=seed)
    r = run(problem, 1500, s)
    assert r.solved, r.reason
    assert_valid_path(r, problem, WALL)
    assert_consistent_tree(r, problem)
    assert r.cost >= problem.distance(problem.start, problem.goal) * (1 - 1e-12)


def test_improve_s_ends_the_search_after_the_first_solution() -> None:
    clock = FakeClock(tick_s=1e-3)
    r = plan(wall_problem(), UNIT, budget_s=5.0, clock=clock, improve_s=0.05)
    assert r.solved and r.reason == Reason.IMPROVED
    assert r.time_to_first_solution_s is not None
    # One clock reading per iteration: the search ran 50 ms of fake time past the first path.
    after = r.iterations * 1e-3 - r.time_to_first_solution_s
    assert 0.05 - 2e-3 <= after <= 0.05 + 2e-3
    assert r.iterations < 5000  # well before the 5 s budget
    with pytest.raises(ValueError, match="improve_s"):
        plan(wall_problem(), UNIT, budget_s=1.0, clock=FakeClock(), improve_s=-1.0)
