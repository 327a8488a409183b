"""The OMPL side-by-side (`service.bench.ompl_compare`): the metric scaling, the thumb problem
builders and the row bookkeeping without OMPL; with OMPL installed, that its paths are valid
under the problem's own checks and costed with `path_cost`. No wall-clock assertions: OMPL
runs stop after a fixed number of iterations (a counting termination callback)."""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np
import pytest

from config import load_settings
from planning.finger_jobs import THUMB_STEP_RAD
from planning.hand_model import HandModel
from planning.rrt_star import RRTStarProblem, interpolating_edges_valid, path_cost
from service.bench import ompl_compare as oc
from service.bench.rrt_bench import box_checks, problems
from service.eval.truth import hand_penetration

SETTINGS = load_settings()
RRT = SETTINGS.planning.rrt


@pytest.fixture(scope="module")
def model() -> HandModel:
    return HandModel.from_urdf(SETTINGS.hand.urdf, SETTINGS.hand.side)


@pytest.fixture(scope="module")
def thumb(model: HandModel) -> RRTStarProblem:
    probs = oc.thumb_problems(SETTINGS, offsets_m={"centre": (0.0, 0.0, 0.0)}, model=model)
    assert list(probs) == ["thumb-centre-0"]
    return probs["thumb-centre-0"]


