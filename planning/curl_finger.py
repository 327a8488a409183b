"""Per-finger planning for the four 1-DoF fingers (index, middle, ring, pinky).

Each of these fingers has one actuated joint (the MCP pitch; PIP and DIP follow it through the
URDF's coupling), so its fingertip can only move along one curve, the curl arc. The paper's
RRT* tree over a 1-D joint space degenerates to that arc, and what is left to plan is where on
it to stop. This module samples the arc and proposes as candidates:

- the touch point: the first sample where the fingertip sphere reaches the object
  (d_min <= fingertip radius), refined by (16-section) bisection on the joint angle until
  d_min is within `_TOUCH_TOL_M` of the radius. Samples past it are dropped: the finger cannot
  curl through the object.
- the local minima of d_min along the arc before the touch (stop points short of touching),
  including the arc's ends when d_min is smallest there (e.g. an object beyond reach is
  approached closest at the joint's upper limit).

Each candidate is scored with eq. 17 (`score_candidates`), its approach direction being the
arc's unit tangent in the curl direction. With a collision scene, a candidate whose non-tip
links collide is dropped, and so is every candidate further along the arc than it: the finger
closes monotonically and would have to pass through the colliding configuration to get there.
In its place the last collision-free angle before it (bisection between it and the previous
free candidate) becomes a candidate: where the finger must stop when, say, its middle phalanx
meets the object before its tip does. Only the candidates and that bisection are checked, not
the whole swept arc: a collision that starts and ends strictly between two checked angles is
missed (a link thinner than the sampling step crossing a thin obstacle).

Pure: arrays in, frozen dataclasses out; no I/O.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from config.schema import ScoringWeights
from perception.bvh import BVH
from planning.collision import CollisionScene
from planning.hand_model import HandModel
from planning.scoring import ScoreTerms, score_candidates

CURL_FINGERS: tuple[str, ...] = ("index", "middle", "ring", "pinky")

# The touch search stops when |d_min - fingertip radius| is below this (0.1 mm), or after
# `_MAX_ROUNDS` rounds of `_SECTIONS`-section search (the bracket is then 16^-8 of a sampling
# step, ~1e-12 rad, far below any actuator's resolution).
_TOUCH_TOL_M = 1e-4
_SECTIONS = 16
_MAX_ROUNDS = 8
# Resolution of the search for the last free angle before a link collision, radians: ~0.1 mm
# of fingertip travel at the finger's ~0.1 m reach.
_BLOCK_TOL_RAD = 1e-3
# Step of the tangent's central difference, radians: small against the arc's curvature, large
# enough that the FK difference (~h * 0.1 m) stays far above float rounding.
_TANGENT_STEP_RAD = 1e-5


@dataclass(frozen=True, eq=False)
class FingerCandidate:
    """One stop point on a finger's curl arc, hand frame, metres.

    q_act (7,): the whole hand's actuated joints (only this finger's joint differs from the
    start). tip_hand: the fingertip frame's origin. contact_hand / normal_hand: the nearest
    object point and its normal. approach_hand: unit tangent of the arc (curl direction).
    d_min_m: tip-to-object distance (eq. 18). score: eq. 17. terms: the ScoreTerms row.
    """

    finger: str
    q_act: np.ndarray
    tip_hand: np.ndarray
    contact_hand: np.ndarray
    normal_hand: np.ndarray
    approach_hand: np.ndarray
    d_min_m: float
    score: float
    terms: dict[str, float]


def _finite(x: np.ndarray, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """x as float64, checked for shape (None: any length) and finiteness."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != len(shape) or any(
        s is not None and s != n for s, n in zip(shape, a.shape, strict=True)
    ):
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return a


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _local_minima(d: np.ndarray) -> np.ndarray:
    """Indices of the local minima of d, ends included (one index per flat run: its first)."""
    n = len(d)
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    # A sample is a minimum when it is below its right neighbour and not above its left one;
    # the ends compare with their only neighbour. `<=` on the left keeps one index per plateau.
    left_ok = np.ones(n, dtype=bool)
    left_ok[1:] = d[1:] < d[:-1]
    right_ok = np.ones(n, dtype=bool)
    right_ok[:-1] = d[:-1] <= d[1:]
    return np.flatnonzero(left_ok & right_ok)


