"""The grasp planner: a scene model and the hand's joints in, a `GraspPlan` or a typed
`PlanFailure` out (`planning.grasp_types`).

The flow, each stage timed:

1. **Wrist goal** (`planning.wrist.grasp_pose`): the hand pose that puts the object in the grasp
   region. With the wrist `fixed` (a worn prosthesis: the person holds the arm) the fingers are
   planned from where the hand is; an object farther than `max_reach_offset_m` from that pose,
   or one farther than `reach_tolerance_m` that no grasp is found for, is `OutOfReach`, with
   the offset that would make it reachable. With the wrist `planned` the
   fingers are planned in the grasp frame and the wrist's path there comes last (step 5).
2. **Per-finger planning** (`planning.finger_jobs`): one job per finger, each with its own
   deadline, in the pool's spawned workers (or inline without a pool). A finger whose job
   crashed, hung or raised is re-planned here against the fitted primitive, or the
   mirror-completed points when none fits (the shape-based fallback for that finger), and the
   plan says so.
3. **Whole-hand selection**: the thumb's candidates in eq. 17 order, kept only when their
   contact normal opposes the curl fingers' mean contact normal within
   `opposition_max_angle_deg` (a grasp needs its thumb against its fingers), those whose grip
   hangs the object first (`hanging_first`: its centre not above the grip's), and before
   both those that do not press the object down onto its support (`pressing_last`); then the
   inter-finger separation heuristic (contacts at least `finger_separation_m` apart) and a
   consistency pass with FCL on the whole hand (self-collision; no link in anything but the
   touching fingers on the target, and, the wrist fixed, the palm and the open fingers that
   do not move (`_resting`); the pre-shape free; the trajectories' sampled states free).
   A conflict drops the curl finger involved (it stays open) while enough remain, else the
   next thumb candidate is tried: constrained re-sampling, at most `max_combinations` sets.
4. **Fallback**: no consistent set in budget, or relaxation level 2 (fallback first): the
   shape-based power or precision grasp of `planning.fallback`, checked the same way.
5. **Trajectories** (Ruckig, rest-to-rest segments, no intermediate waypoints of Ruckig's own):
   start -> the thumb's path -> pre-shape, and pre-shape -> grasp; then, for a planned wrist,
   the wrist path to the pre-grasp and grasp poses with the hand in its pre-shape
   (`planning.wrist.plan_wrist_path`).

Budgets: the fingers share `budgets.finger_plan_ms` each and the plan `budgets.hand_plan_ms`
(plus `wrist_plan_ms` for a planned wrist), both `relaxed_plan_scale` times longer for a replan
at relaxation 1 or 2, whose thumb grid is larger; a plan with nothing usable when its budget is
spent is `PlanningTimeout`.

Not thread-safe (one hand model); one planner per process.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from config.schema import PlanningSettings
from perception.types import ObjectModel, Plane, Primitive, SceneModel
from planning import side_reach
from planning.closing import close_limits
from planning.collision import PALM, TARGET, TARGET_PRIMITIVE, CollisionScene, plane_to_hand
from planning.completion import completed_extent
from planning.fallback import FallbackGrasp, fallback_grasp, shape_problem
from planning.finger_jobs import (
    CURL_FINGERS,
    OPEN_BLOCKED,
    THUMB,
    THUMB_CLOSING_JOINT,
    Candidate,
    FingerJob,
    FingerOutcome,
    JobParams,
    path_for,
    run_finger_job,
    with_direct_paths,
    worker_state,
)
from planning.grasp_problem import GraspProblem, conservative_primitive, problem_from_scene
from planning.grasp_types import (
    FingerPlan,
    GraspPlan,
    NoFeasibleGrasp,
    NoObjectModel,
    OutOfReach,
    PlanFailure,
    PlanningTimeout,
    PlanRequest,
    PlanResult,
    readonly,
)
from planning.hand_model import HandModel
from planning.pool import WorkerPool
from planning.rim import below_rim
from planning.trajectory import JointTrajectory, TrajectoryError, plan_segments
from planning.wrist import grasp_pose, palm_front_x, plan_wrist_path

DEFAULT_REQUEST = PlanRequest()
FINGER_ORDER = (THUMB, *CURL_FINGERS)  # the thumb's job is the longest: it goes first
_TRAJECTORY_CHECKS = 8  # sampled states per trajectory in the consistency pass
_TARGET_PARTS = frozenset({TARGET, TARGET_PRIMITIVE})

JobFn = Callable[..., FingerOutcome]
"""(state, job[, clock]) -> outcome: `run_finger_job` or a stand-in with its signature. The
pool calls it as (state, job) in a worker; inline it also gets the planner's clock."""


@dataclass(frozen=True)
class _Tolerances:
    """The selection's bounds at one relaxation level."""

    touch_m: float
    separation_m: float
    min_curl: int
    opposition_cos: float
    reach_m: float
    max_reach_m: float
    roll_steps: int
    pitch_steps: int


def tolerances(settings: PlanningSettings, relaxation: int) -> _Tolerances:
    g = settings.params.grasp
    s = g.relaxed_scale if relaxation >= 1 else 1.0
    angle = min(math.radians(g.opposition_max_angle_deg) * s, math.pi / 2)
    return _Tolerances(
        touch_m=g.touch_tolerance_m * s,
        separation_m=settings.params.finger_separation_m / s,
        min_curl=max(1, g.min_curl_contacts - (1 if relaxation >= 1 else 0)),
        opposition_cos=math.cos(angle),
        reach_m=g.reach_tolerance_m * s,
        max_reach_m=g.max_reach_offset_m * s,
        roll_steps=max(1, round(g.thumb_roll_steps * s)),
        pitch_steps=max(1, round(g.thumb_pitch_steps * s)),
    )


@dataclass(frozen=True, eq=False)
class _Choice:
    """A consistent set: the candidate per finger (None: open), its kind, the joint targets."""

    mode: str
    chosen: Mapping[str, Candidate | None]
    sources: Mapping[str, str]
    q_preshape: np.ndarray
    q_grasp: np.ndarray
    preshape_trajectory: JointTrajectory
    close_trajectory: JointTrajectory
    waypoints: np.ndarray
    notes: tuple[str, ...]


