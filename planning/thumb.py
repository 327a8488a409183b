"""Planning for the thumb, the hand's one 3-DoF finger (CMC roll, yaw, pitch).

Unlike the curl fingers (`planning.curl_finger`), the thumb's tip sweeps a volume, not an arc,
so where it should stop is found by sampling, and how to get there by RRT* in joint space:

- `thumb_candidates` draws `samples` seeded uniform configurations of the three thumb joints
  within their limits (the other joints held at the start), runs FK for the tip and keeps the
  samples whose tip sphere touches the object: |d_min - r| <= `TOUCH_TOL_M` (1 mm). The sampled
  configuration is accepted as is (no Newton / IK refinement onto d_min = r): within 1 mm is
  already inside the brief's tolerance, and it keeps tip_hand exactly FK(q_act). With an
  `opposition_hand` direction, contacts whose outward normal points against it
  (normal . opposition <= 0) are kept, when any exist, and the rest dropped: a hard filter, not
  a score term, so eq. 17 stays the paper's. A collision scene drops samples whose non-distal
  thumb links collide (the distal link is the one meant to touch) and feeds their clearance
  into eq. 17. The best are de-duplicated so contacts are at least `DEDUP_M` (5 mm) apart.
- `plan_thumb_path` runs RRT* over the thumb's joint box from the start's thumb joints to the
  candidate's. Validity rule (`thumb_state_valid`): no thumb link other than thumb_distal may
  collide anywhere; thumb_distal may collide only within `GOAL_CONTACT_ZONE_RAD` (joint-space
  Euclidean) of the goal, since the goal itself is a touch and the interpolated states next to
  it touch too. Only thumb links are checked: the other fingers stay at the start pose, and
  self-collision (thumb against the index finger or palm) is not checked here.

Pure apart from the injected clock: arrays in, frozen dataclasses out; no I/O.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from config.schema import RRTStarSettings, ScoringWeights
from perception.bvh import BVH
from planning.collision import CollisionScene
from planning.curl_finger import FingerCandidate, _candidate, _finite, checked_inputs
from planning.hand_model import HandModel
from planning.rrt_star import RRTStarProblem, interpolating_edges_valid, plan
from planning.scoring import score_candidates

THUMB = "thumb"
# A sample touches when its tip sphere's surface is within this of the object (1 mm).
TOUCH_TOL_M = 1e-3
# Contacts of returned candidates are at least this far apart: nearby samples are the same
# grasp, and the caller wants alternatives, not near-duplicates.
DEDUP_M = 5e-3
# Around the goal (joint space, radians) the distal link may touch: the goal is a touch, and
# the edge check's interpolated states within one resolution step of it touch as well.
GOAL_CONTACT_ZONE_RAD = 0.05
# Edge check resolution in joint space, radians (~1-2 mm of tip travel at the thumb's reach).
EDGE_RESOLUTION_RAD = 0.02
# The configured step_m is sized for fingertip space in metres (0.01); in radians that would
# need hundreds of steps across the thumb's ~2.3 rad joint box, so the step is at least this.
# Measured on the tests' cylinder: 0.1 rad found a first path in 1.3-2.8 s, 0.25 in 0.7-1.0 s.
MIN_STEP_RAD = 0.25
DISTAL = "thumb_distal"


@dataclass(frozen=True, eq=False)
class ThumbPlan:
    """A thumb path to a candidate. path_q (k, 3): thumb joints (q_act[0:3]) from the start to
    the candidate, joint space, radians; (0, 3) when not solved. reason: why the planner
    stopped (`planning.rrt_star.Reason` text)."""

    candidate: FingerCandidate
    path_q: np.ndarray
    solved: bool
    reason: str


def _thumb_joints(model: HandModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    chain = model.fingers[THUMB]
    return (
        np.array(chain.actuated_index, dtype=np.intp),
        np.array(chain.lower_rad, dtype=np.float64),
        np.array(chain.upper_rad, dtype=np.float64),
    )


def _non_distal_hit(collision: CollisionScene, q: np.ndarray, non_distal: frozenset) -> bool:
    pairs = collision.hand_collides(q, distance=False).pairs
    return any(link in non_distal for link, _ in pairs)


def thumb_candidates(
    model: HandModel,
    q_start_act: np.ndarray,
    target_points_hand: np.ndarray,
    target_normals_hand: np.ndarray,
    target_bvh: BVH,
    camera_origin_hand: np.ndarray,
    weights: ScoringWeights,
    clearance_margin_m: float,
    fingertip_radius_m: float,
    *,
    opposition_hand: np.ndarray | None = None,
    collision: CollisionScene | None = None,
    samples: int = 1500,
    max_candidates: int = 8,
    seed: int = 0,
) -> list[FingerCandidate]:
    """Thumb configurations whose tip sphere touches the object, best eq. 17 score first.

    Arguments as `curl_candidates`; opposition_hand (3,), a unit vector from the fingers'
    contacts toward where the thumb should press, filters contacts to normal . opposition <= 0
    when any such exist (module docstring). Approach is the unit vector from tip to contact.
    Returns [] when no sample touches (e.g. the object is out of reach). Deterministic for a
    given seed. Raises ValueError for NaN or inf inputs, wrong shapes, a start outside the
    joint limits, a non-positive fingertip radius, samples < 1 or max_candidates < 1.
    """
    q0, pts, normals, camera, radius = checked_inputs(
        model,
        q_start_act,
        target_points_hand,
        target_normals_hand,
        target_bvh,
        camera_origin_hand,
        fingertip_radius_m,
        max_candidates,
    )
    opp = None
    if opposition_hand is not None:
        opp = _finite(opposition_hand, (3,), "opposition_hand")
        norm = float(np.linalg.norm(opp))
        if norm == 0.0:
            raise ValueError("opposition_hand must be non-zero")
        opp = opp / norm
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if not model.within_limits(q0):
        raise ValueError(f"q_start_act {q0} outside the joint limits")

    chain = model.fingers[THUMB]
    idx, lo, hi = _thumb_joints(model)
    rng = np.random.default_rng(seed)
    qs = np.tile(q0, (samples, 1))
    qs[:, idx] = rng.uniform(lo, hi, (samples, len(idx)))
    # FK per sample (pinocchio has no batch FK; ~5 us each). Copy: its translation may alias
    # Data, which the next FK overwrites.
    tips = np.array([np.array(model.frame_position(q, chain.tip_frame)) for q in qs])
    nearest, d = target_bvh.nearest_batch(tips)
    keep = np.flatnonzero(np.abs(d - radius) <= TOUCH_TOL_M)

    if opp is not None and len(keep):
        # Outward normal against the pressing direction: the thumb pushes into the surface
        # toward the fingers. Only a filter when it leaves something (else keep all touches).
        against = keep[normals[nearest[keep]] @ opp <= 0.0]
        if len(against):
            keep = against

    non_distal = frozenset(chain.links[:-1])
    clearances: np.ndarray | None = None
    if collision is not None and len(keep):
        keep = np.array(
            [i for i in keep if not _non_distal_hit(collision, qs[i], non_distal)], dtype=np.intp
        )
        clearances = np.array(
            [
                min(
                    c.distance_m for c in collision.link_distances(qs[i], chain.links[:-1]).values()
                )
                for i in keep
            ]
        )
    if len(keep) == 0:
        return []

    cand_q, cand_tips = qs[keep], tips[keep]
    approach = pts[nearest[keep]] - cand_tips
    approach /= np.linalg.norm(approach, axis=1)[:, None]  # d ~ r > 0, so never zero
    terms = score_candidates(
        cand_tips,
        approach,
        target_bvh,
        normals,
        camera,
        (),
        clearances,
        weights,
        clearance_margin_m,
    )
    # Greedy de-duplication in score order: a contact within DEDUP_M of a better one is the
    # same grasp.
    chosen: list[int] = []
    for i in np.lexsort((terms.d_min_m, -terms.score)):
        c = pts[terms.nearest_index[i]]
        if all(np.linalg.norm(c - pts[terms.nearest_index[k]]) >= DEDUP_M for k in chosen):
            chosen.append(int(i))
            if len(chosen) == max_candidates:
                break
    return [_candidate(THUMB, i, cand_q, cand_tips, approach, pts, normals, terms) for i in chosen]


def thumb_state_valid(
    collision: CollisionScene,
    q_template_act: np.ndarray,
    goal_thumb: np.ndarray,
    model: HandModel,
) -> Callable[[np.ndarray], np.ndarray]:
    """The validity rule of `plan_thumb_path` as an (m, 3) -> (m,) bool check: thumb joints
    set into q_template_act; no non-distal thumb link may collide, and thumb_distal only
    within GOAL_CONTACT_ZONE_RAD of goal_thumb."""
    idx, _, _ = _thumb_joints(model)
    links = model.fingers[THUMB].links
    non_distal = frozenset(links[:-1])
    goal = np.asarray(goal_thumb, dtype=np.float64)
    q = np.array(q_template_act, dtype=np.float64)

    def valid(states: np.ndarray) -> np.ndarray:
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        out = np.empty(len(states), dtype=bool)
        near_goal = np.linalg.norm(states - goal, axis=1) <= GOAL_CONTACT_ZONE_RAD
        for k, x in enumerate(states):
            q[idx] = x
            hit = {link for link, _ in collision.hand_collides(q, distance=False).pairs}
            out[k] = not (hit & non_distal) and (DISTAL not in hit or near_goal[k])
        return out

    return valid


def plan_thumb_path(
    model: HandModel,
    q_start_act: np.ndarray,
    candidate: FingerCandidate,
    collision: CollisionScene,
    rrt_settings: RRTStarSettings,
    *,
    budget_s: float,
    seed: int = 0,
    clock: Callable[[], float] = time.perf_counter,
) -> ThumbPlan:
    """RRT* in the thumb's joint box from q_start_act's thumb joints to the candidate's, under
    `thumb_state_valid` (module docstring), edges checked every EDGE_RESOLUTION_RAD. The
    search stops at `budget_s` on `clock` (or max_nodes), so it never hangs; an invalid start
    or goal is an unsolved plan with its reason. The step is max(step_m, MIN_STEP_RAD); the
    seed replaces rrt_settings.seed. Raises ValueError for NaN inputs, a candidate that is not
    the thumb's, or one whose non-thumb joints differ from q_start_act's.
    """
    q0 = _finite(q_start_act, (len(model.lower_act),), "q_start_act")
    goal_q = _finite(candidate.q_act, (len(model.lower_act),), "candidate.q_act")
    if candidate.finger != THUMB:
        raise ValueError(f"candidate is for {candidate.finger!r}, not the thumb")
    idx, lo, hi = _thumb_joints(model)
    others = np.setdiff1d(np.arange(len(q0)), idx)
    if not np.allclose(q0[others], goal_q[others], atol=1e-9, rtol=0.0):
        raise ValueError("candidate's non-thumb joints differ from q_start_act's")
    settings = dataclasses.replace(
        rrt_settings, step_m=max(rrt_settings.step_m, MIN_STEP_RAD), seed=int(seed)
    )
    valid = thumb_state_valid(collision, q0, goal_q[idx], model)
    problem = RRTStarProblem(
        start=q0[idx],
        lower=lo,
        upper=hi,
        state_valid=valid,
        goal=goal_q[idx],
        edges_valid=interpolating_edges_valid(valid, EDGE_RESOLUTION_RAD),
    )
    result = plan(problem, settings, budget_s=budget_s, clock=clock)
    path = np.empty((0, len(idx))) if result.path is None else np.array(result.path)
    path.setflags(write=False)
    return ThumbPlan(
        candidate=candidate, path_q=path, solved=result.solved, reason=str(result.reason)
    )