def wall(weights: tuple[float, float], resolution: float | None) -> RRTStarProblem:
    """The bench's 2-D wall with a gap, with `weights` (so the scaling is exercised) and its
    exact segment check, or an interpolating one at `resolution`."""
    sv, ev = box_checks([((0.045, 0.0), (0.055, 0.06)), ((0.045, 0.07), (0.055, 0.1))])
    return RRTStarProblem(
        start=(0.01, 0.01),
        goal=(0.09, 0.01),
        lower=(0.0, 0.0),
        upper=(0.1, 0.1),
        state_valid=sv,
        edges_valid=ev if resolution is None else interpolating_edges_valid(sv, resolution),
        metric_weights=weights,
    )


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Every vertex and states along each segment at most `resolution` apart."""
    out = [path[:1]]
    for a, b in itertools.pairwise(path):
        k = max(1, math.ceil(np.linalg.norm(b - a) / resolution))
        out.append(a + (b - a) * np.linspace(0.0, 1.0, k + 1)[1:, None])
    return np.concatenate(out)


# --- without OMPL ----------------------------------------------------------------------------


def test_scaling_preserves_path_cost() -> None:
    rng = np.random.default_rng(3)
    w = rng.uniform(0.1, 10.0, 4)
    problem = RRTStarProblem(
        start=np.zeros(4),
        goal=np.ones(4),
        lower=-np.ones(4),
        upper=2 * np.ones(4),
        state_valid=lambda x: np.ones(len(x), bool),
        edges_valid=lambda a, b: np.ones(len(a), bool),
        metric_weights=w,
    )
    sc = oc.Scaling.of(problem)
    path = rng.uniform(-1.0, 2.0, (12, 4))
    scaled = sc.to_scaled(path)
    assert path_cost(scaled) == pytest.approx(path_cost(path, w), rel=1e-12)
    np.testing.assert_allclose(sc.from_scaled(scaled), path, rtol=1e-14)
    # Distances, and so the steering range and goal tolerance, carry over unchanged.
    a, b = path[0], path[1]
    assert np.linalg.norm(sc.to_scaled(a) - sc.to_scaled(b)) == pytest.approx(
        problem.distance(a, b)
    )


def test_thumb_problem_is_a_real_query(model: HandModel, thumb: RRTStarProblem) -> None:
    """From the thumb closed on the cylinder's near end to the far side's pre-shape: both
    ends free of the cylinder (checked on the analytic surface, not the planner's probes),
    the straight move between them blocked, so RRT* has something to search."""
    chain = model.fingers["thumb"]
    np.testing.assert_array_equal(thumb.lower, chain.lower_rad)
    np.testing.assert_array_equal(thumb.upper, chain.upper_rad)
    np.testing.assert_array_equal(thumb.metric_weights, np.ones(3))
    assert thumb.goal_tolerance == 0.0
    assert thumb.in_bounds(thumb.start) and thumb.in_bounds(thumb.goal)
    centre = np.asarray(SETTINGS.workspace.nominal_grasp_centre_m)
    cyl = {
        "hand_T_obj": [
            [1, 0, 0, centre[0]],
            [0, 0, -1, centre[1]],
            [0, 1, 0, centre[2]],
            [0, 0, 0, 1],
        ],
        "shape": {"kind": "cylinder", "radius": 0.028, "height": 0.12},
    }

    def gap(x: np.ndarray) -> float:
        q = model.neutral()
        q[list(chain.actuated_index)] = x
        return hand_penetration(model, q, np.eye(4), cyl)

    assert gap(thumb.start) > -3e-4 and gap(thumb.goal) == 0.0
    assert thumb.edges_valid is not None
    assert not thumb.edges_valid(thumb.start[None], thumb.goal[None])[0]
    line = thumb.start + np.linspace(0.0, 1.0, 60)[:, None] * (thumb.goal - thumb.start)
    assert min(gap(x) for x in line) < -1e-3  # the straight move really goes through it
    assert oc.thumb_settings(RRT).step_m == max(RRT.step_m, THUMB_STEP_RAD)


def test_the_wrist_problem_needs_a_detour(model: HandModel) -> None:
    problems, rrt = oc.wrist_problems(SETTINGS, model)
    (wrist,) = problems.values()
    assert rrt.step_m == SETTINGS.planning.wrist.step_m
    assert wrist.edge_valid is not None
    assert wrist.state_valid(wrist.start[None])[0] and wrist.state_valid(wrist.goal[None])[0]
    assert not wrist.edge_valid(wrist.start, wrist.goal)


def fake_solver(planner: str, cost: float, tfs: float, fail_seed: int):
    """A planner that solves every seed but `fail_seed`, at a fixed cost and first time."""

    def solve(p: RRTStarProblem, budget: float, seed: int, first: bool) -> oc.Outcome:
        ok = seed != fail_seed
        return oc.Outcome(
            planner,
            seed,
            budget,
            ok,
            tfs * (1 + seed) if ok and (first or planner == oc.OURS) else None,
            cost * 1.1 if ok else math.inf,
            cost if ok else math.inf,
            None,
            None,
            0.0,
            "",
            first and planner != oc.OURS,
        )

    return solve


def test_rows_ratios_and_success() -> None:
    planners = {
        oc.OURS: fake_solver(oc.OURS, 2.0, 0.2, fail_seed=0),
        oc.OMPL: fake_solver(oc.OMPL, 1.0, 0.1, fail_seed=-1),
    }
    outcomes: list[tuple[str, oc.Outcome]] = []
    rows = oc.compare(
        {"wall": problems()["wall2d"]},
        (0.05, 0.02),
        range(4),
        planners=planners,
        outcomes=outcomes,
    )
    by_name = {r.name: r for r in rows}
    assert by_name["wall ours: first solution"].n == 3
    assert by_name["wall ompl: first solution"].n == 4
    assert by_name["wall ours 20ms: cost raw (1s=1)"].n == 3
    assert by_name["wall ompl 50ms: cost simplified (1s=1)"].median_us == pytest.approx(1e6)
    # ours: 0.2 x (2, 3, 4) -> median 0.6; OMPL: 0.1 x (1..4) -> median 0.25.
    assert oc.ratios(rows) == {"wall": pytest.approx(0.6 / 0.25)}
    costs = oc.cost_ratios(rows)
    assert costs["wall 50ms: cost simplified"] == pytest.approx(2.0)
    assert costs["wall 20ms: cost raw"] == pytest.approx(2.0)
    rates = oc.success_rates(outcomes)
    assert rates == {
        "wall ours 20ms": 0.75,
        "wall ours 50ms": 0.75,
        "wall ompl 20ms": 1.0,
        "wall ompl 50ms": 1.0,
    }


def test_solve_ours_outcome() -> None:
    ticks = itertools.count()
    problem = problems()["wall2d"]
    o = oc.solve_ours(problem, RRT, 0.5, 1, clock=lambda: next(ticks) * 1e-4)
    assert o.solved and o.planner == oc.OURS
    assert o.cost_simplified == pytest.approx(path_cost(o.path_simplified))
    assert o.cost_simplified <= o.cost_raw
    assert o.time_to_first_solution_s is not None


def test_missing_ompl_names_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ompl", None)
    with pytest.raises(RuntimeError, match=r"pip install '\.\[bench\]'"):
        oc.run(SETTINGS, trials=1)


# --- with OMPL -------------------------------------------------------------------------------


def iterations(n: int):
    """A termination callback that stops after n calls: RRTstar asks once per iteration."""
    calls = itertools.count()
    return lambda: next(calls) >= n


def check_ompl_path(problem: RRTStarProblem, o: oc.Outcome, resolution: float | None) -> None:
    """Both paths run start to goal, are accepted by the problem's own edge check, cost what
    `path_cost` says, and (with `resolution`, for exact edge checks) are free state by state."""
    assert o.solved, o.detail
    w = problem.metric_weights
    for path, cost in ((o.path_raw, o.cost_raw), (o.path_simplified, o.cost_simplified)):
        np.testing.assert_allclose(path[0], problem.start, atol=1e-12)
        assert problem.distance(path[-1], problem.goal) < 1e-8
        assert cost == pytest.approx(path_cost(path, w), rel=1e-12)
        assert problem.edges_valid(path[:-1], path[1:]).all()
        if resolution is not None:
            dense = densify(path, resolution)
            assert np.all((dense >= problem.lower - 1e-12) & (dense <= problem.upper + 1e-12))
            assert problem.state_valid(dense).all()
    assert o.cost_simplified <= o.cost_raw * (1 + 1e-9)
    # OMPL's own length of its path, in the scaled space, is the problem's cost of it.
    assert o.reported_cost == pytest.approx(o.cost_raw, rel=1e-9)


@pytest.mark.parametrize(
    ("weights", "motion_resolution"), [((4.0, 0.25), None), ((1.0, 1.0), 1e-3)]
)
def test_ompl_wall_paths_are_valid(
    weights: tuple[float, float], motion_resolution: float | None
) -> None:
    pytest.importorskip("ompl")
    problem = wall(weights, motion_resolution)

    def solve() -> oc.Outcome:
        return oc.solve_ompl(
            problem,
            1.0,
            seed=2,
            range_=0.01,
            goal_bias=0.1,
            motion_resolution=motion_resolution,
            ptc=iterations(1500),
            simplify_ptc=iterations(200),
        )

    o = solve()
    # Exact edges: free at any resolution. Discrete ones may clip a corner between their
    # states, as the project's interpolating check may: the edge check is the judge there.
    check_ompl_path(problem, o, 1e-4 if motion_resolution is None else None)
    again = solve()  # seeded, and stopped by counts: the same tree and simplification
    np.testing.assert_array_equal(again.path_raw, o.path_raw)
    np.testing.assert_array_equal(again.path_simplified, o.path_simplified)


def test_ompl_thumb_path_is_valid(thumb: RRTStarProblem) -> None:
    pytest.importorskip("ompl")
    rrt = oc.thumb_settings(RRT)
    o = oc.solve_ompl(
        thumb,
        1.0,
        seed=1,
        range_=rrt.step_m,
        goal_bias=rrt.goal_bias,
        stop_at_first=True,
        motion_resolution=0.02,
        ptc=iterations(1500),
        simplify_ptc=iterations(200),
    )
    # Checked at a quarter of the planner's 0.02 rad spacing: no thin sliver was skipped.
    check_ompl_path(thumb, o, 0.005)
