"""RRT* over a box-bounded R^n: the paper's fingertip trajectory planner, graspd's own.

One planner serves every space the grasp planner searches: fingertip positions in the hand
frame (n = 3, metres), a 1-DoF finger's joint angle (n = 1, radians), the wrist pose (n = 6).
The caller supplies the geometry as callbacks (`state_valid`, `edge_valid` / `edges_valid`,
optionally `goal_region`), so this module knows nothing of BVHs, FCL or the hand.

The algorithm is the k-nearest RRT* of Karaman & Frazzoli (2011):

- sample uniformly in the box, or the goal with probability `goal_bias`;
- steer from the nearest node by at most `step_m` (in the problem's metric);
- choose as parent the node of least cost-to-come among the k nearest that sees the new
  state, then rewire those neighbours through the new node where that is cheaper;
- keep the cheapest node that reaches the goal; stop at the time budget (read on the injected
  clock), `max_nodes`, or `max_iterations`.

The neighbourhood is k = max(rewire_k, ceil(e (1 + 1/n) ln N)) nodes for a tree of N: the
log-scaled k of k-nearest RRT*, with the configured `rewire_k` as its floor for small trees.
A fixed k would keep each iteration's cost flat, but measured on the tests' 3-D box world it
let the cost stall about 10 % above the optimum for thousands of iterations; the log-scaled k
(22 at the 400 nodes of a fingertip plan, 29 at 3000, for n = 3) keeps improving. (The
optimality proof wants a constant strictly above e (1 + 1/n); OMPL uses 1.1 times it.)

The best path is then shortcut (each vertex joined to the farthest later vertex it sees), which
keeps validity because every new edge is checked, and never raises the cost, by the triangle
inequality. The planner is anytime: the tree keeps improving until the budget is spent.

Edge validity is assumed symmetric (a straight segment is in collision or not whichever way it
is walked): the result of checking neighbour -> new is reused for the rewire new -> neighbour.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from config.schema import RRTStarSettings

StateValid = Callable[[np.ndarray], np.ndarray]
"""(m, n) states -> (m,) bool: True where the state is free."""
EdgeValid = Callable[[np.ndarray, np.ndarray], bool]
"""(n,), (n,) -> bool: True if the straight segment between the two states is free."""
EdgesValid = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(m, n), (m, n) -> (m,) bool: the batch form of `EdgeValid`, row by row."""
GoalRegion = Callable[[np.ndarray], np.ndarray]
"""(m, n) states -> (m,) bool: True where the state satisfies the goal."""

# Random draws are made this many iterations at a time to spread the generator's per-call
# overhead. The chunks are row-major, so sample i takes the same draws whatever the chunk
# size: this changes speed only, never a plan.
_SAMPLE_CHUNK = 256
# A rewire must win by more than floating-point noise, or equal-cost paths would flip parents
# back and forth (and a zero-length edge could close a cycle).
_REWIRE_REL_EPS = 1e-12
# Parent candidates checked in the first batch call, cheapest first, each further call
# twice as many (see `_Search.run`). One first was fastest on the thumb's problem, whose
# checks are costly (median first solution 35 ms, against 37 / 43 / 48 / 50 ms for fixed
# chunks of 2 / 4 / 8 / 32): the cheapest neighbour usually sees the new state; doubling
# keeps the call count low where it does not (the box worlds' cheap exact checks).
_PARENT_CHUNK = 1


class Reason(StrEnum):
    """Why `plan` stopped. With `solved` False, the stop cause says what to give it more of."""

    BUDGET = "time budget exhausted"
    IMPROVED = "improvement time after the first solution spent"
    MAX_NODES = "tree reached max_nodes"
    MAX_ITERATIONS = "max_iterations reached"
    START_IN_GOAL = "start already satisfies the goal"
    START_OUT_OF_BOUNDS = "start lies outside the bounds"
    START_INVALID = "start state is invalid (in collision)"
    GOAL_OUT_OF_BOUNDS = "goal lies outside the bounds"
    GOAL_INVALID = "goal state is invalid (in collision)"


