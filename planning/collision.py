"""The FCL collision model: the hand's collision primitives against the perceived scene, all
in the hand frame (`hand_base_link`).

Hand. One `fcl.CollisionObject` per collision element of the URDF, exactly as written there:
each phalanx is an `fcl.Cylinder` (its shaft) plus an `fcl.Sphere` (its end knuckle), the palm
an `fcl.Box`, the wrist an `fcl.Cylinder`. Fusing shaft and knuckle into one `fcl.Capsule`
would add a hemisphere at the shaft's proximal end that the URDF does not have (8 mm beyond the
index MCP into the palm, for instance), so distances would disagree with pybullet and the
open-pose self-collision filter; keeping the URDF's own shapes costs 36 objects instead of 19,
and only the few that pass the broad phase are ever posed in FCL. The objects are made once;
a new configuration only rewrites their rotations and translations.

Scene ("parts", each named in the reports):
- `target`: the target's BVH leaves as boxes, grown by `inflate_m` (eq. 21: h' = h + r), in a
  `DynamicAABBTreeCollisionManager`;
- `target_primitive`: the fitted cylinder / box / sphere that covers the unseen back (optional);
- `obstacle_<i>`: each obstacle's BVH leaves, like the target;
- `support_plane`: the support plane as a half-space (the side against its normal is solid).

`inflate_m` grows every part alike (the primitive's radius and sizes, the plane's offset), so
that a fingertip sphere of radius r can be checked as its centre point: build the scene with
inflate_m = r for fingertip-centre queries (`point_clearance`, `segment_collides` with radius
0), and with inflate_m = 0 for the real hand geometry, or accept the r of margin.

The plane is analytic, not FCL. python-fcl 0.7 (measured here): `distance()` between any
shape and an `fcl.Halfspace` or `fcl.Plane` crashes the interpreter (segfault); `collide()`
works, but `fcl.Plane` is two-sided (a hand wholly beneath it reports no contact); a large thin
box makes GJK lose precision. Every hand primitive is centrally symmetric, so its signed
distance to a plane is exact in closed form, n . c + d - (support extent along n), and that
serves collide and distance alike (the tests check it against `fcl.Halfspace` collisions).

Queries: a numpy broad phase first (each primitive's AABB against each part's AABB and the
plane), FCL only for the survivors (each part's AABB tree, then the shape pair). FCL's
`distance()` is unreliable once shapes overlap, so a distance is only asked for after
`collide()` said no, and an overlap reports 0. Even apart, its GJK sometimes stops early with
an overestimate that depends on the argument order (`_both_ways`), so every narrow-phase
distance is asked both ways and the smaller kept.

Moving the hand. Hand queries take an optional `base_T`, the hand base's pose in the scene's
frame (the frame the scene was perceived in), so a wrist planner checks the hand at another
base pose against the unchanged scene: every shape is posed as base_T @ FK(q). `None` is the
identity and exactly the fixed-wrist query.

Not thread-safe (one HandModel, cached poses); make one scene per worker.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import fcl
import numpy as np
import pinocchio as pin

from config.urdf_read import read_collisions, read_joints
from perception.bvh import BVH
from perception.types import Plane, Primitive

if TYPE_CHECKING:
    from config.schema import PlanningSettings
    from perception.types import Cluster, SceneModel
    from planning.hand_model import HandModel

PALM = "hand_base_link"
TARGET = "target"
TARGET_PRIMITIVE = "target_primitive"
SUPPORT_PLANE = "support_plane"

_CREQ = fcl.CollisionRequest()  # read-only, shared: a boolean answer needs no contacts
_DREQ = fcl.DistanceRequest()
_AXES = np.eye(3)
_POINT_BLOCK = 128  # points per block in dense point-to-leaf distances
# Spacing (m) of the samples along a capsule's segment in leaf lower bounds: the bound is loose
# by at most half of it, which only costs an extra narrow-phase call now and then.
_BOUND_STEP = 0.002


@dataclass(frozen=True)
class CollisionReport:
    """The whole hand against the scene at one configuration.

    `pairs` holds each (hand link, scene part) in contact once, sorted; the palm and the wrist
    are both `hand_base_link`. `min_distance_m` is 0 when anything collides, the smallest
    hand-to-scene distance otherwise (inf for an empty scene), None when not asked for."""

    collides: bool
    pairs: tuple[tuple[str, str], ...]
    min_distance_m: float | None


@dataclass(frozen=True)
class Clearance:
    """Distance from one thing (a link, a swept sphere) to the scene: `distance_m` >= 0, 0 when
    `collides`; `part` names the nearest scene part ("" and inf for an empty scene)."""

    distance_m: float
    collides: bool
    part: str


def _first_hit(o1: fcl.CollisionObject, o2: fcl.CollisionObject, data: fcl.CollisionData) -> bool:
    """Manager callback: narrow phase on one candidate pair, stop at the first contact."""
    fcl.collide(o1, o2, data.request, data.result)
    return bool(data.result.is_collision)


def _both_ways(a: fcl.CollisionObject, b: fcl.CollisionObject, result: fcl.DistanceResult) -> float:
    """FCL's distance between two separated shapes, asked in both argument orders.

    Its GJK stops early now and then (measured: about 1 in 1000 cylinder-box pairs, either
    order, overestimating by up to 15 mm) and returns an upper bound; in every such case seen
    the other order was right. The result keeps the smaller (python-fcl only lowers it)."""
    fcl.distance(a, b, _DREQ, result)
    fcl.distance(b, a, _DREQ, result)
    return float(result.min_distance)


def _point_box_distance(
    p: np.ndarray, centre: np.ndarray, R: np.ndarray, half: np.ndarray
) -> np.ndarray:
    """Distance from points (m, 3) to a solid oriented box (0 inside)."""
    local = (p - centre) @ R
    return np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)


def _aabb_gap(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """Distance between AABBs (broadcast over leading axes; 0 when they overlap): a lower bound
    on the distance between anything inside them."""
    gap = np.maximum(np.maximum(lo_b - hi_a, lo_a - hi_b), 0.0)
    return np.sqrt(np.sum(gap * gap, axis=-1))


@functools.lru_cache(maxsize=64)
def _unit_steps(k: int) -> np.ndarray:
    """(k, 1) evenly spaced parameters on [0, 1], cached: a capsule needs them per query."""
    steps = np.linspace(0.0, 1.0, k)[:, None]
    steps.setflags(write=False)
    return steps


@dataclass(frozen=True, eq=False)
class _Query:
    """A posed query shape for the narrow phase, with what bounds its distance from below:
    its AABB, and a capsule (segment a-b, radius) that contains it."""

    obj: fcl.CollisionObject
    lo: np.ndarray
    hi: np.ndarray
    seg_a: np.ndarray
    seg_b: np.ndarray
    radius: float
    box_like: bool = False


class _Boxes:
    """A set of axis-aligned boxes (BVH leaves) in FCL's dynamic AABB tree."""

    def __init__(self, name: str, lo: np.ndarray, hi: np.ndarray) -> None:
        self.name = name
        self.box_lo = np.ascontiguousarray(lo, dtype=float)
        self.box_hi = np.ascontiguousarray(hi, dtype=float)
        self.lo = self.box_lo.min(axis=0)
        self.hi = self.box_hi.max(axis=0)
        self._centre = np.ascontiguousarray(((self.box_lo + self.box_hi) / 2).T)  # (3, L)
        self._half = np.ascontiguousarray(((self.box_hi - self.box_lo) / 2).T)
        self._fcl: tuple[list[fcl.CollisionObject], fcl.DynamicAABBTreeCollisionManager] | None
        self._fcl = None

    def _fcl_objects(
        self,
    ) -> tuple[list[fcl.CollisionObject], fcl.DynamicAABBTreeCollisionManager]:
        """The leaves as FCL boxes in a dynamic AABB tree, made on first use: a scene used
        only for point distances (the closing sweeps' probes) never pays for them."""
        if self._fcl is None:
            # Each object keeps its own geometry alive (python-fcl holds a reference).
            objects = [
                fcl.CollisionObject(fcl.Box(*(b - a)), fcl.Transform(_AXES, (a + b) / 2))
                for a, b in zip(self.box_lo, self.box_hi, strict=True)
            ]
            manager = fcl.DynamicAABBTreeCollisionManager()
            manager.registerObjects(objects)
            manager.setup()
            self._fcl = (objects, manager)
        return self._fcl

    def collides(self, obj: fcl.CollisionObject) -> bool:
        data = fcl.CollisionData(request=_CREQ)
        self._fcl_objects()[1].collide(obj, data, _first_hit)
        return bool(data.result.is_collision)

    def distance(self, query: _Query, bound: float = np.inf) -> float:
        """Distance to the nearest leaf (inf if none is nearer than `bound`), by FCL on the
        leaves in order of a numpy lower bound, pruned by the best so far. (The manager's own
        distance traversal called back into Python for about 36 leaves per query on a
        256-leaf surface, as measured; this visits about 5.) Call only after `collides` is
        False: FCL's distance is meaningless for overlapping shapes."""
        lower = self._lower_bounds(query)
        result = fcl.DistanceResult()
        objects = self._fcl_objects()[0]
        for i in np.argsort(lower):
            if lower[i] >= min(result.min_distance, bound):
                break
            _both_ways(query.obj, objects[i], result)
        d = float(result.min_distance)
        return max(d, 0.0) if d < bound else np.inf

    def _lower_bounds(self, query: _Query) -> np.ndarray:
        """(L,) lower bounds on the query's distance to each leaf: the distance of the capsule
        that contains it (of its AABB for a box). The capsule's segment is sampled every
        `_BOUND_STEP` at most; its distance to a box changes by at most the segment length per
        unit of the parameter, so the sampled minimum less half a step is a lower bound."""
        if query.box_like:  # a capsule around a box is loose; its AABB is the better bound
            return _aabb_gap(query.lo, query.hi, self.box_lo, self.box_hi)
        a, b = query.seg_a, query.seg_b
        length = float(np.linalg.norm(b - a))
        k = 1 if length == 0.0 else 2 + int(length / _BOUND_STEP)
        samples = a + _unit_steps(k) * (b - a)
        slack = length / (2 * (k - 1)) if k > 1 else 0.0
        return np.sqrt(self._d2(samples).min(axis=0)) - slack - query.radius

    def _d2(self, p: np.ndarray) -> np.ndarray:
        """(m, L) squared distances from points to every leaf, one axis at a time on
        contiguous rows (several times faster than (m, L, 3) broadcasting)."""
        acc = None
        for ax in range(3):
            d = p[:, ax, None] - self._centre[ax][None]
            np.abs(d, out=d)
            d -= self._half[ax]
            np.maximum(d, 0.0, out=d)
            d *= d
            if acc is None:
                acc = d
            else:
                acc += d
        return acc  # type: ignore[return-value]

    def point_distance(self, p: np.ndarray) -> np.ndarray:
        # In blocks of points, so that each (block, L) array stays in cache.
        out = np.empty(len(p))
        for start in range(0, len(p), _POINT_BLOCK):
            out[start : start + _POINT_BLOCK] = self._d2(p[start : start + _POINT_BLOCK]).min(1)
        return np.sqrt(out)


