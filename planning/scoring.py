"""Endpoint scoring for candidate fingertip trajectories (the paper's eqs. 17-21).

Each finger's RRT* yields several candidate endpoints t; the planner keeps the best under eq. 17

    s(t) = -alpha d_min(t) + beta phi(t) - gamma kappa(t),

with, all in the hand frame (`hand_base_link`), metres:

- d_min(t) = min_p |t - p| over the target's points (eq. 18), from the target's BVH (exact).
  The nearest point p* is the candidate's contact point; its index is kept.
- phi(t) = |n . a| (eq. 19): n the unit surface normal at p*, a the unit approach direction at
  t (the direction of the trajectory's last segment). |.| because the perceived normals point
  toward the camera, not necessarily outward, so pushing along n or against it align alike.
  phi is 0 when a (or n) is degenerate, i.e. of zero length: a trajectory that ends without
  moving has no approach direction, and scoring it as unaligned is the conservative choice.
- kappa(t) = occlusion(t) + clearance(t), each in [0, 1], so kappa is in [0, 2]. The paper
  only says kappa "penalizes occlusion or collision risk"; a sum keeps the two risks additive
  and independently weighable later (both are already on the same unit scale), where a max
  would hide a second risk behind the first.
  - occlusion is 1 when the contact p* is not on seen geometry: the segment from the camera
    origin to p* is blocked before it, by an obstacle's leaf box or one of the target's own
    leaf boxes (the slab test, eq. 20, `ray_aabb_batch`). A box blocks only if the segment
    enters it more than `contact_epsilon_m` before p* (t_enter < |p* - o| - epsilon): the
    boxes around the contact itself (and the surface p* lies on) are entered at or just before
    p*, and rounding or the box's thickness there must not make every contact self-occluded.
    The target leaf that holds p* is skipped for the same reason: it always contains p*, and
    for a curved patch the segment may enter it a whole leaf's size before p*. The boxes are
    not inflated (eq. 21's r is the fingertip's clearance, not the camera's line of sight).
  - clearance is max(0, (margin - c) / margin), clipped to [0, 1]: c the per-candidate minimum
    clearance (m) of the finger's other links, given by the caller (it comes from the
    collision model, which this pure module does not own). 0 at c >= margin, 1 at c <= 0.

Pure: arrays in, a frozen dataclass out; no I/O. Vectorised over the M candidates: one BVH
batch query for eq. 18, and one slab pass per chunk of distinct contacts against all boxes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from config.schema import ScoringWeights
from perception.bvh import BVH, ray_aabb_batch

# Upper bound on (contact, box) pairs per slab pass: the slab test makes a few (K, B, 3)
# temporaries, so chunking keeps memory near 100 MB whatever the counts.
_MAX_PAIRS_PER_PASS = 1 << 20


@dataclass(frozen=True, eq=False)
class ScoreTerms:
    """Eq. 17's terms and score per candidate, all (M,) and read-only.

    d_min_m: eq. 18, metres. nearest_index: index of the contact point p* in the target's
    points. phi: eq. 19 in [0, 1]. occlusion, clearance: kappa's two parts in {0, 1} and [0, 1].
    kappa: occlusion + clearance in [0, 2]. score: eq. 17.
    """

    d_min_m: np.ndarray
    nearest_index: np.ndarray
    phi: np.ndarray
    occlusion: np.ndarray
    clearance: np.ndarray
    kappa: np.ndarray
    score: np.ndarray


def _finite_array(x: np.ndarray, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (M, {', '.join(map(str, shape_tail))})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return a


def _check_scalar(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
    return v


def _unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of v scaled to unit length, and a mask of the rows that had a length at all.

    Each row is first divided by its largest |component| so that very short (or long) but
    non-zero vectors neither underflow nor overflow in the squared norm; zero rows stay zero.
    """
    scale = np.abs(v).max(axis=1) if len(v) else np.empty(0)
    ok = scale > 0.0
    u = np.zeros_like(v)
    u[ok] = v[ok] / scale[ok, None]
    u[ok] /= np.linalg.norm(u[ok], axis=1)[:, None]
    return u, ok


