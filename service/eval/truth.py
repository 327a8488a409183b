"""Judging against the simulator's ground truth: signed distances to the true objects of a
frame's truth.json, and how deep the hand's collision geometry reaches into them."""

from __future__ import annotations

import numpy as np


def object_sdf(points: np.ndarray, obj: dict) -> np.ndarray:
    """(n,) signed distance (m; negative inside) of hand-frame points (n, 3) to a truth.json
    object of a catalogue shape (cylinder: radius, height along its z; box: size; sphere:
    radius). Raises ValueError for other shapes (meshes have no analytic distance)."""
    T = np.asarray(obj["hand_T_obj"], dtype=np.float64)
    local = (np.atleast_2d(np.asarray(points, dtype=np.float64)) - T[:3, 3]) @ T[:3, :3]
    shape = obj["shape"]
    kind = shape["kind"]
    if kind == "cylinder":
        dr = np.linalg.norm(local[:, :2], axis=1) - float(shape["radius"])
        dz = np.abs(local[:, 2]) - float(shape["height"]) / 2
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
        return outside + np.minimum(np.maximum(dr, dz), 0.0)
    if kind == "box":
        q = np.abs(local) - np.asarray(shape["size"], dtype=np.float64) / 2
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    if kind == "sphere":
        return np.linalg.norm(local, axis=1) - float(shape["radius"])
    raise ValueError(f"no analytic distance for a {kind!r} object")


def hand_penetration(
    model, q_act: np.ndarray, hand_T_base: np.ndarray, obj: dict, samples: int = 25
) -> float:
    """The deepest point of the hand's collision capsules inside the object (m, <= 0; 0 when
    nothing is inside), the hand at joints q_act with its base at hand_T_base in the frame the
    truth is given in. Each capsule's axis is sampled `samples` times, the palm box's faces on
    a grid about 4 mm apart (so an object pressing into a face shows to within 1-2 mm)."""
    shape = model.hand_shape(np.asarray(q_act, dtype=np.float64))
    T = np.asarray(hand_T_base, dtype=np.float64)
    worst = 0.0
    for a, b, r in zip(shape.seg_a, shape.seg_b, shape.radii, strict=True):
        pts = np.linspace(a, b, samples) @ T[:3, :3].T + T[:3, 3]
        worst = min(worst, float((object_sdf(pts, obj) - r).min()))
    for box_T, half in zip(shape.box_T, shape.box_half, strict=True):
        pts = box_surface(half) @ box_T[:3, :3].T + box_T[:3, 3]
        pts = pts @ T[:3, :3].T + T[:3, 3]
        worst = min(worst, float(object_sdf(pts, obj).min()))
    return worst


def box_surface(half: np.ndarray, spacing_m: float = 0.004) -> np.ndarray:
    """(n, 3) points on the faces of a box of half-extents `half`, in its own frame."""
    pts = []
    for axis in range(3):
        u, v = [i for i in range(3) if i != axis]
        gu = np.linspace(-half[u], half[u], max(2, int(np.ceil(2 * half[u] / spacing_m)) + 1))
        gv = np.linspace(-half[v], half[v], max(2, int(np.ceil(2 * half[v] / spacing_m)) + 1))
        uu, vv = np.meshgrid(gu, gv)
        for sign in (-1.0, 1.0):
            face = np.zeros((uu.size, 3))
            face[:, u], face[:, v], face[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
            pts.append(face)
    return np.vstack(pts)
