"""The hand's own geometry, to remove the fingers a hand-mounted camera sees.

The caller poses the URDF's collision primitives by forward kinematics at the frame's joint
state (`planning.hand_model.HandModel.hand_shape`) and hands them over as capsules (a segment
and a radius: each phalanx's cylinder with its end sphere, and the wrist) and oriented boxes
(the palm); perception only measures distances to them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.narrow import within


@dataclass(frozen=True, eq=False)
class HandShape:
    """Hand geometry in the hand frame at one configuration."""

    seg_a: np.ndarray  # (n, 3) capsule segment ends
    seg_b: np.ndarray  # (n, 3)
    radii: np.ndarray  # (n,)
    box_T: np.ndarray  # (m, 4, 4) hand_T_box
    box_half: np.ndarray  # (m, 3)

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """A box around all of it (capsules and boxes), for a cheap first cut."""
        r = self.radii[:, None]
        lo = [np.minimum(self.seg_a, self.seg_b) - r]
        hi = [np.maximum(self.seg_a, self.seg_b) + r]
        for T, h in zip(self.box_T, self.box_half, strict=True):
            reach = np.abs(T[:3, :3]) @ h
            lo.append((T[:3, 3] - reach)[None])
            hi.append((T[:3, 3] + reach)[None])
        return np.vstack(lo).min(axis=0), np.vstack(hi).max(axis=0)


def near_hand(points_hand: np.ndarray, shape: HandShape, margin_m: float) -> np.ndarray:
    """(N,) True where a point lies within `margin_m` of the hand's surface (or inside it)."""
    p = np.asarray(points_hand, dtype=float)
    out = np.zeros(len(p), dtype=bool)
    if len(p) == 0:
        return out
    lo, hi = shape.aabb
    cand = np.flatnonzero(within(p, lo - margin_m, hi + margin_m))
    if len(cand) == 0:
        return out
    q = p.take(cand, axis=0)
    # All capsules at once, by expanding |q - a - t d|^2: one (points x capsules) matrix per
    # term instead of a pass over the points per capsule (35 of them on the O7).
    a, d = shape.seg_a, shape.seg_b - shape.seg_a
    d2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    along = q @ d.T
    along -= np.einsum("ij,ij->i", a, d)  # (q - a) . d
    t = np.clip(along / d2, 0.0, 1.0)
    # |q - a|^2 - t (2 (q - a) . d - t |d|^2), in place: the matrices are the cost here.
    dist2 = q @ (-2.0 * a.T)
    dist2 += np.einsum("ij,ij->i", q, q)[:, None]
    dist2 += np.einsum("ij,ij->i", a, a)
    along *= 2.0
    along -= t * d2
    along *= t
    dist2 -= along
    hit = np.any(dist2 <= (shape.radii + margin_m) ** 2, axis=1)
    for T, h in zip(shape.box_T, shape.box_half, strict=True):
        local = (q - T[:3, 3]) @ T[:3, :3]
        reach = h + margin_m
        hit |= within(local, -reach, reach)
    out[cand] = hit
    return out