def alignment(normals: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """Eq. 19, phi = |n . a| per row, in [0, 1]; 0 where n or a has zero length.

    Both are normalised here (normals from perception are unit already; normalising costs
    little and keeps phi in range for any caller), and the result is clipped at 1 against
    rounding in the dot product of two unit vectors.
    """
    n, n_ok = _unit_rows(np.asarray(normals, dtype=np.float64))
    a, a_ok = _unit_rows(np.asarray(approach, dtype=np.float64))
    phi = np.minimum(np.abs(np.einsum("ij,ij->i", n, a)), 1.0)
    return np.where(n_ok & a_ok, phi, 0.0)


def clearance_term(link_clearance_m: np.ndarray, clearance_margin_m: float) -> np.ndarray:
    """kappa's clearance part, max(0, (margin - c) / margin) clipped to [0, 1].

    c = +inf (no link near anything) gives 0; a negative c (penetration) gives 1. With a zero
    margin the term is the limit as the margin shrinks to 0: 1 for c <= 0, 0 for c > 0.
    """
    c = np.asarray(link_clearance_m, dtype=np.float64)
    margin = _check_scalar(clearance_margin_m, "clearance_margin_m")
    if np.any(np.isnan(c)):
        raise ValueError("link_clearance_m must not contain NaN")
    if margin == 0.0:
        return np.where(c <= 0.0, 1.0, 0.0)
    # np.clip maps +inf to 0 and -inf to 1 without warnings: (margin - inf) / margin = -inf.
    return np.clip((margin - c) / margin, 0.0, 1.0)


def occluded(
    contacts: np.ndarray,
    camera_origin_hand: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    contact_epsilon_m: float,
    skip_box: np.ndarray | None = None,
) -> np.ndarray:
    """1.0 where the segment from the camera origin o to contact p is blocked, else 0.0.

    contacts (K, 3); boxes (B, 3) mins and maxs. A box blocks when the slab test (eq. 20) hits
    and the segment enters it at t_enter < |p - o| - epsilon (t in metres along the unit
    direction; a camera inside a box has t_enter < 0 and is blocked). skip_box (K,) optionally
    names one box index per contact that never blocks it (the contact's own leaf), -1 for none.
    A contact within epsilon of the camera (including at it) is never blocked: there is no
    segment left to block, and the zero direction of p = o would have no slab test.
    """
    p = np.asarray(contacts, dtype=np.float64)
    o = np.asarray(camera_origin_hand, dtype=np.float64)
    eps = _check_scalar(contact_epsilon_m, "contact_epsilon_m")
    k, b = len(p), len(box_min)
    out = np.zeros(k)
    if k == 0 or b == 0:
        return out
    seg = p - o
    u, ok = _unit_rows(seg)
    length = np.linalg.norm(seg, axis=1)
    reach = length - eps  # the segment up to epsilon before the contact
    todo = np.flatnonzero(ok & (reach > 0.0))
    if skip_box is None:
        skip_box = np.full(k, -1, dtype=np.int64)
    chunk = max(1, _MAX_PAIRS_PER_PASS // b)
    for start in range(0, len(todo), chunk):
        rows = todo[start : start + chunk]
        hit, t_enter, _ = ray_aabb_batch(
            np.broadcast_to(o, (len(rows), 3)), u[rows], box_min, box_max
        )
        # hit already requires t_exit >= 0 (the box is not behind the camera); the entry,
        # clamped at the camera, must lie on the segment short of the epsilon zone.
        blocks = hit & (np.maximum(t_enter, 0.0) < reach[rows, None])
        own = skip_box[rows]
        has_own = own >= 0
        blocks[np.flatnonzero(has_own), own[has_own]] = False
        out[rows] = blocks.any(axis=1)
    return out


def _leaf_of_points(bvh: BVH) -> np.ndarray:
    """(N,) the leaf id holding each point (the leaves partition the points)."""
    leaf = np.empty(len(bvh.leaf_indices), dtype=np.int64)
    leaf[bvh.leaf_indices] = np.repeat(np.arange(len(bvh.leaf_min)), np.diff(bvh.leaf_offsets))
    return leaf


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def score_candidates(
    candidates: np.ndarray,
    approach: np.ndarray,
    target_bvh: BVH,
    target_normals: np.ndarray,
    camera_origin_hand: np.ndarray,
    occluder_boxes: Sequence[tuple[np.ndarray, np.ndarray]],
    link_clearance_m: np.ndarray | None,
    weights: ScoringWeights,
    clearance_margin_m: float,
    contact_epsilon_m: float = 0.002,
) -> ScoreTerms:
    """Eq. 17 for M candidate fingertip endpoints, with the terms of eqs. 18-19 and kappa.

    candidates (M, 3): endpoints in the hand frame, metres. approach (M, 3): the direction of
    each trajectory's last segment (any length; zero length gives phi 0). target_bvh: the
    target's BVH over its hand-frame points; target_normals (N, 3) their unit normals.
    camera_origin_hand (3,): the camera centre in the hand frame. occluder_boxes: obstacle
    leaf boxes as (mins (B_i, 3), maxs (B_i, 3)) pairs, e.g. `BVH.leaf_boxes()` of each
    obstacle; the target's own leaves are added here. link_clearance_m (M,): each candidate's
    minimum clearance of the finger's other links (None: no clearance penalty). See the module
    docstring for each term and `contact_epsilon_m`.

    Raises ValueError for wrong shapes, NaN anywhere (inf too, except in link_clearance_m
    where +inf means "nothing near"), or a negative or non-finite margin or epsilon.
    """
    t = _finite_array(candidates, (3,), "candidates")
    a = _finite_array(approach, (3,), "approach")
    if len(a) != len(t):
        raise ValueError(f"approach has {len(a)} rows, candidates {len(t)}")
    normals = _finite_array(target_normals, (3,), "target_normals")
    if len(normals) != target_bvh.n_points:
        raise ValueError(f"target_normals has {len(normals)} rows, the BVH {target_bvh.n_points}")
    o = np.asarray(camera_origin_hand, dtype=np.float64)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ValueError("camera_origin_hand must be a finite (3,) vector")
    for name in ("alpha", "beta", "gamma"):
        _check_scalar(getattr(weights, name), f"weights.{name}")
    margin = _check_scalar(clearance_margin_m, "clearance_margin_m")
    eps = _check_scalar(contact_epsilon_m, "contact_epsilon_m")
    m = len(t)

    mins, maxs = [], []
    for i, (lo, hi) in enumerate(occluder_boxes):
        lo = _finite_array(lo, (3,), f"occluder_boxes[{i}] mins")
        hi = _finite_array(hi, (3,), f"occluder_boxes[{i}] maxs")
        if lo.shape != hi.shape:
            raise ValueError(f"occluder_boxes[{i}]: mins {lo.shape} and maxs {hi.shape} differ")
        mins.append(lo)
        maxs.append(hi)
    n_obstacle = sum(len(x) for x in mins)

    if link_clearance_m is None:
        clearance = np.zeros(m)
    else:
        c = np.asarray(link_clearance_m, dtype=np.float64)
        if c.shape != (m,):
            raise ValueError(f"link_clearance_m must have shape ({m},), got {c.shape}")
        clearance = clearance_term(c, margin)

    # Eq. 18: exact nearest point and distance.
    idx, d_min = target_bvh.nearest_batch(t)

    # Eq. 19 at the contact point.
    phi = alignment(normals[idx], a)

    # Occlusion depends only on the contact, and candidates often share one: test each
    # distinct contact once. The target's leaves come after the obstacles' boxes, so a
    # contact's own leaf is box n_obstacle + its leaf id.
    uniq, inverse = np.unique(idx, return_inverse=True)
    t_lo, t_hi = target_bvh.leaf_boxes(0.0)
    box_min = np.concatenate([*mins, t_lo]) if mins else t_lo
    box_max = np.concatenate([*maxs, t_hi]) if maxs else t_hi
    own = n_obstacle + _leaf_of_points(target_bvh)[uniq]
    occ = occluded(target_bvh.points[uniq], o, box_min, box_max, eps, own)[inverse.ravel()]

    kappa = occ + clearance
    score = -weights.alpha * d_min + weights.beta * phi - weights.gamma * kappa
    return ScoreTerms(
        d_min_m=_readonly(d_min),
        nearest_index=_readonly(idx.astype(np.int64)),
        phi=_readonly(phi),
        occlusion=_readonly(occ),
        clearance=_readonly(clearance),
        kappa=_readonly(kappa),
        score=_readonly(score),
    )


def best(terms: ScoreTerms) -> int:
    """Index of the highest eq. 17 score; ties go to the lower d_min, then the lower index,
    so the choice is deterministic. Raises ValueError when there are no candidates."""
    if len(terms.score) == 0:
        raise ValueError("no candidates to choose from")
    order = np.lexsort((np.arange(len(terms.score)), terms.d_min_m, -terms.score))
    return int(order[0])