class GraspPlanner:
    """Plans grasps for one hand (`plan`). With a `pool` (a `WorkerPool` whose initializer is
    `planning.finger_jobs.warm_worker`) the fingers run in parallel in its workers; without
    one, inline. `job_fn` is the finger job (replaceable to test crashes and hangs).
    leaf_size and point_radius_m describe perception's output: its BVH leaf size and half its
    voxel size (`perception.bvh_leaf_size`, `perception.voxel_size_m / 2`)."""

    def __init__(
        self,
        settings: PlanningSettings,
        *,
        model: HandModel | None = None,
        pool: WorkerPool | None = None,
        job_fn: JobFn = run_finger_job,
        clock: Callable[[], float] = time.perf_counter,
        leaf_size: int = 16,
        point_radius_m: float = 0.0,
    ) -> None:
        self.settings = settings
        self.model = model or HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
        self._state = worker_state(self.model)
        self._pool = pool
        self._job_fn = job_fn
        self._clock = clock
        self._leaf_size = int(leaf_size)
        self._palm_front_x = palm_front_x(self.model)
        self._point_radius_m = float(point_radius_m)
        self._approach = False  # the request's wrist moves (set per plan)
        self._stay: set[str] = set()  # curl fingers that stay where they are unused (per plan)
        # `_on_target` at the start joints, per collision scene (per plan)
        self._on_target_at_start: dict[tuple[int, bytes], frozenset[str]] = {}
        self._thumb_edge_cache: dict[bytes, bool] = {}
        # Per plan: why the selection and the fallback found no set (for the answer).
        self._why_not: dict[str, str] = {}

    # --- the whole plan --------------------------------------------------------------------

    def plan(
        self,
        scene: SceneModel | None,
        q_start: np.ndarray,
        request: PlanRequest = DEFAULT_REQUEST,
    ) -> PlanResult:
        """Plan a grasp of the scene's target from the hand's current joints q_start (7,
        `config.o7.ACTUATED_JOINTS` order). Raises ValueError for a malformed q_start (wrong
        shape, NaN, outside the joint limits); every other problem is a PlanFailure."""
        t0 = self._clock()
        timings: dict[str, float] = {}
        q0 = self._checked_start(q_start)
        if scene is None or scene.target is None:
            failure = None if scene is None or scene.failure is None else scene.failure.value
            why = "no scene model" if scene is None else (scene.reason or "no target found")
            return NoObjectModel(
                f"nothing to grasp: {why}; point the camera at the object and try again",
                {"total": 0.0},
                perception_failure=failure,
            )
        s = self.settings
        tol = tolerances(s, request.relaxation)
        self._approach = request.wrist == "planned"
        self._stay = set()
        self._on_target_at_start = {}
        # A replan searches a larger thumb grid (`tolerances`), and has the time for it.
        scale = s.budgets.relaxed_plan_scale if request.relaxation >= 1 else 1.0
        budget_s = (
            s.budgets.hand_plan_ms * scale
            + (s.budgets.wrist_plan_ms if request.wrist == "planned" else 0.0)
        ) / 1e3
        deadline = t0 + budget_s

        def mark(stage: str, since: float) -> float:
            now = self._clock()
            timings[stage] = (now - since) * 1e3
            return now

        plane_hand = None
        if scene.support_plane_cam is not None:
            plane_hand = plane_to_hand(scene.support_plane_cam, scene.hand_T_cam)
        # The grasp pose is chosen for the envelope the fingers must respect, so that a box
        # deeper than perception's prior guessed cannot end up inside the palm. A fixed hand
        # bounds that envelope where it is (the object cannot reach into it): unbounded, a
        # box's unseen back, reaching through the palm, drew the object's centre toward the
        # hand, and the out_of_reach advice sent the person the wrong way by centimetres.
        envelope = conservative_primitive(
            scene.target.primitive_hand,
            scene.hand_T_cam[:3, 3],
            self._grow_m(scene.target.primitive_hand),
            s.params.grasp.unseen_depth_m,
            self._palm_front_x if request.wrist == "fixed" else None,
        )
        if envelope.kind != "none":
            target = dataclasses.replace(
                scene.target, primitive_hand=envelope, centre_hand=envelope.centre
            )
        else:
            target = dataclasses.replace(
                self._completed_target(scene, plane_hand, request.wrist), primitive_hand=envelope
            )
        goal = grasp_pose(target, plane_hand, self.model, s.workspace, s.params.wrist)
        t = mark("grasp_pose", t0)
        if request.wrist == "fixed":
            # Translation only: a fixed wrist cannot turn, so the fingers try from this
            # orientation, and the offset is where the object's centre should be.
            R = np.asarray(goal.hand_T_grasp)[:3, :3]
            centre = np.asarray(target.centre_hand)
            wanted = R.T @ (centre - np.asarray(goal.offset_m))
            offset = centre - wanted
            distance = float(np.linalg.norm(offset))
            if distance > tol.max_reach_m:
                timings["total"] = (self._clock() - t0) * 1e3
                return self._out_of_reach(offset, timings, "beyond what the fingers can reach")
            hand_T_grasp = np.eye(4)
            hand_T_pregrasp = np.eye(4)
            problem = self._problem(scene, None)
        else:
            distance = 0.0
            offset = np.zeros(3)
            hand_T_grasp = np.asarray(goal.hand_T_grasp)
            hand_T_pregrasp = np.asarray(goal.hand_T_pregrasp)
            problem = self._problem(scene, np.linalg.inv(hand_T_grasp))
        t = mark("problem", t)

        params = JobParams(
            touch_tolerance_m=tol.touch_m,
            clearance_margin_m=s.params.clearance_margin_m,
            weights=s.params.scoring,
            rrt=s.params.rrt,
            preshape_backoff_rad=s.params.grasp.preshape_backoff_rad,
            thumb_roll_steps=tol.roll_steps,
            thumb_pitch_steps=tol.pitch_steps,
            max_candidates=s.params.candidates_per_finger,
            resting_overlap_m=0.0 if self._approach else s.params.grasp.resting_overlap_m,
            resting_tolerance_rad=s.params.grasp.resting_tolerance_rad,
            # A box's or a cylinder's side runs flat up to a sharp top edge, where a side
            # contact holds (wide_block's thumb 5 mm below it); a free-form or round top
            # curves away from the finger over its last centimetre.
            rim_depth_m=s.params.grasp.rim_depth_m if _rounded_top(problem) else 0.0,
            rim_radius_m=s.params.grasp.rim_radius_m,
        )
        base_job = FingerJob(
            THUMB, problem, q0, params, s.budgets.finger_plan_ms * scale / 1e3, request.seed
        )
        self._base_job, self._deadline = base_job, deadline
        self._thumb_edge_cache = {}
        self._why_not = {}
        scenes: list[CollisionScene] = []

        def build_grasp_scene() -> None:
            # The whole-hand FCL scene for the consistency pass; with a pool it is built
            # while the workers plan the fingers.
            if not scenes:
                t_scene = self._clock()
                scenes.append(problem.collision_scene(self.model))
                timings["collision_scene"] = (self._clock() - t_scene) * 1e3

        choice: _Choice | None = None
        reasons: dict[str, str] = {}
        notes: list[str] = []
        if request.relaxation >= 2:
            notes.append("relaxation 2: the shape-based fallback first")
            build_grasp_scene()
            choice = self._fallback(base_job, problem, scenes[0], q0, tol, notes)
            t = mark("fallback", t)
        if choice is None:
            outcomes, failed = self._run_fingers(base_job, deadline, build_grasp_scene)
            for f, o in outcomes.items():
                timings[f"finger_{f}"] = o.elapsed_ms
                if not o.candidates:
                    reasons[f] = o.note
                elif o.late:
                    notes.append(f"{f}: out of time, best so far used")
            t = mark("fingers", t)
            self._stay_blocked(f for f, o in outcomes.items() if o.note == OPEN_BLOCKED)
            for f, why in failed.items():
                reasons[f] = why
                notes.append(f"{f}: {why}; planned against the object's shape instead")
            outcomes.update(self._refill(base_job, problem, failed))
            choice = self._select(outcomes, scenes[0], q0, tol, failed, notes)
            t = mark("selection", t)
        if choice is None and request.relaxation < 2:
            if self._clock() > deadline:
                timings["total"] = (self._clock() - t0) * 1e3
                return PlanningTimeout(
                    "the fingers' plans and the fallback did not fit in the planning budget: "
                    "retry, or raise budgets.hand_plan_ms",
                    timings,
                    stage="fingers",
                    budget_ms=budget_s * 1e3,
                    elapsed_ms=timings["total"],
                )
            notes.append("no consistent set of finger contacts: shape-based fallback")
            choice = self._fallback(base_job, problem, scenes[0], q0, tol, notes)
            t = mark("fallback", t)
        if choice is None:
            if request.wrist == "fixed" and distance > tol.reach_m:
                # Off-centre and no grasp from here: moving the hand is what would help.
                timings["total"] = (self._clock() - t0) * 1e3
                return self._out_of_reach(offset, timings, "and no grasp was found from here")
            detail = "; ".join(
                [f"{f}: {r}" for f, r in reasons.items() if r]
                + [f"{stage}: {why}" for stage, why in self._why_not.items() if why]
            )
            low = self._too_low_for_the_side(scene.target, plane_hand, q0, request.wrist)
            timings["total"] = (self._clock() - t0) * 1e3
            return NoFeasibleGrasp(
                "no collision-free grasp with the thumb against the fingers was found, the "
                f"shape-based fallback included ({detail or 'no set of contacts was tried'}): "
                + (low or "move the hand or the object and try again"),
                timings,
                finger_reasons=reasons,
            )

        wrist_path = np.eye(4)[None]
        if request.wrist == "planned":
            here = problem_from_scene(
                scene, self._leaf_size, None, self._point_radius_m
            ).collision_scene(self.model)
            bad = self._trajectory_conflict(choice.preshape_trajectory, here, {})
            if bad:
                timings["total"] = (self._clock() - t0) * 1e3
                return NoFeasibleGrasp(
                    f"the pre-shape motion would hit something where the hand is now ({bad}): "
                    "move the hand away from the object and try again",
                    timings,
                    finger_reasons=reasons,
                )
            left = max(deadline - self._clock(), 1e-3)
            wplan = plan_wrist_path(
                here,
                choice.q_preshape,
                goal,
                plane_hand,
                s.params.wrist,
                s.params.rrt,
                budget_s=min(left, s.budgets.wrist_plan_ms / 1e3),
                seed=request.seed,
                clock=self._clock,
            )
            t = mark("wrist", t)
            if not wplan.solved:
                timings["total"] = (self._clock() - t0) * 1e3
                if "budget" in wplan.reason or "nodes" in wplan.reason:
                    return PlanningTimeout(
                        wplan.reason,
                        timings,
                        stage="wrist",
                        budget_ms=budget_s * 1e3,
                        elapsed_ms=timings["total"],
                    )
                return NoFeasibleGrasp(wplan.reason, timings, finger_reasons=reasons)
            wrist_path = np.asarray(wplan.poses)

        fingers = self._finger_plans(choice, problem, tol.touch_m)
        close_limit = self._close_limits(choice, problem)
        timings["total"] = (self._clock() - t0) * 1e3
        return GraspPlan(
            mode=choice.mode,  # type: ignore[arg-type]
            wrist=request.wrist,
            hand_T_grasp=readonly(hand_T_grasp),
            hand_T_pregrasp=readonly(hand_T_pregrasp),
            wrist_path=readonly(wrist_path),
            q_start=readonly(q0),
            q_preshape=choice.q_preshape,
            q_grasp=choice.q_grasp,
            fingers=fingers,
            thumb_path=readonly(choice.waypoints),
            preshape_trajectory=choice.preshape_trajectory,
            close_trajectory=choice.close_trajectory,
            timings_ms={k: round(v, 3) for k, v in timings.items()},
            relaxation=request.relaxation,
            notes=tuple(dict.fromkeys(notes + list(choice.notes))),
            close_limit_rad=readonly(close_limit),
        )

    # --- stages ----------------------------------------------------------------------------

    def _too_low_for_the_side(
        self, target: ObjectModel, plane_hand: Plane | None, q0: np.ndarray, wrist: str
    ) -> str | None:
        """Why moving the fixed hand will not help, when at most two curl fingers reach below
        the object's top edge as they close from where the hand is (`planning.side_reach`);
        else None."""
        if plane_hand is None or wrist != "fixed":
            return None
        top = side_reach.object_top_m(target.points_hand, plane_hand)
        depth = self.settings.params.grasp.rim_depth_m
        # Closing never lifts a finger above where it starts: the standing floors settle it
        # cheaply (1 ms against the sweep's 11) when three fingers already reach.
        standing = side_reach.finger_floors_m(self.model, q0, plane_hand)
        if len(side_reach.fingers_below_top(standing, top, depth)) > 2:
            return None
        floors = side_reach.sweep_floors_m(self.model, q0, plane_hand)
        below = side_reach.fingers_below_top(floors, top, depth)
        if len(below) > 2:
            return None
        nearest = min((f for f in floors if f not in below), key=floors.__getitem__)
        reach = f"only {' and '.join(below)} reach" if below else "no finger reaches"
        return (
            f"{side_reach.TOO_LOW_FOR_THE_SIDE}: {reach} "
            f"below its top from this height of the hand (its top {top * 1e3:.0f} mm "
            f"above the support, the {nearest} finger's lowest point {floors[nearest] * 1e3:.0f} "
            "mm), and no grasp from above is planned"
        )

    def _out_of_reach(self, offset: np.ndarray, timings: dict[str, float], why: str) -> OutOfReach:
        distance = float(np.linalg.norm(offset))
        mm = ", ".join(f"{v * 1e3:+.0f}" for v in offset)
        return OutOfReach(
            f"the object is {distance * 1e3:.0f} mm from where this hand grasps best, {why}: "
            f"move the hand by ({mm}) mm in its own frame, or plan with the wrist",
            timings,
            offset_m=(float(offset[0]), float(offset[1]), float(offset[2])),
            distance_m=distance,
        )

    def _completed_target(
        self, scene: SceneModel, plane_hand: Plane | None, wrist: str
    ) -> ObjectModel:
        """A free-form target (no primitive) with the centre and box of its mirror-completed
        cloud (`planning.completion`), for the grasp pose and the fixed wrist's advice; the
        target as perceived when no mirror plane can be placed. The box of the seen points
        alone is the object's near half: an out_of_reach move told from it stopped the hand
        9-15 mm short of the object's middle."""
        target = scene.target
        assert target is not None
        box = completed_extent(
            target.points_hand,
            target.normals_hand,
            scene.hand_T_cam[:3, 3],
            plane_hand,
            self._palm_front_x if wrist == "fixed" else None,
        )
        if box is None:
            return target
        cluster = dataclasses.replace(target.cluster, aabb_hand=box)
        return dataclasses.replace(target, cluster=cluster, centre_hand=box.centre)

    def _grow_m(self, primitive: Primitive) -> float:
        """How much the primitive's surfaces grow for the fingers. Its points are voxel
        centres: a box's extents come from its extreme ones (up to half a voxel inside its
        faces) and the sphere fit came out about 1 mm small on the catalogue sphere, so both
        grow by half a voxel; a cylinder's least-squares radius is within its residual (0.5 mm
        measured), and growing it more would put its contacts 2-4 mm off the surface. Erring
        outward costs a contact that much short; erring inward, a finger in the object."""
        if primitive.kind == "cylinder" and math.isfinite(float(primitive.rms_m)):
            return min(self._point_radius_m, float(primitive.rms_m))
        return self._point_radius_m

    def _problem(self, scene: SceneModel, grasp_T_hand: np.ndarray | None) -> GraspProblem:
        assert scene.target is not None
        return problem_from_scene(
            scene,
            self._leaf_size,
            grasp_T_hand,
            self._point_radius_m,
            grow_m=self._grow_m(scene.target.primitive_hand),
            unseen_depth_m=self.settings.params.grasp.unseen_depth_m,
            palm_limit_x=self._palm_front_x,
        )

    def _checked_start(self, q_start: np.ndarray) -> np.ndarray:
        q = np.asarray(q_start, dtype=np.float64)
        n = len(self.model.lower_act)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_start must be {n} finite joint angles, got {q_start!r}")
        if not self.model.within_limits(q, tol=1e-6):
            raise ValueError(f"q_start {q.round(4).tolist()} is outside the joint limits")
        return self.model.clamp(q)

    def _run_fingers(
        self, base_job: FingerJob, deadline: float, meanwhile: Callable[[], None]
    ) -> tuple[dict[str, FingerOutcome], dict[str, str]]:
        """Every finger's job; the failed ones (crash, hang, error) are named with why.
        `meanwhile` runs while the pool's workers plan (first, inline)."""
        jobs = [dataclasses.replace(base_job, finger=f) for f in FINGER_ORDER]
        outcomes: dict[str, FingerOutcome] = {}
        failed: dict[str, str] = {}
        if self._pool is None:
            meanwhile()
            for job in jobs:
                try:
                    outcomes[job.finger] = self._job_fn(self._state, job, self._clock)
                except Exception as exc:  # a job's bug must not take the plan down
                    failed[job.finger] = f"its job raised {type(exc).__name__}: {exc}"
            return outcomes, failed
        grace = self.settings.params.grasp.job_grace_ms / 1e3
        handles = [
            self._pool.submit(self._job_fn, job, deadline_s=job.budget_s + grace) for job in jobs
        ]
        meanwhile()
        left = max(deadline - self._clock(), 1e-3)
        for job, result in zip(jobs, self._pool.gather(handles, left), strict=True):
            if result.status == "ok":
                outcomes[job.finger] = result.value
            else:
                last = (result.error.strip().splitlines() or [""])[-1]
                failed[job.finger] = f"its planning worker ended {result.status} ({last[:160]})"
        return outcomes, failed

    def _refill(
        self, base_job: FingerJob, problem: GraspProblem, failed: Mapping[str, str]
    ) -> dict[str, FingerOutcome]:
        """Failed fingers re-planned inline against the primitive, or the mirror-completed
        points when none fits (the per-finger fallback)."""
        if not failed:
            return {}
        prim = shape_problem(problem)
        out = {}
        for f in failed:
            job = dataclasses.replace(base_job, finger=f, problem=prim)
            out[f] = run_finger_job(self._state, job, self._clock)
        return out

    def _select(
        self,
        outcomes: Mapping[str, FingerOutcome],
        scene: CollisionScene,
        q0: np.ndarray,
        tol: _Tolerances,
        fallback_fingers: Mapping[str, str],
        notes: list[str],
    ) -> _Choice | None:
        """Constrained re-sampling over the thumb's candidates (module docstring, step 3)."""
        curl = {
            f: outcomes[f].candidates[0]
            for f in CURL_FINGERS
            if f in outcomes and outcomes[f].candidates
        }
        thumb = outcomes.get(THUMB)
        if thumb is None or not thumb.candidates:
            return None  # the thumb's job says why (`finger_reasons`)
        if len(curl) < tol.min_curl:
            self._why_not["selection"] = (
                f"{_fingers_found(len(curl))} a contact, {tol.min_curl} needed with the thumb"
            )
            return None
        mean_n = np.mean([c.stop.normal_hand for c in curl.values()], axis=0)
        mean_n /= max(float(np.linalg.norm(mean_n)), 1e-12)
        opposed = [
            c for c in thumb.candidates if float(-c.stop.normal_hand @ mean_n) >= tol.opposition_cos
        ]
        if not opposed:
            notes.append("no thumb contact opposes the fingers' contacts")
            self._why_not["selection"] = (
                f"none of the thumb's {len(thumb.candidates)} contacts opposes the fingers'"
            )
            return None
        problem = self._base_job.problem
        if problem.plane is not None:
            up = np.asarray(problem.plane.normal, dtype=np.float64)
            g = self.settings.params.grasp
            opposed = hanging_first(
                opposed,
                np.mean([c.stop.contact_hand for c in curl.values()], axis=0),
                _centre_estimate(problem),
                up,
                g.hang_tolerance_m,
            )
            opposed = pressing_last(opposed, up, g.thumb_press_max_cos)

        def check(c: Mapping[str, Candidate | None]) -> tuple[str | None, _Choice | None]:
            sources = {
                f: ("fallback" if f in fallback_fingers else "sweep") if x else "open"
                for f, x in c.items()
            }
            return self._check(c, sources, "planned", scene, q0, tol)

        budget = self.settings.params.grasp.max_combinations
        choice, why = self._first_consistent(
            opposed, curl, check, tol.min_curl, budget, self._base_job, notes, "re-sampling"
        )
        if choice is None:
            self._why_not["selection"] = why
            return None
        dropped = [f for f in CURL_FINGERS if choice.chosen[f] is None and f in curl]
        extra = (f"{', '.join(dropped)} left open (conflict)",) if dropped else ()
        return _with_notes(choice, extra)

    def _first_consistent(
        self,
        thumbs: Sequence[Candidate],
        curl: Mapping[str, Candidate | None],
        check: Callable[[Mapping[str, Candidate | None]], tuple[str | None, _Choice | None]],
        min_curl: int,
        per_set: int,
        job: FingerJob,
        notes: list[str],
        what: str,
    ) -> tuple[_Choice | None, str]:
        """The first thumb of `thumbs` (in their order) that makes a consistent set with the
        curl fingers, conflicting ones dropped (`drop_conflicting`, at most `per_set` checks
        per thumb), within `max_combinations` checks in all. A thumb that came without a path
        (its direct segment blocked and not searched, or not checked for lack of time) gets
        its path here (in `job`'s problem) while the plan's budget lasts. Without one, (None,
        why) for the person."""
        budget = self.settings.params.grasp.max_combinations
        tried = pathless = 0
        if self._clock() < self._deadline:
            thumbs = with_direct_paths(self._state, job, thumbs)
        for th in thumbs:
            if th.path is None:
                left = self._deadline - self._clock()
                found = None if left <= 0.0 else path_for(self._state, job, th, left, self._clock)
                if found is None:  # out of budget: only candidates that have a path count
                    pathless += 1
                    continue
                th = found
            chosen: dict[str, Candidate | None] = {f: curl.get(f) for f in CURL_FINGERS}
            chosen[THUMB] = th
            choice, used = drop_conflicting(chosen, check, min_curl, min(per_set, budget - tried))
            tried += used
            if choice is not None:
                return choice, ""
            if tried >= budget:
                notes.append(f"{what} stopped after {budget} sets")
                return None, f"the {tried} sets of contacts checked all conflicted (the limit)"
        return None, _why_no_set(len(thumbs), pathless, tried)

    def _fallback(
        self,
        base_job: FingerJob,
        problem: GraspProblem,
        scene: CollisionScene,
        q0: np.ndarray,
        tol: _Tolerances,
        notes: list[str],
    ) -> _Choice | None:
        s = self.settings
        fb: FallbackGrasp = fallback_grasp(
            self._state,
            base_job,
            problem,
            s.params.grasp.precision_max_extent_m,
            s.params.ik,
            s.budgets.ik_ms,
            s.hand.fingertip_radius_m,
            tol.opposition_cos,
        )
        notes.extend(fb.notes)
        self._stay_blocked(fb.open_blocked)

        def check(c: Mapping[str, Candidate | None]) -> tuple[str | None, _Choice | None]:
            sources = {f: "fallback" if x else "open" for f, x in c.items()}
            return self._check(c, sources, fb.kind, scene, q0, tol, separation=False)

        # The thumb's touches in order of opposition, as the selection tries its candidates
        # in its own order; a thumb path still to plan is planned on the fallback's surface.
        curl = {f: fb.chosen.get(f) for f in CURL_FINGERS}
        job = dataclasses.replace(base_job, finger=THUMB, problem=fb.surface)
        choice, why = self._first_consistent(
            fb.thumbs, curl, check, 1, len(CURL_FINGERS) + 1, job, notes, "the fallback"
        )
        if choice is None:
            # Its own notes say why when it found no thumb to try (no touch, none opposed).
            found = [n for n in fb.notes if n.startswith("thumb:")] if not fb.thumbs else []
            self._why_not["fallback"] = "; ".join(found) or why
        return choice

    # --- consistency -----------------------------------------------------------------------

    def _finger_of(self, link: str) -> str | None:
        for f, chain in self.model.fingers.items():
            if link in chain.links:
                return f
        return None

    def _thumb_edge_held(self, used: Mapping[str, Candidate]) -> bool:
        g = self.settings.params.grasp
        touching = sum(f != THUMB and c.stop.touched for f, c in used.items())
        if touching >= g.top_edge_thumb_min_fingers:
            return True
        contact = np.asarray(used[THUMB].stop.contact_hand, dtype=np.float64)
        key = contact.tobytes()  # the selection tries a thumb with many sets of fingers
        held = self._thumb_edge_cache.get(key)
        if held is None:
            held = self._thumb_edge_cache[key] = thumb_edge_held(
                self._base_job.problem,
                contact,
                touching,
                g.rim_depth_m,
                g.rim_radius_m,
                g.top_edge_thumb_min_fingers,
            )
        return held

    def _check(
        self,
        chosen: Mapping[str, Candidate | None],
        sources: Mapping[str, str],
        mode: str,
        scene: CollisionScene,
        q0: np.ndarray,
        tol: _Tolerances,
        *,
        separation: bool = True,
    ) -> tuple[str | None, _Choice | None]:
        """(None, choice) when the set is consistent; else (the finger to change, None)."""
        used = {f: c for f, c in chosen.items() if c is not None}
        score = {f: c.score if np.isfinite(c.score) else -np.inf for f, c in used.items()}
        if THUMB in used and not self._thumb_edge_held(used):
            return THUMB, None
        if separation:
            names = list(used)
            for i, a in enumerate(names):
                for b in names[i + 1 :]:
                    d = float(np.linalg.norm(used[a].stop.contact_hand - used[b].stop.contact_hand))
                    if d < tol.separation_m:
                        return _lower(a, b, score), None
        q_grasp, q_pre = self._compose(chosen, q0)
        touching = {f for f, c in used.items() if c.stop.touched}
        still_pre = self._resting(q0, q_pre)
        still = still_pre & self._resting(q0, q_grasp)
        for q, allowed in ((q_grasp, touching | still), (q_pre, still_pre)):
            culprit = self._conflict_at(q, scene, allowed, score)
            if culprit is not None:
                return culprit, None
        thumb = used[THUMB]
        try:
            pre_traj, waypoints = self._preshape_trajectory(q0, q_pre, thumb)
            close_traj = self._trajectory(q_pre, [q_grasp])
        except TrajectoryError:
            return THUMB, None
        # A link that meets the target where the hand is now (a thumb the object was pushed
        # against) may go on meeting it on the way out to the pre-shape, which must be free.
        key = (id(scene), q0.tobytes())  # every set of a plan starts from the same q0
        on_target_now = self._on_target_at_start.get(key)
        if on_target_now is None:
            on_target_now = self._on_target_at_start[key] = self._on_target(q0, scene)
        for traj, allowed, leaving in (
            (pre_traj, still_pre, on_target_now),
            (close_traj, touching | still, frozenset()),
        ):
            # Its ends are q0 (where the hand is), q_pre and q_grasp (checked above).
            bad = self._trajectory_conflict(
                traj,
                scene,
                {f: score.get(f, -np.inf) for f in allowed},
                ends=False,
                leaving=leaving,
            )
            if bad:
                culprit = bad[0]
                return (culprit if culprit in used else THUMB), None
        return None, _Choice(
            mode,
            dict(chosen),
            dict(sources),
            readonly(q_pre),
            readonly(q_grasp),
            pre_traj,
            close_traj,
            waypoints,
            (),
        )

    def _resting(self, q0: np.ndarray, q: np.ndarray) -> set[str]:
        """The curl fingers that stay where they are from q0 to q (within
        `resting_tolerance_rad`), the wrist fixed too. Their links are where the hand is now,
        so the object cannot be there: a target model that reaches them (the conservative
        envelope over the unseen side, a grown primitive, depth noise) is wrong there, and a
        finger that does not move cannot push into the real object."""
        if self._approach:
            return set()
        tol = self.settings.params.grasp.resting_tolerance_rad
        out = set()
        for f in CURL_FINGERS:
            idx = list(self.model.fingers[f].actuated_index)
            if np.max(np.abs(q[idx] - q0[idx])) <= tol:
                out.add(f)
        return out

    def _on_target(self, q: np.ndarray, scene: CollisionScene) -> frozenset[str]:
        """The finger links that meet the target model at q."""
        pairs = scene.hand_collides(q, distance=False).pairs
        return frozenset(link for link, part in pairs if part in _TARGET_PARTS)

    def _conflict_at(
        self,
        q: np.ndarray,
        scene: CollisionScene,
        touching: set[str],
        score: Mapping[str, float],
        leaving: frozenset[str] = frozenset(),
    ) -> str | None:
        """The finger to change for a collision at q (None: free). The touching fingers' links
        may meet the target, and so may the `leaving` links; nothing may meet anything else;
        no two fingers may meet."""
        for a, b in scene.self_collision(q):
            fa, fb = self._finger_of(a), self._finger_of(b)
            if fa is None or fb is None:  # a finger against the palm
                return THUMB if THUMB in (fa, fb) else (fa or fb)
            return _lower(fa, fb, score)
        for link, part in scene.hand_collides(q, distance=False).pairs:
            f = self._finger_of(link)
            if part in _TARGET_PARTS and (
                f in touching or link in leaving or (f is None and not self._approach)
            ):
                continue  # touching fingers; or the palm of a fixed wrist, as in `_resting`
            if link == PALM or f is None:
                return THUMB
            return f
        return None

    def _trajectory_conflict(
        self,
        traj: JointTrajectory,
        scene: CollisionScene,
        touching: Mapping[str, float],
        *,
        ends: bool = True,
        leaving: frozenset[str] = frozenset(),
    ) -> tuple[str, ...]:
        """The fingers in conflict at sampled states of traj (empty: none); without `ends`
        only the states between its start and its end (the caller checked those). The
        `leaving` links may meet the target (`_conflict_at`)."""
        times = np.linspace(0.0, traj.duration_s, _TRAJECTORY_CHECKS)
        for t in times if ends else times[1:-1]:
            q, _, _ = traj.sample(float(t))
            culprit = self._conflict_at(
                self.model.clamp(q), scene, set(touching), touching, leaving
            )
            if culprit is not None:
                return (culprit,)
        return ()

    def _stay_blocked(self, fingers: Iterable[str]) -> None:
        """With the wrist fixed, these curl fingers' links meet something at their open
        pose: unused, they stay where they are instead of opening (`_compose`)."""
        if not self._approach:
            self._stay.update(fingers)

    def _compose(
        self, chosen: Mapping[str, Candidate | None], q0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """q_grasp and q_preshape: each finger's own joints from its candidate; an unused
        finger open (its lower limits) in both, or, with the wrist fixed and its open pose in
        something (`OPEN_BLOCKED`), where it is. (A replan after an approach was cut short
        found random_urdfs/641's part-closed pinky in the target model once opened, where the
        model's unseen side reaches, and every set failed on it.) When the wrist moves, the
        pre-shape is the approach shape instead: every closing joint open (the thumb in its
        posture), since a thumb already curled round the object's far side would sweep
        through it as the hand comes in; the closing sweeps start open, so closing from there
        is free."""
        q_grasp = np.array(q0, dtype=np.float64)
        q_pre = np.array(q0, dtype=np.float64)
        for f in FINGER_ORDER:
            idx = list(self.model.fingers[f].actuated_index)
            c = chosen.get(f)
            if c is None:
                rest = q0[idx] if f in self._stay else self.model.lower_act[idx]
                q_grasp[idx] = rest
                q_pre[idx] = rest
            else:
                q_grasp[idx] = c.q_grasp[idx]
                q_pre[idx] = c.q_preshape[idx]
                if self._approach:
                    j = c.stop.closing_joint
                    q_pre[j] = self.model.lower_act[j]
        return q_grasp, q_pre

    def _trajectory(self, q_from: np.ndarray, waypoints: list[np.ndarray]) -> JointTrajectory:
        m = self.model
        return plan_segments(
            q_from,
            np.zeros_like(q_from),
            waypoints,
            self.settings.actuators,
            m.lower_act,
            m.upper_act,
        )

    def _preshape_trajectory(
        self, q0: np.ndarray, q_pre: np.ndarray, thumb: Candidate
    ) -> tuple[JointTrajectory, np.ndarray]:
        """q0 -> q_pre through the thumb's path; the other joints move in proportion to the
        thumb's progress along it (all arrive together at every waypoint)."""
        idx = list(self.model.fingers[THUMB].actuated_index)
        direct = self._approach or thumb.path is None
        # With a moving wrist the pre-shape happens where the hand is now, away from the
        # object the path was planned around: the direct move, checked there (`plan`).
        path = np.stack([q0[idx], q_pre[idx]]) if direct else thumb.path
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        total = float(seg.sum())
        frac = np.concatenate([[0.0], np.cumsum(seg) / total]) if total > 0 else np.ones(len(path))
        waypoints = []
        for k in range(1, len(path)):
            q = q0 + frac[k] * (q_pre - q0)
            q[idx] = path[k]
            waypoints.append(q)
        waypoints[-1] = q_pre  # exactly the pre-shape (the path ends on its thumb joints)
        return self._trajectory(q0, waypoints), np.vstack([q0, *waypoints])

    def _close_limits(self, choice: _Choice, problem: GraspProblem) -> np.ndarray:
        """(7,) how far grip control may close each used finger: grip control closes past
        the planned touch to find the object's unseen back, and a low contact's reach ran the
        thumb into the table (random_urdfs/394). See `planning.closing.close_limits`."""
        used = [f for f in FINGER_ORDER if choice.chosen.get(f) is not None]
        joints = {
            f: THUMB_CLOSING_JOINT if f == THUMB else self.model.fingers[f].actuated_index[0]
            for f in used
        }
        return close_limits(
            self.model,
            {f: self._state.probes[f] for f in used},
            problem.plane,
            np.asarray(choice.q_grasp, dtype=np.float64),
            joints,
            self.settings.params.clearance_margin_m,
        )

    def _finger_plans(
        self, choice: _Choice, problem: GraspProblem, touch_m: float
    ) -> dict[str, FingerPlan]:
        out = {}
        used = [f for f in FINGER_ORDER if choice.chosen.get(f) is not None]
        contacts = np.array([choice.chosen[f].stop.contact_hand for f in used]).reshape(-1, 3)
        reach = touch_m + self._point_radius_m
        near = problem.bvh.nearest_within(contacts, reach)[1] <= reach
        seen = {f: bool(v) for f, v in zip(used, near, strict=True)}
        for f in FINGER_ORDER:
            c = choice.chosen.get(f)
            tip_grasp = np.asarray(
                self.model.frame_position(choice.q_grasp, self.model.fingers[f].tip_frame)
            )
            tip = readonly(problem.to_hand(tip_grasp))
            if c is None:
                out[f] = FingerPlan(f, "open", False, "", None, None, tip, math.inf, math.nan, {})
                continue
            st = c.stop
            out[f] = FingerPlan(
                finger=f,
                source=choice.sources[f],  # type: ignore[arg-type]
                touching=st.touched,
                link=st.link,
                contact_hand=readonly(problem.to_hand(st.contact_hand)),
                normal_hand=readonly(problem.vectors_to_hand(st.normal_hand)),
                tip_hand=tip,
                gap_m=st.gap_m,
                score=c.score,
                terms=dict(c.terms),
                seen=seen[f],
            )
        return out


def thumb_edge_held(
    problem: GraspProblem,
    thumb_contact: np.ndarray,
    curl_count: int,
    depth_m: float,
    radius_m: float,
    min_fingers: int,
) -> bool:
    """Whether a thumb contact is one a grip of `curl_count` curl fingers holds: below the
    target's top edge (`planning.rim`, at least `depth_m` under its top within `radius_m`),
    or on it with at least `min_fingers` curl fingers wrapping the object. The thumb closes
    from above, so on its top edge it presses the object down and out of the grip: against a
    full hand that cage holds (bars and cans thumbed on their top edge were held), against
    the ring and pinky under a short box it pushes the box out (cube and cube_small: the 5 of
    20 extended-set trials whose planned thumb lay 0-4 mm under the top with two curl
    fingers were all dropped; the 15 at 6-29 mm were all held). Always True without a
    support plane (no "up") or with depth_m 0."""
    if problem.plane is None or depth_m <= 0.0 or curl_count >= min_fingers:
        return True
    return bool(
        below_rim(problem.points, problem.plane.normal, thumb_contact[None], depth_m, radius_m)[0]
    )


def _fingers_found(n: int) -> str:
    return {0: "no finger found", 1: "one finger found"}.get(n, f"{n} fingers found")


def _why_no_set(thumbs: int, pathless: int, tried: int) -> str:
    """Why none of `thumbs` thumb contacts made a consistent set: `pathless` of them got no
    path to their pre-shape (none found, or no time left), the others conflicted in `tried`
    checks."""
    if thumbs == 0:
        return "no thumb contact to try"
    if pathless == thumbs:
        return f"no path to any of the thumb's {thumbs} pre-shapes was found"
    tail = f" ({pathless} thumb contacts without a path)" if pathless else ""
    return f"every set of contacts conflicted, {tried} checked{tail}"


def drop_conflicting(
    chosen: Mapping[str, Candidate | None],
    check: Callable[[Mapping[str, Candidate | None]], tuple[str | None, _Choice | None]],
    min_curl: int,
    budget: int,
) -> tuple[_Choice | None, int]:
    """Drop the curl finger that `check` blames until the set is consistent: (the choice or
    None, the checks spent). It gives up, within `budget` checks, when fewer than `min_curl`
    curl fingers remain, when the thumb is to blame, or when the blamed finger is already open:
    an open finger in conflict (say, its open pose inside the object) is not mended by
    dropping it again, and dropping another finger would leave that conflict standing."""
    current = dict(chosen)
    if current.get(THUMB) is None:
        return None, 0
    spent = 0
    while spent < budget and sum(current.get(f) is not None for f in CURL_FINGERS) >= min_curl:
        spent += 1
        culprit, choice = check(current)
        if choice is not None:
            return choice, spent
        if culprit is None or culprit == THUMB or current.get(culprit) is None:
            break
        current[culprit] = None
    return None, spent


def hanging_first(
    thumbs: list[Candidate],
    fingers_centroid: np.ndarray,
    centre: np.ndarray,
    up: np.ndarray,
    tolerance_m: float,
) -> list[Candidate]:
    """The thumb's candidates, those whose grip would hang the object first (each group in
    its given order, eq. 17's).

    Grip control presses each curl finger with about the same force and the thumb balances
    their sum, so the grip's centre of pressure is the midpoint of the thumb's contact and the
    curl fingers' contact centroid. The object turns about it as the hand lifts it: with its
    centre below (along `up`, the support's normal) it hangs and rights itself, with its
    centre above it tips over, an inverted pendulum. The grip hangs the object when that
    midpoint is no more than `tolerance_m` below `centre`. Measured: in the four block/front
    trials that were not lifted, the thumb sat 2-3 cm below the fingers, and the block tipped
    and slid 3-4 cm out of the grip."""
    up = np.asarray(up, dtype=np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    mid_ref = 0.5 * np.asarray(fingers_centroid, dtype=np.float64)

    def tips(th: Candidate) -> bool:
        mid = 0.5 * np.asarray(th.stop.contact_hand, dtype=np.float64) + mid_ref
        return float((mid - np.asarray(centre, dtype=np.float64)) @ up) < -tolerance_m

    return sorted(thumbs, key=tips)  # stable: False (hangs) first, the given order kept


def pressing_last(thumbs: list[Candidate], up: np.ndarray, max_cos: float) -> list[Candidate]:
    """The thumb's candidates, those whose contact normal (outward, as far as perception
    oriented it: toward the camera) points up (along `up`, the support's normal) by more
    than `max_cos` last (each group in its given order).

    The thumb closes from above, so on an object no taller than the hand's lower fingers its
    best-scored contacts lie high on the object, where it pushes the object down onto the
    table. The table takes that push until the hand lifts; then only friction holds against
    it, and the thumb rides up over the object and lets it go (traced on the small sphere:
    a thumb planned 0.52 up sat 0.82 up when the lift began, the sphere never rose). A lower
    thumb contact, where one is free, squeezes across instead. `max_cos` 1 keeps the order."""
    up = np.asarray(up, dtype=np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)

    def presses(th: Candidate) -> bool:
        n = np.asarray(th.stop.normal_hand, dtype=np.float64)
        return float(n @ up) > max_cos * max(float(np.linalg.norm(n)), 1e-12)

    return sorted(thumbs, key=presses)  # stable: False (does not press) first


def _rounded_top(problem: GraspProblem) -> bool:
    """Whether the target's top may curve away from a finger near it (`planning.rim`): a
    free-form mesh (no primitive fits) or a sphere."""
    return problem.primitive.kind in ("none", "sphere")


def _centre_estimate(problem: GraspProblem) -> np.ndarray:
    """The object's centre as the planner knows it: the fitted primitive's, else the centroid
    of the perceived points."""
    prim = problem.primitive
    if prim is not None and prim.kind != "none":
        return np.asarray(prim.centre, dtype=np.float64)
    return np.asarray(problem.points, dtype=np.float64).mean(axis=0)


def _lower(a: str, b: str, score: Mapping[str, float]) -> str:
    """Of two fingers in conflict, the one to give up: never the thumb, else the lower score."""
    if a == THUMB:
        return b
    if b == THUMB:
        return a
    return a if score.get(a, -np.inf) < score.get(b, -np.inf) else b


def _with_notes(choice: _Choice, notes: tuple[str, ...]) -> _Choice:
    return dataclasses.replace(choice, notes=choice.notes + notes)


__all__ = ["GraspPlanner", "PlanFailure", "tolerances"]
