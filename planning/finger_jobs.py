"""One finger's planning job, as the pool's workers (or the planner inline) run it.

Each finger is planned on its own, as the paper has it:

- a curl finger (index..pinky) closes along its one joint; its tree degenerates to that arc,
  and the job's answer is where on it the finger first lands on the object (the closing sweep
  of `planning.closing`, from the open pose), scored with eq. 17;
- the thumb closes along its CMC yaw from a posture (roll, pitch): the job sweeps a grid of
  postures, scores every first touch with eq. 17, and finds collision-free joint-space paths
  from the thumb's current joints to the pre-shapes (each posture, backed off its touch): the
  direct segment for every candidate where it is free (one batched check), then, for the
  best of the rest, the project's RRT* in the thumb's 3-D joint box, with edges checked
  against the same probes.

The job stops at its own budget (`FingerJob.budget_s`) and returns what it has, so a late
finger still answers with its best-so-far; the pool's deadline (a little later) is only for a
worker that hangs.

`warm_worker` is the pool's initializer: it loads the hand model and builds every finger's
probes and IK tables once per worker process.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from config.schema import RRTStarSettings, ScoringWeights
from planning import ik
from planning.closing import ContactWorld, FingerProbes, Stop, finger_probes, probe_points, sweep
from planning.grasp_problem import GraspProblem
from planning.grasp_types import readonly
from planning.hand_model import HandModel
from planning.rim import below_rim
from planning.rrt_star import RRTStarProblem, interpolating_edges_valid, plan
from planning.scoring import score_candidates

THUMB = "thumb"
CURL_FINGERS = ("index", "middle", "ring", "pinky")
# A curl finger's note when its links meet the target or the environment at its open pose.
OPEN_BLOCKED = "its links touch something even fully open"
# The thumb closes along its CMC yaw; roll and pitch set the posture it closes in.
THUMB_CLOSING_JOINT = 1
# Edge checks of the thumb's path every this many radians (about 1.5 mm at the tip).
THUMB_EDGE_RESOLUTION_RAD = 0.02
# The thumb's RRT* steers at most this far per step (its box is about 2.3 rad across).
THUMB_STEP_RAD = 0.25
# A thumb resting on the object (a failed closing) backs off along its closing joint, in steps
# of this, at most this far, before its path is planned.
THUMB_BACK_OFF_STEP_RAD = 0.05
THUMB_BACK_OFF_MAX_RAD = 0.6
# One thumb candidate's RRT* in the job gets at most this share of its budget (the last
# candidate excepted): a pre-shape the thumb reaches only around the object can fill the
# tree's nodes without a path, and the next candidate may have one.
THUMB_SEARCH_SHARE = 0.4


@dataclass(frozen=True)
class JobParams:
    """What a finger job needs from the settings (picklable, small)."""

    touch_tolerance_m: float
    clearance_margin_m: float
    weights: ScoringWeights
    rrt: RRTStarSettings
    preshape_backoff_rad: float
    thumb_roll_steps: int
    thumb_pitch_steps: int
    max_candidates: int
    # The wrist fixed: a curl finger open where it is now may rest on the target this deep
    # (`closing.sweep`); 0 with a planned wrist (the hand will be elsewhere).
    resting_overlap_m: float = 0.0
    resting_tolerance_rad: float = 0.0  # "where it is now": its closing joint this near open
    # A touch less than rim_depth_m below the target's top within rim_radius_m of it is on
    # the top edge, and is no candidate (`planning.rim`); 0: every touch is.
    rim_depth_m: float = 0.0
    rim_radius_m: float = 0.0


@dataclass(frozen=True)
class FingerJob:
    finger: str
    problem: GraspProblem
    q_start: np.ndarray
    params: JobParams
    budget_s: float
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Candidate:
    """One way the finger can take part: its joints at the touch (q_grasp, 7 actuated, only
    this finger's differing from the posture) and at its pre-shape, the stop, eq. 17."""

    finger: str
    q_grasp: np.ndarray
    q_preshape: np.ndarray
    stop: Stop
    score: float
    terms: dict[str, float]
    path: np.ndarray | None = None  # thumb: (k, 3) joint path from its start to q_preshape;
    # None where its direct segment is blocked (or was not checked: no time) and the job did
    # not search it (enough others had a path, or no time), for the selection to search
    direct_checked: bool = False  # thumb: its direct segment was checked (path None: blocked)


@dataclass(frozen=True, eq=False)
class FingerOutcome:
    """A job's answer: candidates best first (empty when the finger cannot touch; `note` says
    why), how long it took, whether its budget ran out before it was done."""

    finger: str
    candidates: tuple[Candidate, ...]
    elapsed_ms: float
    late: bool
    note: str = ""


@dataclass
class WorkerState:
    """What a worker keeps between jobs: the model, the probes, the last problem's scenes."""

    model: HandModel
    probes: dict[str, FingerProbes]
    world_key: str = ""
    world: ContactWorld | None = None

    def world_for(self, problem: GraspProblem) -> ContactWorld:
        if self.world is None or self.world_key != problem.key:
            self.world = problem.contact_world(self.model)
            self.world_key = problem.key
        return self.world


def worker_state(model: HandModel) -> WorkerState:
    return WorkerState(model, {f: finger_probes(model, f) for f in model.fingers})


def warm_worker(
    urdf: Path | str, side: str, warm_centre: tuple[float, float, float] | None = None
) -> WorkerState:
    """The pool initializer: the hand model, its probes and its IK tables, loaded once; with
    `warm_centre` (hand frame) it also plans every finger once on a cylinder there, so that
    the first real plan does not pay for first calls (measured: a cold worker's first thumb
    job took 40 ms against 10 ms warm)."""
    model = HandModel.from_urdf(urdf, side)
    ik.prepare(model)
    state = worker_state(model)
    if warm_centre is not None:
        problem = warm_up_problem(np.asarray(warm_centre, dtype=np.float64))
        params = JobParams(
            touch_tolerance_m=0.003,
            clearance_margin_m=0.005,
            weights=ScoringWeights(alpha=100.0, beta=0.5, gamma=1.0, w_theta=0.0),
            rrt=RRTStarSettings(
                goal_bias=0.1, step_m=0.01, rewire_k=10, max_nodes=50, seed=0, improve_ms=5.0
            ),
            preshape_backoff_rad=0.35,
            thumb_roll_steps=3,
            thumb_pitch_steps=2,
            max_candidates=2,
        )
        for finger in (THUMB, *CURL_FINGERS):
            run_finger_job(state, FingerJob(finger, problem, model.neutral(), params, 1.0))
    return state


def warm_up_problem(centre: np.ndarray) -> GraspProblem:
    """A 28 mm-radius, 120 mm cylinder standing along hand y at `centre`, seen whole."""
    from perception.bvh import BVH
    from perception.types import Primitive

    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    prim = Primitive("cylinder", centre, axes, {"radius_m": 0.028, "height_m": 0.12}, 0.0)
    from planning.fallback import primitive_surface

    points, normals = primitive_surface(prim, 0.006)
    return GraspProblem(
        key="warm-up",
        points=readonly(points),
        normals=readonly(normals),
        bvh=BVH.build(points, 16),
        primitive=prim,
        obstacles=(),
        plane=None,
        camera_origin=readonly(centre + np.array([0.2, 0.0, 0.0])),
        grasp_T_hand=readonly(np.eye(4)),
        leaf_size=16,
        point_radius_m=0.0015,
    )


def run_finger_job(
    state: WorkerState, job: FingerJob, clock: Callable[[], float] = time.perf_counter
) -> FingerOutcome:
    """Plan one finger (module docstring)."""
    t0 = clock()
    deadline = t0 + job.budget_s
    world = state.world_for(job.problem)
    if job.finger == THUMB:
        cands, late, note = _thumb(state, job, world, deadline, clock)
    elif job.finger in CURL_FINGERS:
        cands, note = _curl(state, job, world)
        late = clock() > deadline
    else:
        raise ValueError(f"unknown finger {job.finger!r}")
    return FingerOutcome(job.finger, tuple(cands), (clock() - t0) * 1e3, late, note)


def _score(job: FingerJob, stops: list[Stop], q_pre: list[np.ndarray]) -> list[Candidate]:
    """Eq. 17 for touching stops: d_min from the finger's contact point to the perceived
    points, phi from the contact normal and the contact point's motion, kappa from the camera
    ray and the finger's clearance to the environment."""
    if not stops:
        return []
    p = job.problem
    terms = score_candidates(
        np.array([s.probe_hand for s in stops]),
        np.array([s.approach_hand for s in stops]),
        p.bvh,
        p.normals,
        p.camera_origin,
        [],
        np.array([s.env_gap_m for s in stops]),
        job.params.weights,
        job.params.clearance_margin_m,
    )
    out = []
    for i, (s, qp) in enumerate(zip(stops, q_pre, strict=True)):
        row = {f.name: float(getattr(terms, f.name)[i]) for f in fields(terms)}
        row.pop("nearest_index")
        out.append(Candidate(s.finger, s.q_act, readonly(qp), s, float(terms.score[i]), row))
    out.sort(key=lambda c: (-c.score, c.stop.gap_m))
    return out


def _below_rim(job: FingerJob, stops: list[Stop]) -> np.ndarray:
    """(len(stops),) bool: the stop's contact lies below the target's top edge."""
    p, prm = job.problem, job.params
    return below_rim(
        p.points,
        None if p.plane is None else p.plane.normal,
        np.array([s.contact_hand for s in stops]),
        prm.rim_depth_m,
        prm.rim_radius_m,
    )


def _preshape(model: HandModel, q: np.ndarray, joint: int, backoff: float) -> np.ndarray:
    out = np.array(q, dtype=np.float64)
    out[joint] = max(float(model.lower_act[joint]), out[joint] - backoff)
    return out


def _curl(state: WorkerState, job: FingerJob, world: ContactWorld) -> tuple[list[Candidate], str]:
    model = state.model
    (j,) = model.fingers[job.finger].actuated_index
    posture = np.array(job.q_start, dtype=np.float64)
    open_now = abs(posture[j] - model.lower_act[j]) <= job.params.resting_tolerance_rad
    posture[j] = model.lower_act[j]

    def close_from(start: np.ndarray, resting: bool) -> Stop | None:
        (stop,) = sweep(
            model,
            state.probes[job.finger],
            start[None],
            j,
            world,
            job.problem.normal_at,
            job.params.touch_tolerance_m,
            resting_overlap_m=job.params.resting_overlap_m if resting else 0.0,
        )
        return stop

    stop = close_from(posture, open_now)
    floor = float(model.lower_act[j])
    if stop is None and job.params.resting_overlap_m > 0.0 and not open_now:
        # The wrist fixed and the finger part-closed (a replan after an approach was cut
        # short, random_urdfs/641): the target model's unseen side may reach where the open
        # finger would be, but the object cannot be where the finger is, so it closes from
        # there, and its pre-shape does not open it past there.
        floor = float(job.q_start[j])
        posture[j] = floor
        stop = close_from(posture, True)
    if stop is None:
        return [], OPEN_BLOCKED
    if not stop.touched:
        if stop.blocked_by == "environment":
            return [], "it meets an obstacle or the table before the object"
        return [], f"it closes fully without reaching the object ({stop.gap_m * 1e3:.0f} mm short)"
    if not _below_rim(job, [stop])[0]:
        return [], "it lands on the object's top edge"
    q_pre = _preshape(model, stop.q_act, j, job.params.preshape_backoff_rad)
    q_pre[j] = max(q_pre[j], floor)
    return _score(job, [stop], [q_pre]), ""


def thumb_postures(model: HandModel, q_start: np.ndarray, roll_steps: int, pitch_steps: int):
    """The grid of thumb postures (roll x pitch, yaw open), other joints as q_start."""
    rolls = np.linspace(model.lower_act[0], model.upper_act[0], roll_steps)
    pitches = np.linspace(model.lower_act[2], model.upper_act[2], pitch_steps)
    grid = np.tile(np.asarray(q_start, dtype=np.float64), (roll_steps * pitch_steps, 1))
    grid[:, 0] = np.repeat(rolls, pitch_steps)
    grid[:, 2] = np.tile(pitches, roll_steps)
    grid[:, THUMB_CLOSING_JOINT] = model.lower_act[THUMB_CLOSING_JOINT]
    return grid


def thumb_valid(
    model: HandModel, probes: FingerProbes, world: ContactWorld, q_template: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """(m, 3) thumb joints -> (m,) True where no thumb link touches the target or the
    environment (the other joints as q_template)."""
    idx = np.array(model.fingers[THUMB].actuated_index)

    def valid(states: np.ndarray) -> np.ndarray:
        pts = _thumb_probe_points(model, probes, q_template, idx, states)
        return (world.target_gaps(pts, probes.radius) > 0.0) & (
            world.environment_gaps(pts, probes.radius) > 0.0
        )

    return valid


def _thumb_probe_points(
    model: HandModel,
    probes: FingerProbes,
    q_template: np.ndarray,
    idx: np.ndarray,
    states: np.ndarray,
) -> np.ndarray:
    """(k, m, 3) the thumb's probes at (k, 3) thumb joints (actuated columns `idx`), the
    other joints as q_template."""
    states = np.atleast_2d(states)
    qs = np.tile(q_template, (len(states), 1))
    qs[:, idx] = states
    return probe_points(model, probes, qs)


def thumb_probe_gaps(
    model: HandModel, probes: FingerProbes, world: ContactWorld, q_template: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """(k, 3) thumb joints -> (k, m) each of the thumb's m probes' gap to the target or the
    environment (`ContactWorld.probe_gaps`: <= 0 touches, -radius inside a part), the other
    joints as q_template."""
    idx = np.array(model.fingers[THUMB].actuated_index)

    def gaps(states: np.ndarray) -> np.ndarray:
        pts = _thumb_probe_points(model, probes, q_template, idx, states)
        return world.probe_gaps(pts, probes.radius)

    return gaps


def thumb_problem(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    q_goal: np.ndarray,
) -> RRTStarProblem:
    """The thumb's path query as RRT* sees it: its 3-D joint box, from q_start's thumb joints
    to q_goal's, states valid by `thumb_valid`, edges checked every
    THUMB_EDGE_RESOLUTION_RAD (the other joints as q_start)."""
    idx = np.array(model.fingers[THUMB].actuated_index)
    valid = thumb_valid(model, probes, world, np.asarray(q_start, dtype=np.float64))
    return RRTStarProblem(
        start=np.asarray(q_start, dtype=np.float64)[idx],
        lower=model.lower_act[idx],
        upper=model.upper_act[idx],
        state_valid=valid,
        goal=np.asarray(q_goal, dtype=np.float64)[idx],
        # RRT* asks edges only between states it found valid (`thumb_path` and
        # `direct_thumb_paths` check the ends).
        edges_valid=interpolating_edges_valid(valid, THUMB_EDGE_RESOLUTION_RAD, check_ends=False),
    )


def thumb_rrt_settings(rrt: RRTStarSettings, seed: int) -> RRTStarSettings:
    """The configured RRT* with the thumb's steering range (radians) and the given seed."""
    return dataclasses.replace(rrt, step_m=max(rrt.step_m, THUMB_STEP_RAD), seed=seed)


def _free_start(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    problem: RRTStarProblem,
    clear_m: float,
) -> tuple[np.ndarray | None, bool, str]:
    """Where the thumb's path may start: (its joints now, False), or, when it rests on the
    object after a failed closing or a halted approach, (backed off, True: its closing joint
    opened the way it came, else the nearest move of its joints that only comes out of what
    it touches to `clear_m` off it, `thumb_back_out`); (None, False, why) when none is free."""
    start = problem.start
    if bool(problem.state_valid(start[None])[0]):
        return start, False, ""
    closing = list(model.fingers[THUMB].actuated_index).index(THUMB_CLOSING_JOINT)
    backed_off = thumb_back_off(problem, closing, model.lower_act[THUMB_CLOSING_JOINT])
    if backed_off is None:
        backed_off = _backed_out(model, probes, world, q_start, problem, clear_m)
    if backed_off is None:
        why = "the thumb touches something at its current joints, and no move of them within "
        return None, False, f"{why}{THUMB_BACK_OFF_MAX_RAD:.1f} rad comes out of it"
    return backed_off, True, ""


# The thumb's back-out from one start in one world, kept for the path queries that share
# both within one process: the thumb job's per candidate and its direct batch (in a pool
# worker), or the selection's `path_for` searches (in the planner's process). A search of the
# whole lattice costs 6-13 ms. Weak keys: an entry goes with its world. Planning runs one
# query at a time per process; the memo is not for threads.
_BACK_OUTS: weakref.WeakKeyDictionary[ContactWorld, dict[tuple[bytes, float], np.ndarray | None]]
_BACK_OUTS = weakref.WeakKeyDictionary()


def _backed_out(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    problem: RRTStarProblem,
    clear_m: float,
) -> np.ndarray | None:
    """`thumb_back_out` from q_start's thumb joints in `world`, computed once per start (a
    process has one hand model and one set of probes, so the world and the start decide)."""
    q = np.asarray(q_start, dtype=np.float64)
    memo = _BACK_OUTS.setdefault(world, {})
    key = (q.tobytes(), float(clear_m))
    if key not in memo:
        gaps = thumb_probe_gaps(model, probes, world, q)
        out = thumb_back_out(
            gaps, -np.asarray(probes.radius), problem.start, problem.lower, problem.upper, clear_m
        )
        memo[key] = None if out is None else readonly(out)
    return memo[key]


def _path_from(here: np.ndarray, backed_off: bool, path: np.ndarray) -> np.ndarray:
    """A path that begins at its free start: from where the thumb is (`here`) when that
    start was backed off."""
    return np.vstack([here, path]) if backed_off else path


def thumb_path(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    rrt: RRTStarSettings,
    budget_s: float,
    seed: int,
    clock: Callable[[], float] = time.perf_counter,
    *,
    clear_m: float,
) -> tuple[np.ndarray | None, str]:
    """A collision-free thumb path (k, 3) from q_start's thumb joints to q_goal's: the direct
    segment when it is free, else RRT* within budget_s; (None, why) when there is none. A
    thumb that touches something at q_start first backs off (`_free_start`; `clear_m`, the
    touch tolerance, is how clear a back-out leaves it)."""
    problem = thumb_problem(model, probes, world, q_start, q_goal)
    here, goal = problem.start, problem.goal
    assert problem.edges_valid is not None and goal is not None
    if not bool(problem.state_valid(goal[None])[0]):
        return None, "the thumb's pre-shape touches something"
    start, backed_off, why = _free_start(model, probes, world, q_start, problem, clear_m)
    if start is None:
        return None, why
    if backed_off:
        problem = dataclasses.replace(problem, start=start)
    if problem.edges_valid(start[None], goal[None])[0]:
        return _path_from(here, backed_off, np.stack([start, goal])), ""
    if budget_s <= 0.0:
        return None, "no time left for the thumb's RRT*"
    result = plan(
        problem,
        thumb_rrt_settings(rrt, seed),
        budget_s=budget_s,
        clock=clock,
        improve_s=rrt.improve_ms / 1e3,
    )
    if not result.solved or result.path is None:
        return None, f"RRT* found no thumb path ({result.reason})"
    return _path_from(here, backed_off, np.array(result.path)), ""


def direct_thumb_paths(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    q_goals: Sequence[np.ndarray],
    *,
    clear_m: float,
) -> list[np.ndarray | None]:
    """Per goal (7 actuated joints each), the path `thumb_path` answers without a search: the
    direct segment from the thumb's free start to the goal's thumb joints when the goal and
    the segment are free, else None. One batched edge check for all the goals: a blocked
    segment costs a few bisection rounds here, where one unreachable pre-shape's RRT* spends
    its whole share of the budget."""
    if not len(q_goals):
        return []
    idx = np.array(model.fingers[THUMB].actuated_index)
    goals = np.stack([np.asarray(q, dtype=np.float64)[idx] for q in q_goals])
    problem = thumb_problem(model, probes, world, q_start, q_goals[0])
    assert problem.edges_valid is not None
    here = problem.start
    start, backed_off, _ = _free_start(model, probes, world, q_start, problem, clear_m)
    out: list[np.ndarray | None] = [None] * len(goals)
    if start is None:
        return out
    ok = np.flatnonzero(problem.state_valid(goals))
    if len(ok) == 0:
        return out
    free = problem.edges_valid(np.repeat(start[None], len(ok), axis=0), goals[ok])
    for i in ok[np.asarray(free, dtype=bool)]:
        out[i] = _path_from(here, backed_off, np.stack([start, goals[i]]))
    return out


def thumb_back_off(problem: RRTStarProblem, closing: int, lower: float) -> np.ndarray | None:
    """The first free thumb state (3,) from the start with its closing joint (coordinate
    `closing`) opened in THUMB_BACK_OFF_STEP_RAD steps, at most THUMB_BACK_OFF_MAX_RAD and
    not past `lower`; None when there is none."""
    start = np.asarray(problem.start, dtype=np.float64)
    steps = round(THUMB_BACK_OFF_MAX_RAD / THUMB_BACK_OFF_STEP_RAD)
    opened = start[closing] - THUMB_BACK_OFF_STEP_RAD * np.arange(1, steps + 1)
    states = np.repeat(start[None], steps, axis=0)
    states[:, closing] = np.maximum(opened, lower)
    ok = np.flatnonzero(problem.state_valid(states))
    return None if len(ok) == 0 else states[ok[0]]


def _back_out_moves() -> np.ndarray:
    """(k, 3) joint moves of the thumb: every direction of {-1, 0, 1}^3 in
    THUMB_BACK_OFF_STEP_RAD steps per joint, up to THUMB_BACK_OFF_MAX_RAD."""
    dirs = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], dtype=float)
    steps = THUMB_BACK_OFF_STEP_RAD * np.arange(
        1, round(THUMB_BACK_OFF_MAX_RAD / THUMB_BACK_OFF_STEP_RAD) + 1
    )
    return (steps[:, None, None] * dirs[None]).reshape(-1, 3)


_BACK_OUT_MOVES = _back_out_moves()
# Ends checked per gap batch, nearest first: the nearest few usually hold the answer, and the
# whole lattice costs 6 ms of gaps.
_BACK_OUT_CHUNK = 26
# How much deeper than its shallowest so far a touching probe may read along a back-out (the
# gaps' arithmetic, not a touch).
_BACK_OUT_SLACK_M = 1e-5


def comes_out(gaps: np.ndarray, floor: np.ndarray, slack_m: float = _BACK_OUT_SLACK_M) -> bool:
    """Whether probe gaps (k, m) along a move, its start first, only come out of what they
    touch: a probe once free stays free (so one free at the start never touches), and before
    that it never reads deeper than its shallowest so far, nor at its `floor` (m,), the -radius
    a probe reads anywhere inside a part, where depth cannot be told."""
    free = gaps > 0.0
    out = np.maximum.accumulate(free, axis=0)
    shallowest = np.maximum.accumulate(gaps, axis=0)
    rising = (gaps >= shallowest - slack_m) & (gaps > floor[None, :] + 1e-9)
    return bool(np.all(np.where(out, free, rising)))


def thumb_back_out(
    gaps: Callable[[np.ndarray], np.ndarray],
    floor: np.ndarray,
    start: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    clear_m: float,
) -> np.ndarray | None:
    """The nearest thumb state (3,), in joint distance, that a straight move from `start`
    reaches clear of everything by more than `clear_m`, coming out of what it touches
    (`comes_out`, probe by probe on the move's states THUMB_EDGE_RESOLUTION_RAD apart;
    `gaps`: (k, 3) states -> (k, m) probe gaps, `floor` (m,) their reading inside a part).
    The moves are the lattice's, up to THUMB_BACK_OFF_MAX_RAD per joint, clipped to the
    joint limits. None when none does. The clearance is the planner's touch tolerance: a
    thumb backed out only just free of the perceived surface touched the object again on its
    way (random_urdfs/641 #8)."""
    start = np.asarray(start, dtype=np.float64)
    ends = np.unique(np.clip(start + _BACK_OUT_MOVES, lower, upper), axis=0)
    dist = np.linalg.norm(ends - start, axis=1)
    keep = dist > 0.0
    ends = ends[keep][np.argsort(dist[keep], kind="stable")]
    for k in range(0, len(ends), _BACK_OUT_CHUNK):
        batch = ends[k : k + _BACK_OUT_CHUNK]
        for end in batch[gaps(batch).min(axis=1) > clear_m]:
            pieces = max(
                1, math.ceil(float(np.linalg.norm(end - start)) / THUMB_EDGE_RESOLUTION_RAD)
            )
            along = start + np.linspace(0.0, 1.0, pieces + 1)[:, None] * (end - start)
            if comes_out(gaps(along), floor):
                return end
    return None


def _thumb(
    state: WorkerState,
    job: FingerJob,
    world: ContactWorld,
    deadline: float,
    clock: Callable[[], float],
) -> tuple[list[Candidate], bool, str]:
    model, prm = state.model, job.params
    probes = state.probes[THUMB]
    postures = thumb_postures(model, job.q_start, prm.thumb_roll_steps, prm.thumb_pitch_steps)
    stops = sweep(
        model,
        probes,
        postures,
        THUMB_CLOSING_JOINT,
        world,
        job.problem.normal_at,
        prm.touch_tolerance_m,
        coarse_samples=24,
    )
    touching = [s for s in stops if s is not None and s.touched]
    if not touching:
        blocked = sum(s is None for s in stops)
        return (
            [],
            clock() > deadline,
            (f"no thumb posture lands on the object ({blocked} of {len(stops)} start in contact)"),
        )
    keep = _below_rim(job, touching)
    if not keep.any():
        return [], clock() > deadline, "every thumb posture lands on the object's top edge"
    touching = [s for s, k in zip(touching, keep, strict=True) if k]
    q_pre = [
        _preshape(model, s.q_act, THUMB_CLOSING_JOINT, prm.preshape_backoff_rad) for s in touching
    ]
    ranked = _score(job, touching, q_pre)
    # Every candidate whose direct segment is free gets it first (one batched check); then,
    # while fewer than `max_candidates` have a path and time lasts, the best of the rest are
    # searched. Searched in rank order alone, two or three pre-shapes behind the object (a
    # bar's far side) spent the whole budget in RRT* and left free ones unchecked.
    if clock() < deadline:
        ranked = _with_direct(
            model, probes, world, job.q_start, ranked, clear_m=prm.touch_tolerance_m
        )
    with_path = sum(c.path is not None for c in ranked)
    # The rest come back without a path (None), for the selection to search should it come
    # to them (`path_for`).
    out: list[Candidate] = []
    notes: list[str] = []
    late = False
    for k, cand in enumerate(ranked):
        if cand.path is not None or with_path >= prm.max_candidates or late:
            out.append(cand)
            continue
        left = deadline - clock()
        if left <= 0.0:
            late = True
            out.append(cand)
            continue
        share = left if k == len(ranked) - 1 else min(left, THUMB_SEARCH_SHARE * job.budget_s)
        path, why = thumb_path(
            model,
            probes,
            world,
            job.q_start,
            cand.q_preshape,
            prm.rrt,
            share,
            job.seed + k,
            clock,
            clear_m=prm.touch_tolerance_m,
        )
        if path is None:
            notes.append(why)
            continue
        with_path += 1
        out.append(dataclasses.replace(cand, path=readonly(path)))
    note = "" if with_path else "; ".join(dict.fromkeys(notes)) or "no time for a thumb path"
    return out, late, note


def _with_direct(
    model: HandModel,
    probes: FingerProbes,
    world: ContactWorld,
    q_start: np.ndarray,
    cands: Sequence[Candidate],
    *,
    clear_m: float,
) -> list[Candidate]:
    """`cands`, each marked `direct_checked`, with its direct segment as its path where the
    segment is free (one `direct_thumb_paths` batch)."""
    direct = direct_thumb_paths(
        model, probes, world, q_start, [c.q_preshape for c in cands], clear_m=clear_m
    )
    return [
        dataclasses.replace(c, path=c.path if p is None else readonly(p), direct_checked=True)
        for c, p in zip(cands, direct, strict=True)
    ]


def with_direct_paths(
    state: WorkerState, job: FingerJob, cands: Sequence[Candidate]
) -> list[Candidate]:
    """`cands` in their order, those without a path whose direct segment nobody checked
    (the thumb's job ran out of time in its sweep) checked now, in one batch in `job`'s
    problem: a free one gets the segment as its path. The selection does this before it
    searches any: searched one by one, the first blocked candidate's RRT* could spend what
    was left of the plan's budget, and the free ones after it went unchecked (traced on a
    relaxed replan of random_urdfs/641, whose 72-posture sweep had spent the job's budget)."""
    todo = [k for k, c in enumerate(cands) if c.path is None and not c.direct_checked]
    out = list(cands)
    if not todo:
        return out
    checked = _with_direct(
        state.model,
        state.probes[THUMB],
        state.world_for(job.problem),
        job.q_start,
        [cands[k] for k in todo],
        clear_m=job.params.touch_tolerance_m,
    )
    for k, c in zip(todo, checked, strict=True):
        out[k] = c
    return out


def path_for(
    state: WorkerState,
    job: FingerJob,
    cand: Candidate,
    budget_s: float,
    clock: Callable[[], float] = time.perf_counter,
) -> Candidate | None:
    """`cand` with its thumb path planned now (itself when it has one); None when no path
    is found in budget_s."""
    if cand.path is not None:
        return cand
    world = state.world_for(job.problem)
    path, _ = thumb_path(
        state.model,
        state.probes[THUMB],
        world,
        job.q_start,
        cand.q_preshape,
        job.params.rrt,
        budget_s,
        job.seed,
        clock,
        clear_m=job.params.touch_tolerance_m,
    )
    return None if path is None else dataclasses.replace(cand, path=readonly(path))
