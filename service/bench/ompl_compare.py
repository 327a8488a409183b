"""The project's RRT* (`planning/rrt_star.py`) against OMPL's `RRTstar` on the same problems,
with the same collision checker, at the same equal time budgets (issue 5's benchmark).

Any `RRTStarProblem` with a `goal` can be compared (`compare` takes a dict of them), so the
wrist's problems can be added next to the thumb's in one line. What is held equal:

- the geometry: OMPL's state validity checker calls the problem's own `state_valid` on a
  (1, n) array, and its motion validator is, by default, a `MotionValidator` subclass that
  calls the problem's own `edges_valid` (or `edge_valid`): the very check our planner uses.
  `motion_resolution` switches to OMPL's `DiscreteMotionValidator` at the same spacing
  instead (it stops at the first invalid state, checked in bisection order; ours checks every
  interpolated state of every edge), to show what that early exit is worth;
- the metric: OMPL's RealVectorStateSpace is Euclidean, so weighted problems are solved in
  the scaled space x' = sqrt(w) x (`Scaling`), where Euclidean length is the weighted length;
  paths are mapped back and costed with `planning.rrt_star.path_cost`;
- the steering range (`step_m` of the settings, as the caller gives it) and the goal bias;
- the goal: an OMPL `GoalState` at the problem's goal. OMPL's goal test is strict
  (distance < threshold), so a `goal_tolerance` of 0 becomes `GOAL_THRESHOLD_MIN` (1e-9 in
  the metric): both planners then reach the goal only through goal-biased samples landing on it.

What is not: OMPL's rewiring uses its own k (1.1 e (1 + 1/n) ln N, no floor; ours has the
`rewire_k` floor) and its delayed collision checking (neighbours checked lazily, cheapest
first); our tree is capped at `max_nodes` (400 as shipped), OMPL's is not. These are the
planners as shipped, and the notes of `run` say so.

Each run gives an `Outcome`: time to the first solution, the cost of the raw tree path and of
the shortcut / simplified path (our planner always shortcuts; OMPL's path is reported raw and
after its `PathSimplifier.simplify`, so both columns compare like with like).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from config import GraspdSettings
from config.schema import RRTStarSettings
from planning.collision import CollisionScene
from planning.hand_model import HandModel
from planning.rrt_star import (
    RRTStarProblem,
    path_cost,
    plan,
)
from service.bench.stats import Summary, summarize

OURS = "ours"
OMPL = "ompl"
OMPL_DISCRETE = "ompl-discrete"
# OMPL's goal test is distance < threshold; a zero tolerance needs a tiny positive one.
GOAL_THRESHOLD_MIN = 1e-9
INSTALL_HINT = "pip install '.[bench]' (or `make bench`)"
UNIT = "(1s=1)"  # costs enter `summarize` as if seconds: the ms column reads 1e-3 units

# Offsets of the paper's cylinder from the nominal grasp centre (hand frame, metres).
THUMB_OFFSETS_M: Mapping[str, tuple[float, float, float]] = {
    "centre": (0.0, 0.0, 0.0),
    "x+1cm": (0.01, 0.0, 0.0),
}
# OMPL's simplifier runs until it converges or this time is up (after the planning budget, as
# our shortcut does); at ~0.1 ms per thumb state check that is up to ~1000 checks.
SIMPLIFY_S = 0.1
# Equal budgets for the thumb's and the wrist's problems: the planning budgets' scale.
THUMB_BUDGETS_S = (0.02, 0.05, 0.15)


@dataclass(frozen=True, eq=False)
class Outcome:
    """One planner run. Times in seconds on the wall clock; costs under the problem's metric.

    `time_to_first_solution_s` is None when unsolved (or, for an OMPL full-budget run, not
    observed: OMPL reports the first solution only by stopping there, see `solve_ompl`).
    `cost_raw` is the tree path's cost, `cost_simplified` the cost after the planner's
    shortcut / simplifier (math.inf when unsolved); `path_raw` / `path_simplified` are the
    (k, n) states in the problem's own coordinates. `stopped_at_first` marks an OMPL run that
    stopped at its first solution; `reported_cost` is the planner's own figure for its raw
    path (OMPL's length in the scaled space, our tree cost), to check the costing against.
    """

    planner: str
    seed: int
    budget_s: float
    solved: bool
    time_to_first_solution_s: float | None
    cost_raw: float
    cost_simplified: float
    path_raw: np.ndarray | None
    path_simplified: np.ndarray | None
    wall_s: float
    detail: str
    stopped_at_first: bool = False
    reported_cost: float = math.inf


# --- the metric transform ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Scaling:
    """x' = sqrt(w) x: the weighted metric sqrt(sum w_i dx_i^2) becomes Euclidean in x', so a
    Euclidean planner's path length in x' is the problem's cost of the mapped-back path."""

    sqrt_w: np.ndarray

    @classmethod
    def of(cls, problem: RRTStarProblem) -> Scaling:
        return cls(np.sqrt(np.asarray(problem.metric_weights, dtype=float)))

    def to_scaled(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) * self.sqrt_w

    def from_scaled(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) / self.sqrt_w


# --- OMPL ----------------------------------------------------------------------------------


def _ompl() -> tuple[Any, Any, Any]:
    """OMPL's base, geometric and util modules, or a RuntimeError saying how to install them
    (OMPL is a benchmark-only dependency: `make test` does not install it)."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as e:
        raise RuntimeError(f"the OMPL comparison needs ompl (2.0.1): {INSTALL_HINT}") from e
    # OMPL logs several INFO lines per solve; warnings and errors still show.
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    return ob, og, ou


def _seed_ompl(ou: Any, seed: int) -> None:
    """Seed OMPL's global seed generator. Every RNG created afterwards (the planner's, its
    state sampler's) draws its seed from it, so a run that builds a fresh planner after this
    is reproducible. OMPL logs an error when some RNG already exists: true (earlier runs'),
    harmless here as none of them is reused, so it is silenced. OMPL ignores seed 0."""
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) + 1)
    finally:
        ou.setLogLevel(level)


def _state_to_array(state: Any, n: int) -> np.ndarray:
    return np.array([state[i] for i in range(n)], dtype=float)


def _set_state(state: Any, x: np.ndarray) -> None:
    for i, v in enumerate(x):
        state[i] = float(v)


def _edges_check(problem: RRTStarProblem) -> Callable[[np.ndarray, np.ndarray], bool]:
    """One segment through the problem's own edge check (batch form with one row, or the
    single form), in the problem's coordinates."""
    if problem.edges_valid is not None:
        ev = problem.edges_valid
        return lambda a, b: bool(np.asarray(ev(a[None], b[None])).reshape(-1)[0])
    assert problem.edge_valid is not None
    single = problem.edge_valid
    return lambda a, b: bool(single(a, b))


@dataclass(eq=False)
class _OmplSetup:
    """What one OMPL run needs, built fresh per run (so each run's RNGs follow its seed).
    `keep_alive` holds the Python objects (callbacks, the motion validator, states) that OMPL
    uses during the run, so none is collected while C++ still points at it."""

    si: Any
    pdef: Any
    planner: Any
    objective: Any
    n: int
    keep_alive: list[Any]


def _build_ompl(
    problem: RRTStarProblem,
    range_: float,
    goal_bias: float,
    motion_resolution: float | None,
    rewire_factor: float | None,
) -> _OmplSetup:
    ob, og, _ = _ompl()
    if problem.goal is None:
        raise ValueError("solve_ompl needs a problem with a goal state (goal_region alone is ours)")
    if problem.goal_region is not None:
        raise ValueError("solve_ompl compares goal-state problems; this one has a goal_region")
    n, sc = problem.dim, Scaling.of(problem)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    bounds.low = sc.to_scaled(problem.lower).tolist()
    bounds.high = sc.to_scaled(problem.upper).tolist()
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    sv = problem.state_valid

    def state_valid(state: Any) -> bool:
        x = sc.from_scaled(_state_to_array(state, n))
        return bool(np.asarray(sv(x[None])).reshape(-1)[0])

    si.setStateValidityChecker(state_valid)
    keep: list[Any] = [space, bounds, state_valid]
    if motion_resolution is None:
        edge = _edges_check(problem)

        class ProblemMotionValidator(ob.MotionValidator):
            """OMPL's motion checks answered by the problem's own edge check."""

            def checkMotion(self, a: Any, b: Any) -> bool:  # OMPL's name
                return edge(
                    sc.from_scaled(_state_to_array(a, n)), sc.from_scaled(_state_to_array(b, n))
                )

        mv = ProblemMotionValidator(si)
        si.setMotionValidator(mv)
        keep.append(mv)
    else:
        # Discrete checks every longest-valid-segment (fraction x max extent, in x'). A spacing
        # r in x corresponds to at least r min(sqrt w) in x', so this is never coarser.
        spacing = float(motion_resolution) * float(sc.sqrt_w.min())
        space.setLongestValidSegmentFraction(spacing / space.getMaximumExtent())
    si.setup()

    start, goal = space.allocState(), space.allocState()
    _set_state(start, sc.to_scaled(problem.start))
    _set_state(goal, sc.to_scaled(problem.goal))
    pdef = ob.ProblemDefinition(si)
    pdef.addStartState(start)
    goal_state = ob.GoalState(si)
    goal_state.setState(goal)
    goal_state.setThreshold(max(float(problem.goal_tolerance), GOAL_THRESHOLD_MIN))
    pdef.setGoal(goal_state)
    objective = ob.PathLengthOptimizationObjective(si)
    pdef.setOptimizationObjective(objective)
    planner = og.RRTstar(si)
    planner.setRange(float(range_))
    planner.setGoalBias(float(goal_bias))
    if rewire_factor is not None:
        planner.setRewireFactor(float(rewire_factor))
    planner.setProblemDefinition(pdef)
    planner.setup()
    keep += [start, goal, goal_state]
    return _OmplSetup(si, pdef, planner, objective, n, keep)


def _path_states(path: Any, n: int, sc: Scaling) -> np.ndarray:
    return sc.from_scaled(
        np.array([_state_to_array(path.getState(i), n) for i in range(path.getStateCount())])
    )


def solve_ompl(
    problem: RRTStarProblem,
    budget_s: float,
    seed: int,
    range_: float,
    goal_bias: float,
    *,
    stop_at_first: bool = False,
    simplify_s: float = SIMPLIFY_S,
    motion_resolution: float | None = None,
    rewire_factor: float | None = None,
    ptc: Callable[[], bool] | None = None,
    simplify_ptc: Callable[[], bool] | None = None,
) -> Outcome:
    """OMPL's RRTstar on `problem` for `budget_s` seconds (module docstring for what is held
    equal), seeded with `seed`.

    With `stop_at_first` the objective's cost threshold is infinite, so RRTstar stops at its
    first exact solution: the wall time of `solve` is then the time to the first solution
    (RRTstar adds its solution to the problem definition only when `solve` returns, so that is
    the one way to observe it). Otherwise it runs the whole budget and the time is not known.
    The simplified path is `PathSimplifier.simplify`, limited to `simplify_s` seconds, run
    after the budget as our shortcut is. `ptc` and `simplify_ptc` replace the two time
    limits by termination callbacks (tests use ones that count calls, for runs that do not
    depend on the machine's load). Raises RuntimeError if ompl is not installed.
    """
    ob, og, ou = _ompl()
    _seed_ompl(ou, seed)
    setup = _build_ompl(problem, range_, goal_bias, motion_resolution, rewire_factor)
    setup.objective.setCostThreshold(ob.Cost(math.inf if stop_at_first else 0.0))
    sc = Scaling.of(problem)
    t0 = time.perf_counter()
    stop = ob.PlannerTerminationCondition(ptc) if ptc is not None else float(budget_s)
    status = setup.planner.solve(stop)
    wall = time.perf_counter() - t0
    name = OMPL if motion_resolution is None else OMPL_DISCRETE
    detail = f"{status.asString()}; {setup.planner.numIterations()} iterations"
    if not setup.pdef.hasExactSolution():
        return Outcome(
            name, seed, budget_s, False, None, math.inf, math.inf, None, None, wall, detail,
            stopped_at_first=stop_at_first,
        )  # fmt: skip
    path = setup.pdef.getSolutionPath()
    raw = _path_states(path, setup.n, sc)
    reported = float(path.cost(setup.objective).value())  # OMPL's own length, in x'
    simplifier = og.PathSimplifier(setup.si, setup.pdef.getGoal())
    if simplify_ptc is None:
        simplifier.simplify(path, float(simplify_s))
    else:
        simplifier.simplify(path, ob.PlannerTerminationCondition(simplify_ptc))
    simple = _path_states(path, setup.n, sc)
    w = problem.metric_weights
    return Outcome(
        name,
        seed,
        budget_s,
        True,
        wall if stop_at_first else None,
        path_cost(raw, w),
        path_cost(simple, w),
        raw,
        simple,
        wall,
        detail,
        stopped_at_first=stop_at_first,
        reported_cost=reported,
    )


# --- ours ----------------------------------------------------------------------------------


def solve_ours(
    problem: RRTStarProblem,
    settings: RRTStarSettings,
    budget_s: float,
    seed: int,
    *,
    clock: Callable[[], float] = time.perf_counter,
) -> Outcome:
    """The project's `plan` with `settings` (seed replaced by `seed`): its own time to first
    solution, the tree path's cost (`tree_cost`) and the shortcut path's (`cost`)."""
    s = dataclasses.replace(settings, seed=int(seed))
    t0 = time.perf_counter()
    r = plan(problem, s, budget_s=budget_s, clock=clock)
    wall = time.perf_counter() - t0
    return Outcome(
        OURS,
        seed,
        budget_s,
        r.solved,
        r.time_to_first_solution_s,
        r.tree_cost,
        r.cost,
        None,
        r.path,
        wall,
        f"{r.reason}; {r.iterations} iterations, {r.nodes} nodes",
        reported_cost=r.tree_cost,
    )


# --- the comparison ------------------------------------------------------------------------

Solver = Callable[[RRTStarProblem, float, int, bool], Outcome]
"""(problem, budget_s, seed, stop_at_first) -> Outcome."""


def solvers(
    settings: RRTStarSettings, ompl_motion_resolution: float | None = None
) -> dict[str, Solver]:
    """Our planner and OMPL's with the same range and goal bias. With
    `ompl_motion_resolution`, OMPL's discrete motion validator at that spacing is added."""

    def ours(p: RRTStarProblem, budget: float, seed: int, first: bool) -> Outcome:
        del first  # ours reports its first solution in every run
        return solve_ours(p, settings, budget, seed)

    def ompl(res: float | None) -> Solver:
        def run_one(p: RRTStarProblem, budget: float, seed: int, first: bool) -> Outcome:
            return solve_ompl(
                p,
                budget,
                seed,
                settings.step_m,
                settings.goal_bias,
                stop_at_first=first,
                motion_resolution=res,
            )

        return run_one

    out: dict[str, Solver] = {OURS: ours, OMPL: ompl(None)}
    if ompl_motion_resolution is not None:
        out[OMPL_DISCRETE] = ompl(ompl_motion_resolution)
    return out


def _row(name: str, values: Sequence[float]) -> list[Summary]:
    return [summarize(name, values)] if values else []


def compare(
    problems: Mapping[str, RRTStarProblem],
    budgets_s: Sequence[float] = (0.02, 0.05, 0.15),
    seeds: Iterable[int] = range(20),
    *,
    planners: Mapping[str, Solver] | None = None,
    settings: RRTStarSettings | None = None,
    outcomes: list[tuple[str, Outcome]] | None = None,
) -> list[Summary]:
    """Rows per problem and planner, as `rrt_bench`: "<problem> <planner>: first solution"
    (over the seeds that solved within the largest budget; n says how many did), then per
    budget "<problem> <planner> <ms>ms: cost raw|cost simplified (1s=1)" (the path cost
    entered as if seconds, over the solved runs: n is the success count).

    Ours reports its first solution in each run, so it is read from its run at the largest
    budget; OMPL's comes from a separate run that stops at its first solution, capped at the
    largest budget. `planners` defaults to `solvers(settings)` (shipped settings). Each
    `Outcome` is appended to `outcomes` with its problem's name when a list is given.
    """
    if planners is None:
        if settings is None:
            from config import load_settings

            settings = load_settings().planning.rrt
        planners = solvers(settings)
    budgets = sorted(float(b) for b in budgets_s)
    seeds = [int(s) for s in seeds]
    rows: list[Summary] = []
    for pname, problem in problems.items():
        for planner, solve in planners.items():
            first: list[float] = []
            per_budget: dict[float, list[Outcome]] = {b: [] for b in budgets}
            for seed in seeds:
                for b in budgets:
                    o = solve(problem, b, seed, False)
                    per_budget[b].append(o)
                    if outcomes is not None:
                        outcomes.append((pname, o))
                if planner == OURS:
                    o = per_budget[budgets[-1]][-1]
                else:
                    o = solve(problem, budgets[-1], seed, True)
                    if outcomes is not None:
                        outcomes.append((pname, o))
                if o.solved and o.time_to_first_solution_s is not None:
                    first.append(o.time_to_first_solution_s)
            rows += _row(f"{pname} {planner}: first solution", first)
            for b in budgets:
                solved = [o for o in per_budget[b] if o.solved]
                tag = f"{pname} {planner} {b * 1e3:g}ms"
                rows += _row(f"{tag}: cost raw {UNIT}", [o.cost_raw for o in solved])
                rows += _row(f"{tag}: cost simplified {UNIT}", [o.cost_simplified for o in solved])
    return rows


def _split(name: str) -> tuple[str, str, str]:
    """ "<problem> <planner>[ <budget>]: <what>" -> (problem, planner, "[<budget>: ]<what>")."""
    head, what = name.split(": ", 1)
    problem, planner, *budget = head.split(" ")
    return problem, planner, f"{budget[0]}: {what}" if budget else what


def ratios(rows: Sequence[Summary], other: str = OMPL) -> dict[str, float]:
    """Ours over `other`'s median time to the first solution, per problem (below 1: ours is
    faster). A problem missing either row (no seed solved) is left out."""
    return _ratio_of(rows, other, lambda what: what == "first solution")


def cost_ratios(rows: Sequence[Summary], other: str = OMPL) -> dict[str, float]:
    """Ours over `other`'s median path cost, per "<problem> <budget>: cost raw|simplified"
    (below 1: ours is shorter)."""
    return _ratio_of(rows, other, lambda what: what.endswith(UNIT))


def _ratio_of(rows: Sequence[Summary], other: str, keep: Callable[[str], bool]) -> dict[str, float]:
    medians: dict[tuple[str, str, str], float] = {}
    for r in rows:
        problem, planner, what = _split(r.name)
        if keep(what):
            medians[(problem, planner, what)] = r.median_us
    out: dict[str, float] = {}
    for (problem, planner, what), value in medians.items():
        if planner != OURS or (problem, other, what) not in medians:
            continue
        key = problem if what == "first solution" else f"{problem} {what.removesuffix(' ' + UNIT)}"
        out[key] = value / medians[(problem, other, what)]
    return out


def success_rates(outcomes: Sequence[tuple[str, Outcome]]) -> dict[str, float]:
    """Fraction of full-budget runs that solved, per "<problem> <planner> <ms>ms"."""
    tally: dict[str, list[bool]] = {}
    for pname, o in outcomes:
        if o.stopped_at_first:
            continue  # an OMPL time-to-first-solution run, not a budget run
        key = f"{pname} {o.planner} {o.budget_s * 1e3:g}ms"
        tally.setdefault(key, []).append(o.solved)
    return {k: float(np.mean(v)) for k, v in tally.items()}


# --- the planner's problems -----------------------------------------------------------------


def cylinder_problem(centre: np.ndarray, model: HandModel):
    """The paper's cylinder (radius 28 mm, 120 mm along hand y) at `centre`, seen whole, as
    the planner's `GraspProblem` (the warm-up problem of the finger workers)."""
    from planning.finger_jobs import warm_up_problem

    return warm_up_problem(np.asarray(centre, dtype=float))


def thumb_problems(
    settings: GraspdSettings,
    *,
    offsets_m: Mapping[str, tuple[float, float, float]] = THUMB_OFFSETS_M,
    model: HandModel | None = None,
    per_scene: int = 2,
) -> dict[str, RRTStarProblem]:
    """The thumb's real queries, as the planner builds them (`finger_jobs.thumb_problem`):
    for the cylinder at the nominal centre and each offset, the thumb job's candidates, and
    problems from one candidate's grasp (the thumb closed on one side of the object) to
    another's pre-shape, kept only where the straight joint-space move is blocked (else the
    planner takes it and no search runs). At most `per_scene` per placement, the longest
    first. Named "thumb-<offset>-<k>"."""
    from planning.finger_jobs import (
        THUMB,
        FingerJob,
        JobParams,
        run_finger_job,
        thumb_problem,
        worker_state,
    )

    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side) if model is None else model
    state = worker_state(model)
    g = settings.planning.grasp
    params = JobParams(
        touch_tolerance_m=g.touch_tolerance_m,
        clearance_margin_m=settings.planning.clearance_margin_m,
        weights=settings.planning.scoring,
        rrt=settings.planning.rrt,
        preshape_backoff_rad=g.preshape_backoff_rad,
        thumb_roll_steps=g.thumb_roll_steps,
        thumb_pitch_steps=g.thumb_pitch_steps,
        max_candidates=12,
    )
    centre = np.asarray(settings.workspace.nominal_grasp_centre_m, dtype=float)
    out: dict[str, RRTStarProblem] = {}
    for tag, offset in offsets_m.items():
        problem = cylinder_problem(centre + np.asarray(offset), model)
        world = state.world_for(problem)
        job = FingerJob(THUMB, problem, model.neutral(), params, budget_s=5.0)
        cands = run_finger_job(state, job).candidates
        found = []
        for a in cands:
            for b in cands:
                if a is b:
                    continue
                probes = state.probes[THUMB]
                prob = thumb_problem(model, probes, world, a.q_grasp, b.q_preshape)
                assert prob.edges_valid is not None and prob.goal is not None
                if not prob.state_valid(prob.start[None])[0]:
                    continue
                if prob.edges_valid(prob.start[None], prob.goal[None])[0]:
                    continue
                found.append((float(np.linalg.norm(prob.goal - prob.start)), prob))
        found.sort(key=lambda t: -t[0])
        for k, (_, prob) in enumerate(found[:per_scene]):
            out[f"thumb-{tag}-{k}"] = prob
    return out