def _vector(name: str, value: object, n: int | None = None) -> np.ndarray:
    """A read-only float copy of a finite 1-D vector, or ValueError naming the field."""
    a = np.array(value, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D vector, got shape {a.shape}")
    if n is not None and a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinity: {a}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class RRTStarProblem:
    """A query in the box [lower, upper] of R^n, in the caller's units (m, rad).

    The goal is `goal` (reached within `goal_tolerance` in the metric), `goal_region`, or both
    (either reaches it); goal-biased samples draw `goal` and are plain uniform samples when only
    a region is given. With `goal_tolerance` 0 the goal is reached only by the goal-biased
    samples, which land on it exactly.

    Give `edges_valid` (batch, preferred: the parent candidates in cost-ordered chunks, then
    the rewire candidates in one call) or `edge_valid` (one segment per call; checked lazily,
    cheapest first). `interpolating_edges_valid` builds a batch check
    from `state_valid` alone.

    The cost of a path is its length under the metric sqrt(sum_i w_i dx_i^2), with
    `metric_weights` w (all ones by default: Euclidean). Weights make mixed spaces comparable,
    e.g. metres against radians for the wrist pose. `step_m` is measured in the same metric.
    """

    start: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    state_valid: StateValid
    goal: np.ndarray | None = None
    goal_region: GoalRegion | None = None
    goal_tolerance: float = 0.0
    edge_valid: EdgeValid | None = None
    edges_valid: EdgesValid | None = None
    metric_weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        start = _vector("start", self.start)
        n = start.size
        lower = _vector("lower", self.lower, n)
        upper = _vector("upper", self.upper, n)
        if np.any(lower > upper):
            raise ValueError(f"lower {lower} exceeds upper {upper}")
        goal = None if self.goal is None else _vector("goal", self.goal, n)
        if goal is None and self.goal_region is None:
            raise ValueError("give a goal, a goal_region, or both")
        tol = float(self.goal_tolerance)
        if not math.isfinite(tol) or tol < 0.0:
            raise ValueError(f"goal_tolerance must be finite and >= 0, got {self.goal_tolerance}")
        if self.edge_valid is None and self.edges_valid is None:
            raise ValueError("give edge_valid or edges_valid (see interpolating_edges_valid)")
        weights = np.ones(n) if self.metric_weights is None else self.metric_weights
        weights = _vector("metric_weights", weights, n)
        if np.any(weights <= 0.0):
            raise ValueError(f"metric_weights must be > 0, got {weights}")
        for name, value in (
            ("start", start),
            ("lower", lower),
            ("upper", upper),
            ("goal", goal),
            ("goal_tolerance", tol),
            ("metric_weights", weights),
        ):
            object.__setattr__(self, name, value)

    @property
    def dim(self) -> int:
        return int(self.start.size)

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
        """Metric distance between states (broadcasting over leading axes)."""
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        w = np.asarray(self.metric_weights)
        out = np.sqrt((d * d) @ w)
        return float(out) if np.ndim(out) == 0 else out

    def in_bounds(self, x: np.ndarray) -> bool:
        return bool(np.all(self.lower <= x) and np.all(x <= self.upper))


@dataclass(frozen=True, eq=False)
class RRTStarTree:
    """The search tree, for inspection: node states, parent indices (-1 at the root, node 0 is
    the start) and cost-to-come of each node."""

    nodes: np.ndarray
    parents: np.ndarray
    costs: np.ndarray


@dataclass(frozen=True, eq=False)
class RRTStarResult:
    """The best path found, start to goal, or None.

    `cost` is the returned path's length (after shortcutting; math.inf when unsolved);
    `tree_cost` the cost-to-come of the best goal node in the tree, before shortcutting
    (cost <= tree_cost). Times are read on the clock `plan` was given.
    """

    path: np.ndarray | None
    cost: float
    solved: bool
    iterations: int
    nodes: int
    time_to_first_solution_s: float | None
    reason: Reason
    tree: RRTStarTree
    tree_cost: float


def path_cost(path: np.ndarray, metric_weights: np.ndarray | None = None) -> float:
    """Length of a (k, n) polyline under the weighted Euclidean metric (0 for one state)."""
    p = np.asarray(path, dtype=float)
    if len(p) < 2:
        return 0.0
    d = np.diff(p, axis=0)
    w = np.ones(p.shape[1]) if metric_weights is None else np.asarray(metric_weights, float)
    return float(np.sum(np.sqrt((d * d) @ w)))


@functools.lru_cache(maxsize=1024)
def _bisection_levels(pieces: int) -> tuple[np.ndarray, ...]:
    """The interior states 1..pieces-1 of a segment cut into `pieces`, grouped by bisection
    depth: the middle index first, then the middles of the two halves, and so on (the order
    of OMPL's discrete motion validator)."""
    levels: list[list[int]] = []
    frontier = [(0, pieces)]
    while frontier:
        nxt, level = [], []
        for lo, hi in frontier:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            level.append(mid)
            nxt += [(lo, mid), (mid, hi)]
        if level:
            levels.append(level)
        frontier = nxt
    return tuple(np.array(lv, dtype=np.intp) for lv in levels)


def interpolating_edges_valid(
    state_valid: StateValid, resolution: float, *, check_ends: bool = True
) -> EdgesValid:
    """A batch edge check from a state check: each segment is tested at both ends and at
    evenly spaced states no more than `resolution` apart (plain Euclidean, in state units),
    in bisection order: the ends, then the middle state, then the middles of the halves, ...,
    one `state_valid` call per round over every edge still standing. An edge blocked in its
    middle is dropped after a few states instead of all of them, as OMPL's discrete motion
    validator does per edge (measured on the thumb's problem, checking every state made our
    first solutions 1.1-1.3x slower than OMPL's). With `check_ends` False the ends are taken
    as valid: `plan` only asks for edges between states it has already found valid (the start,
    the goal, accepted samples), so checking them again is a wasted round per edge. It can
    miss obstacles thinner than `resolution`; an exact check is better where one exists."""
    if not (math.isfinite(resolution) and resolution > 0.0):
        raise ValueError(f"resolution must be finite and > 0, got {resolution}")

    def edges_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.atleast_2d(np.asarray(a, dtype=float))
        b = np.atleast_2d(np.asarray(b, dtype=float))
        d = b - a
        pieces = np.maximum(1, np.ceil(np.linalg.norm(d, axis=1) / resolution).astype(np.intp))
        if check_ends:
            ends = np.asarray(state_valid(np.vstack([a, b])), dtype=bool).reshape(-1)
            ok = ends[: len(a)] & ends[len(a) :]
        else:
            ok = np.ones(len(a), dtype=bool)
        levels = [_bisection_levels(int(n)) for n in pieces]
        depth = 0
        while True:
            todo = [i for i in np.flatnonzero(ok) if depth < len(levels[i])]
            if not todo:
                return ok
            idx = [levels[i][depth] for i in todo]
            counts = np.array([len(x) for x in idx])
            edge = np.repeat(np.array(todo), counts)
            t = (np.concatenate(idx) / pieces[edge])[:, None]
            good = np.asarray(state_valid(a[edge] + t * d[edge]), dtype=bool).reshape(-1)
            starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
            ok[todo] = np.logical_and.reduceat(good, starts)
            depth += 1

    return edges_valid


class _Checks:
    """The problem's callbacks with their results shaped and checked, so a callback that
    returns the wrong shape fails loudly here instead of silently mis-planning."""

    def __init__(self, problem: RRTStarProblem) -> None:
        self.problem = problem
        self.batch = problem.edges_valid is not None

    def states(self, x: np.ndarray) -> np.ndarray:
        out = np.asarray(self.problem.state_valid(x), dtype=bool).reshape(-1)
        if out.shape != (len(x),):
            raise ValueError(f"state_valid returned shape {out.shape} for {len(x)} states")
        return out

    def edges(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """All edges a[i] -> b[i] at once (one batch call, or a loop over the single form)."""
        if self.batch:
            assert self.problem.edges_valid is not None
            out = np.asarray(self.problem.edges_valid(a, b), dtype=bool).reshape(-1)
            if out.shape != (len(a),):
                raise ValueError(f"edges_valid returned shape {out.shape} for {len(a)} edges")
            return out
        assert self.problem.edge_valid is not None
        return np.array([bool(self.problem.edge_valid(p, q)) for p, q in zip(a, b, strict=True)])

    def edge(self, a: np.ndarray, b: np.ndarray) -> bool:
        if self.batch:
            return bool(self.edges(a[None], b[None])[0])
        assert self.problem.edge_valid is not None
        return bool(self.problem.edge_valid(a, b))

    def in_goal(self, x: np.ndarray) -> bool:
        p = self.problem
        if p.goal is not None:
            d = x - p.goal
            if math.sqrt(float((d * d) @ p.metric_weights)) <= p.goal_tolerance:
                return True
        if p.goal_region is not None:
            r = np.asarray(p.goal_region(x[None]), dtype=bool).reshape(-1)
            if r.shape != (1,):
                raise ValueError(f"goal_region returned shape {r.shape} for 1 state")
            return bool(r[0])
        return False


def _reject(problem: RRTStarProblem, reason: Reason) -> RRTStarResult:
    tree = RRTStarTree(problem.start[None].copy(), np.array([-1], np.intp), np.zeros(1))
    return RRTStarResult(None, math.inf, False, 0, 1, None, reason, tree, math.inf)


def plan(
    problem: RRTStarProblem,
    settings: RRTStarSettings,
    *,
    budget_s: float,
    clock: Callable[[], float] = time.perf_counter,
    rng: np.random.Generator | None = None,
    max_iterations: int | None = None,
    shortcut: bool = True,
    improve_s: float | None = None,
) -> RRTStarResult:
    """Plan from `problem.start` to its goal within `budget_s` seconds on `clock`.

    The clock is read once before the search, once at the top of every iteration (the budget
    check) and once when the first solution is found, so a fake clock that advances a fixed
    step per call bounds the iterations exactly. The shortcut pass runs after the budget and
    is not timed against it (at most one batch edge call per path vertex). Deterministic for
    a given `settings.seed` (or `rng`) and clock. Geometry never raises: an invalid or
    out-of-bounds start or goal point (checked even when a `goal_region` is also given) is a
    result with `solved` False and its `reason`; NaN inputs raise ValueError.

    `improve_s` ends the search that long after its first solution (if the budget has not
    ended it first): an anytime planner's later gains are small, and a grasp waits on it.
    `budget_s` 0 returns at once (no iterations); `max_iterations` counts samples drawn,
    including those rejected, and `max_nodes` bounds the tree (the start included).
    """
    if not math.isfinite(budget_s) or budget_s < 0.0:
        raise ValueError(f"budget_s must be finite and >= 0, got {budget_s}")
    if max_iterations is not None and max_iterations < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    # The loader range-checks settings from TOML; these guard hand-built ones (tests, tools).
    if not 0.0 <= settings.goal_bias <= 1.0:
        raise ValueError(f"settings.goal_bias must be in [0, 1], got {settings.goal_bias}")
    if not (math.isfinite(settings.step_m) and settings.step_m > 0.0):
        raise ValueError(f"settings.step_m must be finite and > 0, got {settings.step_m}")
    if settings.rewire_k < 1 or settings.max_nodes < 1:
        raise ValueError(f"settings.rewire_k and max_nodes must be >= 1, got {settings}")

    checks = _Checks(problem)
    start, goal = problem.start, problem.goal
    if not problem.in_bounds(start):
        return _reject(problem, Reason.START_OUT_OF_BOUNDS)
    if not checks.states(start[None])[0]:
        return _reject(problem, Reason.START_INVALID)
    if goal is not None:
        if not problem.in_bounds(goal):
            return _reject(problem, Reason.GOAL_OUT_OF_BOUNDS)
        if not checks.states(goal[None])[0]:
            return _reject(problem, Reason.GOAL_INVALID)
    if checks.in_goal(start):
        tree = RRTStarTree(start[None].copy(), np.array([-1], np.intp), np.zeros(1))
        return RRTStarResult(
            start[None].copy(), 0.0, True, 0, 1, 0.0, Reason.START_IN_GOAL, tree, 0.0
        )

    rng = np.random.default_rng(settings.seed) if rng is None else rng
    search = _Search(problem, settings, checks, rng)
    if improve_s is not None and not (math.isfinite(improve_s) and improve_s >= 0.0):
        raise ValueError(f"improve_s must be finite and >= 0, got {improve_s}")
    reason, tfs = search.run(budget_s, clock, max_iterations, improve_s)
    return search.result(reason, tfs, shortcut)


class _Search:
    """The tree in preallocated arrays (`max_nodes` rows) and the RRT* iteration over it."""

    def __init__(
        self,
        problem: RRTStarProblem,
        settings: RRTStarSettings,
        checks: _Checks,
        rng: np.random.Generator,
    ) -> None:
        self.problem, self.settings, self.checks, self.rng = problem, settings, checks, rng
        cap = int(settings.max_nodes)
        n = problem.dim
        self.nodes = np.empty((cap, n))
        self.parents = np.full(cap, -1, dtype=np.intp)
        self.costs = np.empty(cap)
        # Children lists let a rewire push its cost change down the subtree without a scan.
        self.children: list[list[int]] = [[] for _ in range(cap)]
        self.goal_nodes = np.empty(cap, dtype=np.intp)
        self.n_goal = 0
        self.nodes[0] = problem.start
        self.costs[0] = 0.0
        self.count = 1
        self.best = -1
        self.iterations = 0

    def _samples(self):
        """Endless stream of samples: the goal with probability goal_bias, else uniform."""
        p = self.problem
        lower, span = p.lower, p.upper - p.lower
        bias = self.settings.goal_bias if p.goal is not None else 0.0
        n = p.dim
        while True:
            u = self.rng.random((_SAMPLE_CHUNK, n + 1))
            xs = lower + span * u[:, 1:]
            if bias > 0.0:
                xs[u[:, 0] < bias] = p.goal
            yield from xs

    def run(
        self,
        budget_s: float,
        clock: Callable[[], float],
        max_iterations: int | None,
        improve_s: float | None = None,
    ) -> tuple[Reason, float | None]:
        p, checks = self.problem, self.checks
        w = np.asarray(p.metric_weights)
        step = float(self.settings.step_m)
        k_floor = int(self.settings.rewire_k)
        k_rrt = math.e * (1.0 + 1.0 / p.dim)  # Karaman & Frazzoli's k-nearest constant
        cap = len(self.nodes)
        nodes, costs, parents, children = self.nodes, self.costs, self.parents, self.children
        lower, upper = p.lower, p.upper
        samples = self._samples()
        tfs: float | None = None
        t0 = clock()
        while True:
            elapsed = clock() - t0
            if elapsed >= budget_s:
                return Reason.BUDGET, tfs
            if tfs is not None and improve_s is not None and elapsed >= tfs + improve_s:
                return Reason.IMPROVED, tfs
            if self.count >= cap:
                return Reason.MAX_NODES, tfs
            if max_iterations is not None and self.iterations >= max_iterations:
                return Reason.MAX_ITERATIONS, tfs
            self.iterations += 1
            x_rand = next(samples)
            count = self.count
            live = nodes[:count]

            # Nearest node and steer toward the sample by at most one step.
            diff = live - x_rand
            d2 = (diff * diff) @ w
            i_near = int(d2.argmin())
            d = math.sqrt(d2[i_near])
            if d == 0.0:
                continue  # the sample is already a node (the goal, re-drawn by the bias)
            if d > step:
                x_new = nodes[i_near] + (x_rand - nodes[i_near]) * (step / d)
                np.clip(x_new, lower, upper, out=x_new)  # rounding may leave the box
            else:
                x_new = x_rand.copy()
            if not checks.states(x_new[None])[0]:
                continue

            # The k nearest of the new state, ordered by the cost of reaching it through each.
            diff = live - x_new
            dn2 = (diff * diff) @ w
            k = max(k_floor, math.ceil(k_rrt * math.log(count)))
            near = np.argpartition(dn2, k - 1)[:k] if k < count else np.arange(count)
            dn = np.sqrt(dn2[near])
            via = costs[near] + dn
            order = via.argsort(kind="stable")
            near, dn, via = near[order], dn[order], via[order]

            # Choose parent: the cheapest neighbour that sees x_new. The batch form checks the
            # neighbours in cost order, _PARENT_CHUNK at a time, and stops at the first chunk
            # with a valid edge (checking all k at once cost 48 states per iteration on the
            # thumb's problem, measured, most of them for edges no rewire would use), as the
            # single form stops at the first valid edge.
            if checks.batch:
                known = np.full(len(near), -1, dtype=np.int8)  # -1 unchecked, 0 no, 1 yes
                pos = -1
                lo, chunk = 0, _PARENT_CHUNK
                while lo < len(near):
                    hi = min(lo + chunk, len(near))
                    seen = checks.edges(nodes[near[lo:hi]], x_new[None].repeat(hi - lo, axis=0))
                    known[lo:hi] = seen
                    if seen.any():
                        pos = lo + int(seen.argmax())  # the first True: `near` is cost-sorted
                        break
                    lo, chunk = hi, 2 * chunk  # blocked: the rest in ever larger batches
                if pos < 0:
                    continue
            else:
                pos = -1
                for i in range(len(near)):
                    if checks.edge(nodes[near[i]], x_new):
                        pos = i
                        break
                if pos < 0:
                    continue
                known = None
            parent = int(near[pos])
            j = count
            nodes[j] = x_new
            parents[j] = parent
            costs[j] = via[pos]
            children[parent].append(j)
            self.count = count + 1

            # Rewire: neighbours that get cheaper through x_new adopt it as parent. The cheap
            # vectorised test picks the candidates; each is re-tested against its current cost,
            # as an earlier rewire in this loop may already have lowered it (a descendant).
            c_new = costs[j]
            through = c_new + dn
            better = through < costs[near] * (1.0 - _REWIRE_REL_EPS)
            if known is not None:
                # Only the edges a rewire would use are checked, in one batch (symmetric
                # edges: a neighbour's edge to x_new checked above serves its rewire too).
                todo = np.flatnonzero(better & (known < 0))
                if len(todo):
                    known[todo] = checks.edges(
                        x_new[None].repeat(len(todo), axis=0), nodes[near[todo]]
                    )
                better &= known > 0
            for i in better.nonzero()[0]:
                q = int(near[i])
                if not through[i] < costs[q] * (1.0 - _REWIRE_REL_EPS):
                    continue
                if known is None and not checks.edge(x_new, nodes[q]):
                    continue
                children[parents[q]].remove(q)
                parents[q] = j
                children[j].append(q)
                self._shift_subtree(q, through[i] - costs[q])

            if checks.in_goal(x_new):
                self.goal_nodes[self.n_goal] = j
                self.n_goal += 1
                if tfs is None:
                    tfs = clock() - t0
            if self.n_goal:
                # Rewiring may have lowered any goal node's cost, not only the new one's.
                g = self.goal_nodes[: self.n_goal]
                self.best = int(g[costs[g].argmin()])

    def _shift_subtree(self, root: int, delta: float) -> None:
        """Add `delta` to the cost-to-come of `root` and every node below it."""
        costs, children = self.costs, self.children
        stack = [root]
        while stack:
            v = stack.pop()
            costs[v] += delta
            stack.extend(children[v])

    def _tree_path(self, leaf: int) -> np.ndarray:
        chain = []
        v = leaf
        while v >= 0:
            chain.append(v)
            v = int(self.parents[v])
        return self.nodes[chain[::-1]].copy()

    def result(self, reason: Reason, tfs: float | None, shortcut: bool) -> RRTStarResult:
        count = self.count
        tree = RRTStarTree(
            self.nodes[:count].copy(), self.parents[:count].copy(), self.costs[:count].copy()
        )
        if self.best < 0:
            return RRTStarResult(
                None, math.inf, False, self.iterations, count, None, reason, tree, math.inf
            )
        path = self._tree_path(self.best)
        tree_cost = float(self.costs[self.best])
        if shortcut:
            path = _shortcut(path, self.checks)
        cost = path_cost(path, self.problem.metric_weights)
        return RRTStarResult(path, cost, True, self.iterations, count, tfs, reason, tree, tree_cost)


def _shortcut(path: np.ndarray, checks: _Checks) -> np.ndarray:
    """Greedy shortcut: from each kept vertex jump to the farthest later vertex it sees.

    The tree's own edges are valid, so the next vertex is always a fallback; every longer jump
    is checked, so the result stays valid, and it is never longer (triangle inequality).
    """
    m = len(path)
    if m <= 2:
        return path
    keep = [0]
    i = 0
    while i < m - 1:
        j = i + 1
        if i + 2 < m:
            far = np.arange(m - 1, i + 1, -1)  # farthest first
            if checks.batch:
                ok = checks.edges(np.broadcast_to(path[i], (len(far), path.shape[1])), path[far])
                hit = np.flatnonzero(ok)
                if hit.size:
                    j = int(far[hit[0]])
            else:
                for f in far:
                    if checks.edge(path[i], path[f]):
                        j = int(f)
                        break
        keep.append(j)
        i = j
    return path[keep].copy()
