"""How far below the object's top a contact lies: a finger that touches the top edge of an
object it should squeeze from the side slides over it, or presses down on it.

The thumb of a hand in the handshake pose closes from above, so on an object shorter than
the hand its sweep's first touch is the top edge (random_urdfs/389, 394, the bunny: the
planned thumb contacts lay 0.5-4 mm below the object's top, and the thumb passed over it or
pinned it to the table). The estimated normal there is the side's, so the contact looks
like a good one to the scoring.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def depth_below_top(
    points: np.ndarray, up: np.ndarray, contacts: np.ndarray, radius_m: float
) -> np.ndarray:
    """(m,) for each of the (m, 3) contacts, how far the highest of the (N, 3) target points
    within `radius_m` of its vertical line (along the unit `up`) lies above it: 0 when none
    lies above, inf when no point lies near that line at all (an unseen side: nothing to
    tell). Points and contacts in one frame, metres."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    out = np.full(len(c), np.inf)
    if len(c) == 0 or len(pts) == 0:
        return out
    # Heights along up, and positions in the plane across it: the line's neighbours are a
    # disc query there (a k-d tree: the thumb's 72 touches against 3000 points cost 17 ms as
    # one dense numpy batch).
    across = np.linalg.svd(np.eye(3) - np.outer(u, u))[0][:, :2]
    tree = cKDTree(pts @ across)
    heights = pts @ u
    for i, near in enumerate(tree.query_ball_point(c @ across, radius_m)):
        if near:
            out[i] = max(float(heights[near].max() - c[i] @ u), 0.0)
    return out


def below_rim(
    points: np.ndarray,
    up: np.ndarray | None,
    contacts: np.ndarray,
    depth_m: float,
    radius_m: float,
) -> np.ndarray:
    """(m,) bool: the contact lies at least `depth_m` below the object's top around it
    (`depth_below_top`). All True without a support plane (no "up") or with depth_m 0."""
    c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    if up is None or depth_m <= 0.0:
        return np.ones(len(c), dtype=bool)
    return depth_below_top(points, up, c, radius_m) >= depth_m