def wrist_problems(
    settings: GraspdSettings, model: HandModel | None = None
) -> tuple[dict[str, RRTStarProblem], RRTStarSettings]:
    """The wrist's query with a plate between the hand and a cylinder 10 cm ahead (the
    straight push would sweep the palm through it; tests/planning/test_wrist.py's scene), as
    `planning.wrist.wrist_problem` builds it for the open hand, with the table 1 mm under the
    cylinder. Returns the problems and the RRT* settings with the wrist's step."""
    from perception.types import Plane
    from planning.wrist import grasp_pose, wrist_problem

    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side) if model is None else model
    centre = np.asarray(settings.workspace.nominal_grasp_centre_m, dtype=float) + [0.10, 0.0, 0.0]
    problem = cylinder_problem(centre, model)
    plate_lo, plate_hi = np.array([0.018, 0.005, 0.05]), np.array([0.03, 0.015, 0.09])
    plane = Plane(np.array([0.0, -1.0, 0.0]), float(centre[1] + 0.061), 100)
    scene = CollisionScene(
        model,
        target_boxes=problem.bvh.leaf_boxes(),
        primitive=problem.primitive,
        obstacle_boxes=[(plate_lo[None], plate_hi[None])],
        plane_hand=plane,
    )
    goal = grasp_pose(
        _object_model(problem), plane, model, settings.workspace, settings.planning.wrist
    )
    wrist = wrist_problem(scene, model.neutral(), goal, plane, settings.planning.wrist)
    rrt = dataclasses.replace(settings.planning.rrt, step_m=settings.planning.wrist.step_m)
    return {"wrist-plate": wrist}, rrt