class _Solid:
    """One fitted primitive (cylinder, box or sphere) as a single FCL shape."""

    def __init__(self, name: str, primitive: Primitive, inflate_m: float) -> None:
        self.name = name
        self.kind = primitive.kind
        R = np.asarray(primitive.axes, dtype=float)
        if np.linalg.det(R) < 0:  # fitted axes may be a left-handed frame; FCL needs a rotation
            R = R * np.array([-1.0, 1.0, 1.0])
        self.R = R
        self.centre = np.asarray(primitive.centre, dtype=float)
        r = float(inflate_m)
        dims = primitive.dims
        if self.kind == "cylinder":
            self.radius = float(dims["radius_m"]) + r  # type: ignore[arg-type]
            self.half_height = float(dims["height_m"]) / 2 + r  # type: ignore[arg-type]
            geom = fcl.Cylinder(self.radius, 2 * self.half_height)
            a = R[:, 2]
            reach = self.radius * np.sqrt(np.maximum(1 - a * a, 0.0)) + self.half_height * abs(a)
        elif self.kind == "box":
            self.half = np.asarray(dims["size_m"], dtype=float) / 2 + r
            geom = fcl.Box(*(2 * self.half))
            reach = np.abs(R) @ self.half
        elif self.kind == "sphere":
            self.radius = float(dims["radius_m"]) + r  # type: ignore[arg-type]
            geom = fcl.Sphere(self.radius)
            reach = np.full(3, self.radius)
        else:
            raise ValueError(f"no collision shape for a primitive of kind {self.kind!r}")
        self.lo, self.hi = self.centre - reach, self.centre + reach
        self._object = fcl.CollisionObject(geom, fcl.Transform(R, self.centre))

    def collides(self, obj: fcl.CollisionObject) -> bool:
        return fcl.collide(obj, self._object, _CREQ, fcl.CollisionResult()) > 0

    def distance(self, query: _Query, bound: float = np.inf) -> float:
        del bound  # one shape: nothing to prune
        return max(_both_ways(query.obj, self._object, fcl.DistanceResult()), 0.0)

    def point_distance(self, p: np.ndarray) -> np.ndarray:
        if self.kind == "box":
            return _point_box_distance(p, self.centre, self.R, self.half)
        local = (p - self.centre) @ self.R
        if self.kind == "sphere":
            return np.maximum(np.linalg.norm(local, axis=1) - self.radius, 0.0)
        radial = np.maximum(np.linalg.norm(local[:, :2], axis=1) - self.radius, 0.0)
        axial = np.maximum(np.abs(local[:, 2]) - self.half_height, 0.0)
        return np.hypot(radial, axial)