def checked_inputs(
    model: HandModel,
    q_start_act: np.ndarray,
    target_points_hand: np.ndarray,
    target_normals_hand: np.ndarray,
    target_bvh: BVH,
    camera_origin_hand: np.ndarray,
    fingertip_radius_m: float,
    max_candidates: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The inputs every finger's candidate search shares, checked: (q0, points, normals,
    camera origin, fingertip radius). Raises ValueError naming the bad one."""
    q0 = _finite(q_start_act, (len(model.lower_act),), "q_start_act")
    pts = _finite(target_points_hand, (None, 3), "target_points_hand")
    normals = _finite(target_normals_hand, (len(pts), 3), "target_normals_hand")
    if len(pts) == 0 or len(pts) != target_bvh.n_points:
        raise ValueError(f"{len(pts)} target points for a BVH of {target_bvh.n_points}")
    camera = _finite(camera_origin_hand, (3,), "camera_origin_hand")
    radius = float(fingertip_radius_m)
    if not np.isfinite(radius) or radius <= 0.0:
        raise ValueError(f"fingertip_radius_m must be finite and > 0, got {fingertip_radius_m}")
    if max_candidates < 1:
        raise ValueError(f"max_candidates must be >= 1, got {max_candidates}")
    return q0, pts, normals, camera, radius


def curl_candidates(
    model: HandModel,
    finger: str,
    q_start_act: np.ndarray,
    target_points_hand: np.ndarray,
    target_normals_hand: np.ndarray,
    target_bvh: BVH,
    camera_origin_hand: np.ndarray,
    weights: ScoringWeights,
    clearance_margin_m: float,
    fingertip_radius_m: float,
    *,
    collision: CollisionScene | None = None,
    samples: int = 96,
    max_candidates: int = 8,
) -> list[FingerCandidate]:
    """Candidate stop points on `finger`'s curl arc, best eq. 17 score first.

    The finger's joint is sampled `samples` times from its start angle in q_start_act to its
    upper limit, the other joints held at q_start_act. target_points_hand (N, 3) and
    target_normals_hand (N, 3) are the object's points and normals, target_bvh their BVH;
    camera_origin_hand (3,) feeds eq. 17's occlusion term. With `collision`, each candidate's
    link clearance (its finger's non-distal links) feeds the clearance term, and candidates
    whose non-distal links collide (and all further along the arc) are dropped, the last free
    angle before the first such one taking their place. At most `max_candidates` are
    returned; the list is empty only when the finger's non-distal links collide at the start.

    Raises ValueError for a finger that is not a 1-DoF finger, NaN or inf inputs, wrong
    shapes, a start angle outside the joint's limits, a non-positive fingertip radius,
    samples < 2 or max_candidates < 1.
    """
    if finger not in CURL_FINGERS:
        raise ValueError(f"finger must be one of {CURL_FINGERS}, got {finger!r}")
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
    if samples < 2:
        raise ValueError(f"samples must be >= 2, got {samples}")

    chain = model.fingers[finger]
    (j,) = chain.actuated_index
    lo, hi = chain.lower_rad[0], chain.upper_rad[0]
    start = float(q0[j])
    if not lo - 1e-9 <= start <= hi + 1e-9:
        raise ValueError(f"{finger} start angle {start} outside [{lo}, {hi}]")
    start = min(max(start, lo), hi)
    tip_frame = chain.tip_frame
    q = q0.copy()  # scratch configuration; only q[j] changes

    def tip(theta: float) -> np.ndarray:
        q[j] = theta
        # Copy: pinocchio's translation may alias its Data, which the next FK overwrites.
        return np.array(model.frame_position(q, tip_frame), dtype=np.float64)

    def tips_at(angles: np.ndarray) -> np.ndarray:
        return np.array([tip(t) for t in angles])

    thetas = np.linspace(start, hi, samples)
    tips = tips_at(thetas)
    _, d = target_bvh.nearest_batch(tips)

    # The touch: first sample whose tip sphere reaches the surface. The arc beyond it would
    # push the finger into the object, so only samples before it can be stop points.
    inside = np.flatnonzero(d <= radius)
    chosen: list[float] = []
    if len(inside):
        k = int(inside[0])
        if k == 0:
            # Already touching at the start: there is no free bracket to bisect.
            chosen.append(float(thetas[0]))
        else:
            chosen.append(
                _refine_touch(tips_at, target_bvh, thetas[k - 1], thetas[k], d[k], radius)
            )
        free = d[:k]
    else:
        free = d
    if len(free):
        mins = _local_minima(free)
        # The last free sample before a touch is not a stop point of its own: d_min still
        # falls toward the touch there (the touch candidate supersedes it).
        if len(inside):
            mins = mins[mins != len(free) - 1]
        chosen.extend(float(thetas[i]) for i in mins)
    chosen = sorted(set(chosen))

    # Collision filter in arc order: the finger closes monotonically, so a colliding stop point
    # also blocks every stop point beyond it. The last free angle before the block (found by
    # bisection) is then offered instead: the finger can still close that far.
    non_tip = frozenset(chain.links[:-1])
    clearances: list[float] | None = None
    if collision is not None:

        def blocked(theta: float) -> bool:
            q[j] = theta
            pairs = collision.hand_collides(q, distance=False).pairs
            return any(link in non_tip for link, _ in pairs)

        kept: list[float] = []
        if blocked(start):
            return []  # the finger's links already collide: no stop point is reachable
        for theta in chosen:
            if blocked(theta):
                free_theta = _bisect_block(blocked, kept[-1] if kept else start, theta)
                if not kept or free_theta > kept[-1]:
                    kept.append(free_theta)
                break
            kept.append(theta)
        chosen = kept
        clearances = []
        for theta in chosen:
            q[j] = theta
            dist = collision.link_distances(q, chain.links[:-1])
            clearances.append(min(c.distance_m for c in dist.values()))
    if not chosen:
        return []

    cand_q = np.tile(q0, (len(chosen), 1))
    cand_q[:, j] = chosen
    cand_tips = tips_at(np.array(chosen))
    approach = np.array([_tangent(tip, t, lo, hi) for t in chosen])
    terms = score_candidates(
        cand_tips,
        approach,
        target_bvh,
        normals,
        camera,
        (),
        None if clearances is None else np.array(clearances),
        weights,
        clearance_margin_m,
    )
    order = np.lexsort((terms.d_min_m, -terms.score))[:max_candidates]
    return [_candidate(finger, i, cand_q, cand_tips, approach, pts, normals, terms) for i in order]


def _refine_touch(
    tips_at: Callable[[np.ndarray], np.ndarray],
    bvh: BVH,
    theta_out: float,
    theta_in: float,
    d_in: float,
    radius: float,
) -> float:
    """Joint angle where d_min first crosses the fingertip radius, between a free angle
    (d > r) and a touching one (d_in <= r), to `_TOUCH_TOL_M` in d_min.

    Bisection generalised to `_SECTIONS` parts per round: one batched BVH query per round
    costs about as much as a single-point one, so each round shrinks the bracket 16-fold
    instead of 2-fold (one round usually suffices from the sampling step). The touching side
    of the final bracket is returned when the tolerance cannot be met (d_min of a point cloud
    may jump), so the result never floats short of the surface.
    """
    for _ in range(_MAX_ROUNDS):
        if radius - d_in <= _TOUCH_TOL_M:
            return theta_in
        inner = np.linspace(theta_out, theta_in, _SECTIONS + 1)[1:-1]
        _, d = bvh.nearest_batch(tips_at(inner))
        hit = np.flatnonzero(d <= radius)
        k = int(hit[0]) if len(hit) else len(inner)
        if k > 0:
            theta_out = float(inner[k - 1])
            if d[k - 1] - radius <= _TOUCH_TOL_M:
                return theta_out  # free side, already within tolerance of touching
        if k < len(inner):
            theta_in, d_in = float(inner[k]), float(d[k])
    return theta_in


def _bisect_block(blocked: Callable[[float], bool], theta_free: float, theta_hit: float) -> float:
    """The free side of a collision boundary between a free angle and a colliding one, to
    `_BLOCK_TOL_RAD`. It is a boundary, not necessarily the first one: a collision interval
    wholly between two checked angles is not seen (see the module docstring)."""
    while theta_hit - theta_free > _BLOCK_TOL_RAD:
        mid = 0.5 * (theta_free + theta_hit)
        if blocked(mid):
            theta_hit = mid
        else:
            theta_free = mid
    return theta_free


def _tangent(tip: Callable[[float], np.ndarray], theta: float, lo: float, hi: float) -> np.ndarray:
    """Unit tangent of the arc at theta, toward increasing curl (one-sided at a limit)."""
    a, b = max(theta - _TANGENT_STEP_RAD, lo), min(theta + _TANGENT_STEP_RAD, hi)
    v = tip(b) - tip(a)
    n = np.linalg.norm(v)
    # A zero tangent (a degenerate arc) is passed on as zero: scoring then gives phi = 0.
    return v / n if n > 0.0 else v


def _candidate(
    finger: str,
    i: int,
    cand_q: np.ndarray,
    tips: np.ndarray,
    approach: np.ndarray,
    pts: np.ndarray,
    normals: np.ndarray,
    terms: ScoreTerms,
) -> FingerCandidate:
    row = {f.name: getattr(terms, f.name)[i].item() for f in fields(terms)}
    k = int(terms.nearest_index[i])
    return FingerCandidate(
        finger=finger,
        q_act=_readonly(cand_q[i]),
        tip_hand=_readonly(tips[i]),
        contact_hand=_readonly(pts[k]),
        normal_hand=_readonly(normals[k]),
        approach_hand=_readonly(approach[i]),
        d_min_m=float(terms.d_min_m[i]),
        score=float(terms.score[i]),
        terms=row,
    )