def _object_model(problem):
    """A minimal ObjectModel of a GraspProblem's target, for `grasp_pose`."""
    from perception.types import AABB, Cluster, ObjectModel

    pts = np.asarray(problem.points)
    box = AABB.of_points(pts)
    cluster = Cluster(pts, pts, np.zeros(0, dtype=np.int64), box, box, problem.bvh)
    c = np.asarray(problem.primitive.centre)
    return ObjectModel(
        cluster,
        problem.normals,
        problem.normals,
        0.0,
        0.0,
        c,
        c,
        np.eye(3),
        np.eye(3),
        problem.primitive,
    )


def thumb_settings(settings: RRTStarSettings, seed: int = 0) -> RRTStarSettings:
    """The planner's thumb RRT* settings (`finger_jobs.thumb_rrt_settings`)."""
    from planning.finger_jobs import thumb_rrt_settings

    return thumb_rrt_settings(settings, seed)


def run(
    settings: GraspdSettings,
    trials: int = 20,
    seed: int = 0,
    *,
    budgets_s: Sequence[float] = THUMB_BUDGETS_S,
) -> tuple[list[Summary], list[str]]:
    """The thumb's problems (candidate seed `seed`), `trials` planner seeds from `seed`, both
    planners (and OMPL with its discrete motion validator at the thumb's edge resolution).
    Notes: the ratios ours / OMPL, success rates and what differs between the planners.
    About 30 s per trial on one core at the default budgets. Raises RuntimeError naming the
    install command if ompl is missing."""
    _ompl()
    from planning.finger_jobs import THUMB_EDGE_RESOLUTION_RAD

    outcomes: list[tuple[str, Outcome]] = []
    rrt = thumb_settings(settings.planning.rrt)
    rows = compare(
        thumb_problems(settings),
        budgets_s,
        range(seed, seed + trials),
        planners=solvers(rrt, THUMB_EDGE_RESOLUTION_RAD),
        outcomes=outcomes,
    )
    wrist, wrist_rrt = wrist_problems(settings)
    rows += compare(
        wrist,
        budgets_s,
        range(seed, seed + trials),
        planners=solvers(wrist_rrt),
        outcomes=outcomes,
    )
    notes = [
        f"thumb: range {rrt.step_m} rad; wrist: range {wrist_rrt.step_m} (metric); goal bias "
        f"{rrt.goal_bias}, our max_nodes {rrt.max_nodes}; goal threshold {GOAL_THRESHOLD_MIN} "
        "(tolerance 0); OMPL rewire factor 1.1, delayed collision checking",
    ]
    for other in (OMPL, OMPL_DISCRETE):
        notes += [
            f"first solution ours/{other} {k}: {v:.2f}x" for k, v in ratios(rows, other).items()
        ]
        notes += [f"cost ours/{other} {k}: {v:.3f}" for k, v in cost_ratios(rows, other).items()]
    notes += [f"success {k}: {v:.2f}" for k, v in success_rates(outcomes).items()]
    return rows, notes