@dataclass(frozen=True, eq=False)
class _HalfSpace:
    """n . p + offset >= 0 is free (n unit, toward the free side); offset already inflated."""

    normal: np.ndarray
    offset: float


class _HandShapes:
    """The hand's collision elements: their link-local poses, their dimensions in a form that
    gives any support extent in closed form, and one FCL object each."""

    def __init__(self, model: HandModel) -> None:
        shapes = _collisions(str(model.urdf_path))
        self.links: tuple[str, ...] = tuple(dict.fromkeys(s.link for s in shapes))
        link_index = {name: i for i, name in enumerate(self.links)}
        n = len(shapes)
        self.shape_link = tuple(s.link for s in shapes)
        self.shape_link_index = np.array([link_index[s.link] for s in shapes])
        self.link_T_shape = np.zeros((n, 4, 4))
        # Support extent along a unit direction e (R = hand_R_shape, a = R[:, 2] its axis):
        # box: sum_j half_j |e . R_j|; cylinder: disc sqrt(1 - (e . a)^2) + half_len |e . a|;
        # sphere: ball. Every shape is one of the three, the others' terms are zero.
        self.box_half = np.zeros((n, 3))
        self.disc = np.zeros(n)
        self.ball = np.zeros(n)
        self.half_len = np.zeros(n)
        self.objects: list[fcl.CollisionObject] = []
        for i, s in enumerate(shapes):
            self.link_T_shape[i, :3, :3] = pin.rpy.rpyToMatrix(*s.rpy)
            self.link_T_shape[i, :3, 3] = s.xyz
            self.link_T_shape[i, 3, 3] = 1.0
            if s.kind == "box":
                self.box_half[i] = np.asarray(s.size) / 2
                geom = fcl.Box(*s.size)
            elif s.kind == "cylinder":
                self.disc[i], self.half_len[i] = s.radius, s.length / 2
                geom = fcl.Cylinder(s.radius, s.length)
            else:
                self.ball[i] = s.radius
                geom = fcl.Sphere(s.radius)
            self.objects.append(fcl.CollisionObject(geom, fcl.Transform()))
        # The capsule around each shape (its axis segment, this radius), for lower bounds: a
        # sphere is its own capsule, a cylinder sits in the capsule on its axis, a box in the
        # sphere of its half-diagonal (weak, but the palm's AABB gap is exact: it is axis-aligned
        # in the hand frame).
        self.core_radius = self.disc + self.ball + np.linalg.norm(self.box_half, axis=1)
        self.is_box = [bool(np.any(h > 0)) for h in self.box_half]
        self.by_link: dict[str, np.ndarray] = {
            name: np.flatnonzero(self.shape_link_index == k) for k, name in enumerate(self.links)
        }

    def extent(self, R: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Support extents (n, k) of every shape, posed with rotations R (n, 3, 3), along unit
        directions dirs (k, 3): half the shape's width along each direction."""
        proj = np.abs(np.matmul(dirs, R))  # |e . R_j| (n, k, 3); matmul beats einsum here
        axial = proj[..., 2]
        disc = self.disc[:, None] * np.sqrt(np.maximum(1.0 - axial * axial, 0.0))
        return (
            (proj @ self.box_half[:, :, None])[..., 0]
            + disc
            + self.ball[:, None]
            + self.half_len[:, None] * axial
        )


_SELF_PAIRS: dict[str, tuple[np.ndarray, tuple[tuple[str, str], ...]]] = {}


@functools.lru_cache(maxsize=8)
def _collisions(urdf: str) -> tuple:
    """The URDF's collision shapes, parsed once per file (frozen records)."""
    return tuple(read_collisions(urdf))


def _link_parents(model: HandModel) -> dict[str, str]:
    return {j.child: j.parent for j in read_joints(model.urdf_path).values()}


class CollisionScene:
    """The hand against one scene, in the hand frame. Build with `from_parts` or `from_scene`.

    Hand queries take the 7 actuated joint angles (`config.o7.ACTUATED_JOINTS` order) and,
    optionally, the hand base's pose `base_T` in the scene's frame; the last (q, base_T)'s
    poses are cached, so several queries at one configuration pose the hand once, and the FK
    of the last q is kept on its own, so moving only the base skips it."""

    def __init__(
        self,
        model: HandModel,
        *,
        target_boxes: tuple[np.ndarray, np.ndarray] | None = None,
        primitive: Primitive | None = None,
        obstacle_boxes: Sequence[tuple[np.ndarray, np.ndarray]] = (),
        plane_hand: Plane | None = None,
        inflate_m: float = 0.0,
    ) -> None:
        """Boxes come as (mins (L, 3), maxs (L, 3)) before inflation; every part is grown by
        `inflate_m` here (module docstring)."""
        r = float(inflate_m)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"inflate_m must be finite and >= 0, got {inflate_m}")
        self.model = model
        self.inflate_m = r
        self._hand = _HandShapes(model)
        parts: list[_Boxes | _Solid] = []

        def boxes(name: str, lo_hi: tuple[np.ndarray, np.ndarray]) -> None:
            lo, hi = (np.asarray(a, dtype=float).reshape(-1, 3) for a in lo_hi)
            if len(lo):
                parts.append(_Boxes(name, lo - r, hi + r))

        if target_boxes is not None:
            boxes(TARGET, target_boxes)
        if primitive is not None and primitive.kind != "none":
            parts.append(_Solid(TARGET_PRIMITIVE, primitive, r))
        for i, lo_hi in enumerate(obstacle_boxes):
            boxes(f"obstacle_{i}", lo_hi)
        self._parts: tuple[_Boxes | _Solid, ...] = tuple(parts)
        self._parts_lo = np.array([p.lo for p in parts]).reshape(-1, 3)
        self._parts_hi = np.array([p.hi for p in parts]).reshape(-1, 3)
        self._plane: _HalfSpace | None = None
        if plane_hand is not None:
            n = np.asarray(plane_hand.normal, dtype=float)
            norm = float(np.linalg.norm(n))
            if not norm > 0:
                raise ValueError("the support plane's normal must be non-zero")
            self._plane = _HalfSpace(n / norm, float(plane_hand.offset) / norm - r)
        self._dirs = _AXES if self._plane is None else np.vstack([_AXES, self._plane.normal])

        n = len(self._hand.objects)
        self._q_key: bytes | None = None  # the posed (q, base_T), see `_pose`
        self._fk_key: bytes | None = None  # the q behind _T_fk
        self._T_fk = np.zeros((n, 4, 4))  # each shape at the last q, base at the identity
        self._T = np.zeros((n, 4, 4))  # each shape as posed: base_T @ _T_fk
        self._lo = np.zeros((n, 3))
        self._hi = np.zeros((n, 3))
        self._seg_a = np.zeros((n, 3))  # each shape's axis segment (a point for non-cylinders)
        self._seg_b = np.zeros((n, 3))
        self._plane_gap = np.full(n, np.inf)  # signed distance of each shape to the plane
        # Per-shape views into _T (rewritten in place), and which FCL objects hold the
        # current pose: plain lists, as indexing them per shape is the hot path.
        self._R = [self._T[i, :3, :3] for i in range(n)]
        self._t = [self._T[i, :3, 3] for i in range(n)]
        self._in_fcl = [False] * n
        # The allowed pairs depend on the hand alone (and cost some 3 ms of FCL calls at the
        # open pose): computed once per URDF and process, as every plan builds new scenes.
        key = str(model.urdf_path)
        if key not in _SELF_PAIRS:
            pairs = self._allowed_self_pairs()
            links = self._hand.shape_link
            names = tuple(dict.fromkeys((links[a], links[b]) for a, b in pairs))
            _SELF_PAIRS[key] = (pairs, names)
        self._self_pairs, self.self_collision_pairs = _SELF_PAIRS[key]
        """The link pairs `self_collision` checks (different fingers, and the palm against
        finger links not attached to it, minus pairs already touching at the open pose)."""

    # --- construction ----------------------------------------------------------------------

    @classmethod
    def from_parts(
        cls,
        model: HandModel,
        target_points_hand: np.ndarray | None = None,
        primitive: Primitive | None = None,
        obstacles_points: Iterable[np.ndarray] = (),
        plane_hand: Plane | None = None,
        leaf_size: int = 16,
        inflate_m: float = 0.0,
    ) -> CollisionScene:
        """A scene from raw hand-frame point sets (a BVH is built over each), an optional
        target primitive and an optional support plane (hand frame)."""

        def leaves(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return BVH.build(np.asarray(points, dtype=float), leaf_size).leaf_boxes()

        target = None
        if target_points_hand is not None and len(target_points_hand):
            target = leaves(target_points_hand)
        obstacles = [leaves(p) for p in obstacles_points if len(p)]
        return cls(
            model,
            target_boxes=target,
            primitive=primitive,
            obstacle_boxes=obstacles,
            plane_hand=plane_hand,
            inflate_m=inflate_m,
        )

    @classmethod
    def from_scene(
        cls,
        model: HandModel,
        scene: SceneModel,
        settings: PlanningSettings | None = None,
        *,
        inflate_m: float | None = None,
        use_primitive: bool = True,
    ) -> CollisionScene:
        """A scene from perception's output: the target's and obstacles' BVH leaves (hand
        frame), the target's primitive if `use_primitive`, the support plane moved into the
        hand frame. `inflate_m` defaults to the configured fingertip radius (eq. 21), or 0
        without settings."""
        if inflate_m is None:
            inflate_m = settings.hand.fingertip_radius_m if settings is not None else 0.0

        def leaves(cluster: Cluster) -> tuple[np.ndarray, np.ndarray]:
            return cluster.bvh.leaf_boxes()

        target = scene.target
        plane = None
        if scene.support_plane_cam is not None:
            plane = plane_to_hand(scene.support_plane_cam, scene.hand_T_cam)
        return cls(
            model,
            target_boxes=leaves(target.cluster) if target is not None else None,
            primitive=target.primitive_hand if (target is not None and use_primitive) else None,
            obstacle_boxes=[leaves(c) for c in scene.obstacles],
            plane_hand=plane,
            inflate_m=inflate_m,
        )

    @property
    def part_names(self) -> tuple[str, ...]:
        names = tuple(p.name for p in self._parts)
        return names + ((SUPPORT_PLANE,) if self._plane is not None else ())

    # --- posing the hand -------------------------------------------------------------------

    def _pose(self, q_act: np.ndarray, base_T: np.ndarray | None = None) -> None:
        """Pose every hand shape at q_act with the hand base at base_T (scene frame; None is
        the identity). The FK result is kept apart from the base pose, so a wrist search that
        moves the base at a fixed q runs FK once and then only one (n, 4, 4) product a pose."""
        q = np.asarray(q_act, dtype=float)
        if q.shape != (len(self.model.actuated_joint_names),) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_act must be 7 finite joint angles, got shape {q.shape}")
        q_key = q.tobytes()
        B = None if base_T is None else _checked_base(base_T)
        # The two key lengths differ, so a posed base can never alias the identity's key.
        key = q_key if B is None else q_key + B.tobytes()
        if key == self._q_key:
            return
        if q_key != self._fk_key:
            poses = self.model.frame_poses(q)
            hand_T_link = np.stack([poses[name] for name in self._hand.links])
            np.matmul(
                hand_T_link[self._hand.shape_link_index], self._hand.link_T_shape, out=self._T_fk
            )
            self._fk_key = q_key
        if B is None:
            self._T[:] = self._T_fk
        else:
            np.matmul(B, self._T_fk, out=self._T)
        R, t = self._T[:, :3, :3], self._T[:, :3, 3]
        # One pass for the AABB half-widths (x, y, z) and, with a plane, the reach along n.
        reach = self._hand.extent(R, self._dirs)
        np.subtract(t, reach[:, :3], out=self._lo)
        np.add(t, reach[:, :3], out=self._hi)
        along = self._T[:, :3, 2] * self._hand.half_len[:, None]
        np.subtract(t, along, out=self._seg_a)
        np.add(t, along, out=self._seg_b)
        if self._plane is not None:
            n = self._plane.normal
            self._plane_gap = t @ n + self._plane.offset - reach[:, 3]
        self._in_fcl = [False] * len(self._in_fcl)  # posed lazily: broad-phase survivors only
        self._q_key = key

    def _fcl(self, i: int) -> fcl.CollisionObject:
        obj = self._hand.objects[i]
        if not self._in_fcl[i]:
            obj.setRotation(self._R[i])
            obj.setTranslation(self._t[i])
            self._in_fcl[i] = True
        return obj

    # --- hand against scene ----------------------------------------------------------------

    def hand_collides(
        self, q_act: np.ndarray, *, distance: bool = True, base_T: np.ndarray | None = None
    ) -> CollisionReport:
        """Every (link, part) in contact at q_act, and the hand's clearance if `distance`
        (skipping it saves the distance queries when only the yes/no matters). `base_T` (4x4,
        rigid) poses the hand base in the scene's frame, so a moved wrist is checked against
        the scene as perceived; None is the identity (the hand where the scene was seen)."""
        self._pose(q_act, base_T)
        links = self._hand.shape_link
        found: set[tuple[str, str]] = set()
        overlap = np.all(
            (self._lo[:, None] <= self._parts_hi[None])
            & (self._parts_lo[None] <= self._hi[:, None]),
            axis=2,
        )
        for i, p in zip(*np.nonzero(overlap), strict=True):
            part = self._parts[p]
            pair = (links[i], part.name)
            if pair not in found and part.collides(self._fcl(int(i))):
                found.add(pair)
        for i in np.flatnonzero(self._plane_gap <= 0.0):
            found.add((links[i], SUPPORT_PLANE))
        pairs = tuple(sorted(found))
        if pairs:
            return CollisionReport(True, pairs, 0.0)
        if not distance:
            return CollisionReport(False, (), None)
        every = np.arange(len(links))
        return CollisionReport(False, (), self._clearance(every).distance_m)

    def link_distances(
        self,
        q_act: np.ndarray,
        links: Iterable[str] | None = None,
        *,
        base_T: np.ndarray | None = None,
    ) -> dict[str, Clearance]:
        """Each link's clearance to the scene at q_act (all links with collision geometry by
        default; `hand_base_link` is the palm and wrist), the base posed at `base_T` as in
        `hand_collides`."""
        self._pose(q_act, base_T)
        names = self._hand.links if links is None else tuple(links)
        unknown = [n for n in names if n not in self._hand.by_link]
        if unknown:
            raise KeyError(f"links without collision geometry: {unknown}")
        return {n: self._clearance(self._hand.by_link[n]) for n in names}

    def _clearance(self, shapes: np.ndarray) -> Clearance:
        """Smallest distance from a set of posed hand shapes to the scene. Candidates (shape,
        part) are visited by their AABB lower bound and pruned by the best so far; a pair
        whose boxes overlap is checked with collide() before any distance()."""
        best, part = np.inf, ""
        if self._plane is not None and len(shapes):
            k = int(np.argmin(self._plane_gap[shapes]))
            g = float(self._plane_gap[shapes[k]])
            if g <= 0.0:
                return Clearance(0.0, True, SUPPORT_PLANE)
            best, part = g, SUPPORT_PLANE
        if not self._parts:
            return Clearance(best, False, part)
        lower = _aabb_gap(
            self._lo[shapes][:, None], self._hi[shapes][:, None], self._parts_lo, self._parts_hi
        )
        for flat in np.argsort(lower, axis=None):
            s, p = divmod(int(flat), len(self._parts))
            if lower[s, p] >= best:
                break
            i = int(shapes[s])
            obj = self._fcl(i)
            candidate = self._parts[p]
            if lower[s, p] == 0.0 and candidate.collides(obj):
                return Clearance(0.0, True, candidate.name)
            query = _Query(
                obj,
                self._lo[i],
                self._hi[i],
                self._seg_a[i],
                self._seg_b[i],
                float(self._hand.core_radius[i]),
                self._hand.is_box[i],
            )
            d = candidate.distance(query, best)
            if d < best:
                best, part = d, candidate.name
        return Clearance(float(best), False, part)

    # --- points and swept spheres ----------------------------------------------------------

    def point_clearance(self, points: np.ndarray) -> np.ndarray:
        """(m,) distance from each hand-frame point (m, 3) to the scene, 0 inside a part (inf
        for an empty scene). With the scene inflated by the fingertip radius this is a
        fingertip centre's clearance."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        for part in self._parts:
            np.minimum(out, part.point_distance(p), out=out)
        if self._plane is not None:
            gap = p @ self._plane.normal + self._plane.offset
            np.minimum(out, np.maximum(gap, 0.0), out=out)
        return out

    def segment_collides(self, p0: np.ndarray, p1: np.ndarray, radius_m: float = 0.0) -> bool:
        """True when a sphere of radius_m swept from p0 to p1 (a capsule) touches the scene:
        an RRT* edge check. With the scene inflated by the fingertip radius, radius 0 checks
        the fingertip centre's path."""
        return self._segment(p0, p1, radius_m, distance=False).collides

    def segment_distance(self, p0: np.ndarray, p1: np.ndarray, radius_m: float = 0.0) -> Clearance:
        """The swept sphere's (capsule's) clearance to the scene."""
        return self._segment(p0, p1, radius_m, distance=True)

    def _segment(
        self, p0: np.ndarray, p1: np.ndarray, radius_m: float, distance: bool
    ) -> Clearance:
        a = np.asarray(p0, dtype=float).reshape(3)
        b = np.asarray(p1, dtype=float).reshape(3)
        r = float(radius_m)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.isfinite(r) and r >= 0):
            raise ValueError("segment ends must be finite and the radius finite and >= 0")
        best, part = np.inf, ""
        if self._plane is not None:
            n, off = self._plane.normal, self._plane.offset
            g = min(float(a @ n), float(b @ n)) + off - r
            if g <= 0.0:
                return Clearance(0.0, True, SUPPORT_PLANE)
            best, part = g, SUPPORT_PLANE
        if not self._parts:
            return Clearance(best, False, part)
        lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
        lower = _aabb_gap(lo, hi, self._parts_lo, self._parts_hi)
        obj = _capsule(a, b, r)
        query = _Query(obj, lo, hi, a, b, r)
        for p in np.argsort(lower):
            if lower[p] > 0.0 and (not distance or lower[p] >= best):
                continue
            candidate = self._parts[int(p)]
            if lower[p] == 0.0 and candidate.collides(obj):
                return Clearance(0.0, True, candidate.name)
            if distance:
                d = candidate.distance(query, best)
                if d < best:
                    best, part = d, candidate.name
        return Clearance(float(best), False, part)

    # --- self-collision --------------------------------------------------------------------

    def _allowed_self_pairs(self) -> np.ndarray:
        """Shape pairs (k, 2) to check: links of different fingers, and the palm against
        finger links not jointed to it (a curled distal phalanx can reach the palm; a proximal
        one pivots on it). Parent/child and same-finger pairs are never checked, and link
        pairs that already touch at the open pose are dropped (they touch by design)."""
        finger_of = {link: f for f, c in self.model.fingers.items() for link in c.links}
        parent = _link_parents(self.model)
        shapes = self._hand
        n = len(shapes.objects)

        def allowed(la: str, lb: str) -> bool:
            if la == lb or parent.get(la) == lb or parent.get(lb) == la:
                return False
            fa, fb = finger_of.get(la), finger_of.get(lb)
            if fa is None or fb is None:  # palm against a finger link not attached to it
                return (fa or fb) is not None
            return fa != fb

        pairs = [
            (a, b)
            for a in range(n)
            for b in range(a + 1, n)
            if allowed(shapes.shape_link[a], shapes.shape_link[b])
        ]
        self._pose(self.model.neutral())
        touching = {
            (shapes.shape_link[a], shapes.shape_link[b])
            for a, b in pairs
            if fcl.collide(self._fcl(a), self._fcl(b), _CREQ, fcl.CollisionResult()) > 0
        }
        keep = [
            (a, b) for a, b in pairs if (shapes.shape_link[a], shapes.shape_link[b]) not in touching
        ]
        return np.array(keep, dtype=np.int64).reshape(-1, 2)

    def self_collision(self, q_act: np.ndarray) -> tuple[tuple[str, str], ...]:
        """Link pairs (in URDF order within each pair) of `self_collision_pairs` in contact
        at q_act."""
        self._pose(q_act)
        a, b = self._self_pairs[:, 0], self._self_pairs[:, 1]
        near = np.all((self._lo[a] <= self._hi[b]) & (self._lo[b] <= self._hi[a]), axis=1)
        links = self._hand.shape_link
        found: dict[tuple[str, str], None] = {}
        for i, j in self._self_pairs[near]:
            pair = (links[i], links[j])
            if pair in found:
                continue
            if fcl.collide(self._fcl(int(i)), self._fcl(int(j)), _CREQ, fcl.CollisionResult()):
                found[pair] = None
        return tuple(found)


