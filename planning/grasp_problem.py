"""One grasp problem, as every finger's planner sees it: the object and its surroundings in
the frame the hand will grasp from, with the camera's position for eq. 17's occlusion term.

Built once per plan from perception's `SceneModel` (and the wrist's grasp pose, when the wrist
moves), pickled to the pool's workers, and turned there into the collision scenes the sweeps
and the thumb's RRT* query (`contact_world`). Frozen, arrays read-only, metres.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from perception.bvh import BVH
from perception.types import Plane, Primitive, SceneModel
from planning.closing import ContactWorld, contact_world, primitive_bounds
from planning.collision import CollisionScene, plane_to_hand
from planning.grasp_types import readonly
from planning.hand_model import HandModel

_ids = itertools.count()


@dataclass(frozen=True, eq=False)
class GraspProblem:
    """The target (points, unit normals, their BVH, the fitted primitive), the obstacles'
    points, the support plane and the camera origin, all in the grasp frame (`grasp_T_hand`
    maps current-hand-frame points into it; identity when the wrist is fixed).

    `key` is unique per problem in this process, so a worker can keep the collision scenes of
    the problem it last saw and build them once for all the fingers it serves.
    `point_radius_m`: each perceived point stands for a ball this big (half the voxel size:
    the measured surface between neighbouring points). `palm_limit_x`: the palm's front along
    x, which the object cannot reach past (None: no such bound)."""

    key: str
    points: np.ndarray
    normals: np.ndarray
    bvh: BVH
    primitive: Primitive
    obstacles: tuple[np.ndarray, ...]
    plane: Plane | None
    camera_origin: np.ndarray
    grasp_T_hand: np.ndarray
    leaf_size: int
    point_radius_m: float = 0.0
    palm_limit_x: float | None = None

    def contact_world(self, model: HandModel) -> ContactWorld:
        """The target and environment scenes of `planning.closing`, without inflation (the
        probes carry the hand's own radii)."""
        lo, hi = self.bvh.leaf_boxes()
        target = CollisionScene(
            model,
            target_boxes=(lo, hi),
            primitive=self.primitive if self.primitive.kind != "none" else None,
        )
        t_lo, t_hi = lo.min(axis=0), hi.max(axis=0)
        prim = primitive_bounds(self.primitive)
        if prim is not None:
            t_lo, t_hi = np.minimum(t_lo, prim[0]), np.maximum(t_hi, prim[1])
        obstacles, o_bounds = None, None
        boxes = [BVH.build(p, self.leaf_size).leaf_boxes() for p in self.obstacles if len(p)]
        if boxes:
            obstacles = CollisionScene(model, obstacle_boxes=boxes)
            o_bounds = (
                np.min([b[0].min(axis=0) for b in boxes], axis=0),
                np.max([b[1].max(axis=0) for b in boxes], axis=0),
            )
        primitive = None
        if self.primitive.kind != "none":
            primitive = CollisionScene(model, primitive=self.primitive)
        return contact_world(
            target,
            (t_lo, t_hi),
            obstacles,
            o_bounds,
            None if self.plane is None else self.plane.normal,
            0.0 if self.plane is None else self.plane.offset,
            points=self.bvh,
            point_radius_m=self.point_radius_m,
            primitive=primitive,
            point_normals=self.normals,
        )

    def collision_scene(self, model: HandModel) -> CollisionScene:
        """Everything as one FCL scene (no inflation): the whole-hand consistency checks."""
        lo, hi = self.bvh.leaf_boxes()
        return CollisionScene(
            model,
            target_boxes=(lo, hi),
            primitive=self.primitive if self.primitive.kind != "none" else None,
            obstacle_boxes=[
                BVH.build(p, self.leaf_size).leaf_boxes() for p in self.obstacles if len(p)
            ],
            plane_hand=self.plane,
        )

    def normal_at(self, points: np.ndarray) -> np.ndarray:
        """The perceived normals (n, 3) of the target points nearest `points` (n, 3)."""
        idx, _ = self.bvh.nearest_batch(np.atleast_2d(np.asarray(points, dtype=np.float64)))
        return self.normals[idx]

    def to_hand(self, p_grasp: np.ndarray) -> np.ndarray:
        """Grasp-frame points (..., 3) back into the current hand frame."""
        hand_T_grasp = np.linalg.inv(self.grasp_T_hand)
        return np.asarray(p_grasp) @ hand_T_grasp[:3, :3].T + hand_T_grasp[:3, 3]

    def vectors_to_hand(self, v_grasp: np.ndarray) -> np.ndarray:
        return np.asarray(v_grasp) @ self.grasp_T_hand[:3, :3]


def conservative_primitive(
    prim: Primitive,
    camera_origin: np.ndarray,
    grow_m: float,
    unseen_depth_m: float,
    palm_limit_x: float | None,
) -> Primitive:
    """The primitive as the fingers must treat it: every surface grown by `grow_m` (the
    points it was fitted to are voxel centres, up to half a voxel inside the surface), and a
    box's unobserved depth (`size_observed` 0: only one face seen along that axis) extended
    away from the camera to `unseen_depth_m`, as the occluded space behind the seen face may
    be occupied that far, but never past `palm_limit_x` along the frame's x (the palm's front
    plus its gap: the object cannot reach into the hand). Perception's estimate stays the best
    guess of the centre; this is the envelope no finger may enter."""
    dims = dict(prim.dims)
    centre = np.asarray(prim.centre, dtype=np.float64).copy()
    axes = np.asarray(prim.axes, dtype=np.float64)
    if prim.kind == "box":
        size = np.asarray(dims["size_m"], dtype=np.float64).copy()
        seen = np.asarray(dims.get("size_observed", (1.0, 1.0, 1.0)), dtype=np.float64)
        for j in np.flatnonzero(seen == 0.0):
            a = axes[:, j]
            away = a if a @ (centre - camera_origin) >= 0.0 else -a
            near = centre - away * size[j] / 2  # the seen face's side stays where it is
            depth = max(size[j], unseen_depth_m)
            far = near + away * depth
            if palm_limit_x is not None and far[0] < palm_limit_x and away[0] < 0.0:
                depth = max(size[j], (near[0] - palm_limit_x) / -away[0])
            size[j] = depth
            centre = near + away * depth / 2
        dims["size_m"] = tuple(float(v) + 2 * grow_m for v in size)
    elif prim.kind in ("cylinder", "sphere"):
        dims["radius_m"] = float(dims["radius_m"]) + grow_m  # type: ignore[arg-type]
        if prim.kind == "cylinder":
            dims["height_m"] = float(dims["height_m"]) + 2 * grow_m  # type: ignore[arg-type]
    else:
        return prim
    return Primitive(prim.kind, centre, axes, dims, prim.rms_m)


def problem_from_scene(
    scene: SceneModel,
    leaf_size: int,
    grasp_T_hand: np.ndarray | None = None,
    point_radius_m: float = 0.0,
    *,
    grow_m: float = 0.0,
    unseen_depth_m: float = 0.0,
    palm_limit_x: float | None = None,
) -> GraspProblem:
    """The problem of a scene whose target was found (ValueError otherwise), moved into the
    grasp frame. With the identity (the fixed wrist) perception's own BVH is reused; a moved
    frame rebuilds it, as boxes do not stay axis-aligned under rotation. The primitive is
    made conservative (`conservative_primitive`) with the other arguments."""
    target = scene.target
    if target is None:
        raise ValueError("the scene has no target")
    T = np.eye(4) if grasp_T_hand is None else np.asarray(grasp_T_hand, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError("grasp_T_hand must be a finite 4x4 transform")
    R, t = T[:3, :3], T[:3, 3]
    identity = np.allclose(T, np.eye(4), atol=1e-12, rtol=0.0)
    points = target.points_hand if identity else target.points_hand @ R.T + t
    normals = target.normals_hand if identity else target.normals_hand @ R.T
    bvh = target.cluster.bvh if identity else BVH.build(points, leaf_size)
    prim = target.primitive_hand
    if not identity:
        prim = Primitive(prim.kind, R @ prim.centre + t, R @ prim.axes, prim.dims, prim.rms_m)
    plane = None
    if scene.support_plane_cam is not None:
        plane = plane_to_hand(scene.support_plane_cam, T @ scene.hand_T_cam)
    camera = (T @ scene.hand_T_cam)[:3, 3]
    prim = conservative_primitive(prim, camera, grow_m, unseen_depth_m, palm_limit_x)
    return GraspProblem(
        key=f"{scene.stamp_ns}-{next(_ids)}",
        points=readonly(points),
        normals=readonly(normals),
        bvh=bvh,
        primitive=prim,
        obstacles=tuple(
            readonly(c.points_hand if identity else c.points_hand @ R.T + t)
            for c in scene.obstacles
        ),
        plane=plane,
        camera_origin=readonly(camera),
        grasp_T_hand=readonly(T),
        leaf_size=leaf_size,
        point_radius_m=float(point_radius_m),
        palm_limit_x=None if palm_limit_x is None else float(palm_limit_x),
    )