def _checked_base(base_T: np.ndarray) -> np.ndarray:
    """base_T as a contiguous float 4x4, or ValueError unless it is a finite rigid transform:
    the support extents and FCL poses assume a rotation, and a scaled or sheared matrix would
    silently mis-size every shape. (Plain array arithmetic: this runs on every wrist-search
    state, where np.allclose and np.linalg.det would cost more than the posing.)"""
    B = np.ascontiguousarray(base_T, dtype=float)
    if B.shape != (4, 4) or not np.isfinite(B).all():
        raise ValueError(f"base_T must be a finite 4x4 transform, got shape {B.shape}")
    R = B[:3, :3]
    orthonormal = float(np.abs(R.T @ R - _AXES).max()) <= 1e-6
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    right_handed = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) > 0.0
    if not (orthonormal and right_handed and B[3].tolist() == [0.0, 0.0, 0.0, 1.0]):
        raise ValueError("base_T must be rigid: a right-handed rotation and last row 0 0 0 1")
    return B


def _capsule(a: np.ndarray, b: np.ndarray, radius: float) -> fcl.CollisionObject:
    """An FCL capsule from a to b (a sphere when they coincide): FCL's capsule runs along its
    local z, centred on its origin."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-12:
        return fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform(_AXES, a))
    z = axis / length
    # Any frame with z along the axis: a helper axis not parallel to it, then Gram-Schmidt.
    helper = _AXES[int(np.argmin(np.abs(z)))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return fcl.CollisionObject(fcl.Capsule(radius, length), fcl.Transform(R, (a + b) / 2))


def plane_to_hand(plane_cam: Plane, hand_T_cam: np.ndarray) -> Plane:
    """A camera-frame plane n . p + d = 0 in the hand frame: with p_cam = R^T (p_hand - t),
    n_hand = R n and d_hand = d - n_hand . t."""
    T = np.asarray(hand_T_cam, dtype=float)
    n = T[:3, :3] @ np.asarray(plane_cam.normal, dtype=float)
    return Plane(n, float(plane_cam.offset) - float(n @ T[:3, 3]), plane_cam.inliers)
