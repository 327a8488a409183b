"""Closing sweeps: where a finger stops when it closes from a posture until it touches.

Every O7 finger closes along one joint: a curl finger's MCP pitch (PIP and DIP follow it
through the coupling) and the thumb's CMC yaw, which swings it across the palm, while its roll
and pitch set the posture it closes in. A grasp is therefore a posture per finger plus where
on its closing motion each finger meets the object, and that meeting can be on any phalanx,
not only the tip: with coupled joints a finger wrapping a cylinder stops when its middle
phalanx lands on the object, and no joint can push the tip further. The grip controller then
holds it there with force, so the plan must say where the first touch happens.

`sweep` finds that first touch for many postures at once, vectorised, in three passes, each
one numpy batch over all the postures. Each finger link is represented by points along its
capsule's axis (`_PROBE_SPACING_M` apart) with the capsule's radius.

1. Envelope: the closing joint is sampled `COARSE_SAMPLES` times from the posture's value to
   its upper limit against the target's envelope (its BVH leaf boxes and its primitive, a
   `CollisionScene` and its `point_clearance`) and the environment (obstacles and the support
   plane); the first touching sample is refined by `FINE_SAMPLES` more. The leaf boxes bound
   the surface from outside, so this stop is never past the true touch.
2. Exact: from there the joint closes on (at most `ADVANCE_RAD`, in `ADVANCE_STEPS` steps, then
   `FINE_SAMPLES` within the touching one) against the measured surface, the perceived points
   as balls of half a voxel, and the primitive: a leaf box bulges a few millimetres past a
   curved surface, the points do not. The stop is within ADVANCE_RAD / ADVANCE_STEPS /
   (FINE_SAMPLES + 1) = 2 mrad of the first touch, about 0.2 mm at a curl finger's tip.
3. The stop's record: the contact is the object's surface point nearest the finger, the
   nearest perceived point (with its normal) or the primitive's surface (the normal from its
   distance field), whichever is nearer, so a contact on the unseen back is on the primitive.

Between probe points a capsule's surface can come closer than its probes by at most
r - sqrt(r^2 - (s/2)^2), 0.13 mm at r = 9 mm and s = 3 mm: the stop can be that much inside a
surface. A finger that meets the environment before the target stops there, and the stop says
so (`blocked_by`). The scenes are built with inflate_m = 0: the probes carry the hand's radii.

Pure: arrays in, frozen dataclasses out.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from perception.bvh import BVH
from perception.types import Plane, Primitive
from planning.collision import CollisionScene
from planning.hand_model import HandModel

# Probe points along each capsule's axis are at most this far apart.
_PROBE_SPACING_M = 0.003
COARSE_SAMPLES = 32
FINE_SAMPLES = 8
# Finite-difference step for the probe point's direction of motion, radians.
_MOTION_STEP_RAD = 1e-4
# Past the box envelope's stop the exact touch is searched this far on (a few mm at a link's
# lever), first in ADVANCE_STEPS steps, then FINE_SAMPLES within the touching step.
ADVANCE_RAD = 0.15
ADVANCE_STEPS = 8
# `close_limits` samples a closing joint this far apart (about 2 mm at a fingertip).
CLOSE_LIMIT_STEP_RAD = 0.02
# Step of the distance field's gradient (the contact normal), metres.
_GRADIENT_STEP_M = 1e-4
# Target gaps up to this are exact (`ContactWorld.exact_target_gaps`): above every touch
# tolerance (3 mm, twice that at relaxation 1), so a lower bound is never taken for a touch.
EXACT_MARGIN_M = 0.01

NormalLookup = Callable[[np.ndarray], np.ndarray]
"""Contact points (n, 3) -> the perceived surface normals there (n, 3)."""


@dataclass(frozen=True, eq=False)
class FingerProbes:
    """A finger's links as probe points: `local` (m, 4) homogeneous points in their links'
    frames, `link` (m,) index into `links`, `radius` (m,) their capsule's radius."""

    finger: str
    links: tuple[str, ...]
    local: np.ndarray
    link: np.ndarray
    radius: np.ndarray


def finger_probes(model: HandModel, finger: str) -> FingerProbes:
    """Probe points of every capsule of the finger's links (see the module docstring)."""
    links = tuple(model.fingers[finger].links)
    local, link, radius = [], [], []
    for i, a, b, r in model.link_capsules(links):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / _PROBE_SPACING_M)) + 1)
        for s in np.linspace(0.0, 1.0, n):
            local.append([*(a + s * (b - a)), 1.0])
            link.append(i)
            radius.append(r)
    return FingerProbes(
        finger, links, np.array(local), np.array(link, dtype=np.intp), np.array(radius)
    )


def probe_points(model: HandModel, probes: FingerProbes, qs: np.ndarray) -> np.ndarray:
    """(n, m, 3) hand-frame probe points at each of the (n, 7) configurations."""
    qs = np.atleast_2d(qs)
    T = np.array([model.frame_poses_of(q, probes.links) for q in qs])  # (n, L, 4, 4)
    return np.einsum("nmij,mj->nmi", T[:, probes.link, :3, :], probes.local)


@dataclass(frozen=True, eq=False)
class ContactWorld:
    """What a closing finger can meet, hand frame: the target (its leaf boxes and primitive,
    one `CollisionScene` with inflate_m = 0) and the environment (the obstacles' scene and the
    support plane, n . p + offset >= 0 free). `*_lo` / `*_hi` bound each scene's parts: probe
    points farther than their radius from that box cannot touch and skip the exact distance
    pass, which is what keeps a sweep of a thousand configurations in milliseconds."""

    target: CollisionScene
    target_lo: np.ndarray
    target_hi: np.ndarray
    obstacles: CollisionScene | None
    obstacles_lo: np.ndarray
    obstacles_hi: np.ndarray
    plane_normal: np.ndarray | None
    plane_offset: float
    points: BVH | None = None
    point_radius_m: float = 0.0
    primitive: CollisionScene | None = None
    point_normals: np.ndarray | None = None  # (N, 3), the normals of `points`, in its order

    def exact_target_gaps(
        self, points: np.ndarray, radius: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(n,) each configuration's smallest probe gap to the measured surface (the
        perceived points as balls of `point_radius_m`) or the primitive, whichever is nearer,
        and (n, m) every probe's gap, exact up to `EXACT_MARGIN_M`. Far probes (outside the
        target's box grown by their radius, the point radius and that margin) get that box's
        distance, a lower bound above the margin, so never a touch. (Before, the margin was
        0: a probe 2 mm outside the box, beside a round or an irregular object's empty box
        corner, counted as touching it.)"""
        n, m, _ = points.shape
        flat = points.reshape(-1, 3)
        r = np.broadcast_to(radius, (n, m)).reshape(-1)
        outside = np.maximum(np.maximum(self.target_lo - flat, flat - self.target_hi), 0.0)
        gap = np.sqrt((outside * outside).sum(axis=1)) - r - self.point_radius_m
        near = np.flatnonzero(gap <= EXACT_MARGIN_M)
        if len(near):
            d = np.full(len(near), np.inf)
            if self.points is not None:
                reach = r.max() + self.point_radius_m + EXACT_MARGIN_M
                d = _nearest_distance(self.points, flat[near], reach)
                d = d - self.point_radius_m
            if self.primitive is not None:
                d = np.minimum(d, self.primitive.point_clearance(flat[near]))
            gap[near] = d - r[near]
        per_probe = gap.reshape(n, m)
        return per_probe.min(axis=1), per_probe

    def target_gaps(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(n,) each configuration's smallest probe gap to the target (see `_gaps`)."""
        return _gaps(self.target, self.target_lo, self.target_hi, points, radius)

    def environment_gaps(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(n,) each configuration's smallest probe gap to the obstacles and the support."""
        return self._environment_probe_gaps(points, radius).min(axis=1)

    def probe_gaps(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(n, m) every probe's gap to the target or the environment, whichever is nearer
        (`_probe_gaps`: inside a part it reads -radius, however deep): what a move that must
        not go deeper into anything watches, probe by probe."""
        return np.minimum(
            _probe_gaps(self.target, self.target_lo, self.target_hi, points, radius),
            self._environment_probe_gaps(points, radius),
        )

    def _environment_probe_gaps(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        g = np.full(points.shape[:2], np.inf)
        if self.obstacles is not None:
            g = _probe_gaps(self.obstacles, self.obstacles_lo, self.obstacles_hi, points, radius)
        if self.plane_normal is not None:
            g = np.minimum(g, points @ self.plane_normal + self.plane_offset - radius[None, :])
        return g


# Below this many queries the BVH's flat bounded search beats its tree descent (measured on
# the cylinder's 900 points: 0.07 against 0.28 ms for 5 queries, 0.57 against 0.33 for 200).
_FLAT_QUERIES = 64


def _nearest_distance(bvh: BVH, queries: np.ndarray, reach_m: float) -> np.ndarray:
    """(M,) distance to the nearest point, exact within reach_m; beyond it any value
    > reach_m (inf) may come back, which no touch test can tell from the true distance."""
    if len(queries) <= _FLAT_QUERIES:
        return bvh.nearest_within(queries, reach_m)[1]
    return bvh.nearest_batch(queries)[1]


def _gaps(
    scene: CollisionScene, lo: np.ndarray, hi: np.ndarray, points: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """(n,) the smallest surface gap of each configuration's (m) probes to the scene (see
    `_probe_gaps`)."""
    return _probe_gaps(scene, lo, hi, points, radius).min(axis=1)


def _probe_gaps(
    scene: CollisionScene, lo: np.ndarray, hi: np.ndarray, points: np.ndarray, radius: np.ndarray
) -> np.ndarray:
    """(n, m) the surface gap of each configuration's (m) probes to the scene: <= 0 touches
    (at most -radius deep, as clearance is 0 inside a part). Probes outside the scene's box
    grown by their radius get that box's distance instead, a lower bound that is > 0, so a
    touch is never missed and the exact pass runs only near the scene."""
    n, m, _ = points.shape
    flat = points.reshape(-1, 3)
    r = np.broadcast_to(radius, (n, m)).reshape(-1)
    outside = np.maximum(np.maximum(lo - flat, flat - hi), 0.0)
    box_gap = np.sqrt((outside * outside).sum(axis=1)) - r
    near = np.flatnonzero(box_gap <= 0.0)
    gap = box_gap
    if len(near):
        gap[near] = scene.point_clearance(flat[near]) - r[near]
    return gap.reshape(n, m)


@dataclass(frozen=True, eq=False)
class Stop:
    """Where one posture's closing motion stops, hand frame, metres.

    q_act (7,): the configuration at the stop (only the finger's joints differ from the
    posture's start). touched: a link is within the touch tolerance of the target there;
    blocked_by: "target", "environment" or "" (closed to the joint limit without touching).
    contact_hand / normal_hand: the object's surface point nearest the finger (a perceived
    point or the primitive's surface) and its outward normal; probe_hand: the point of the
    finger's surface nearest it; approach_hand: that point's unit direction of motion as the
    finger closes; gap_m: the finger's surface gap to the object there; link: which link.
    env_gap_m: the finger's clearance to the environment at the stop.
    """

    finger: str
    q_act: np.ndarray
    closing_joint: int
    touched: bool
    blocked_by: str
    contact_hand: np.ndarray
    normal_hand: np.ndarray
    probe_hand: np.ndarray
    approach_hand: np.ndarray
    gap_m: float
    link: str
    env_gap_m: float


def contact_world(
    target: CollisionScene,
    target_bounds: tuple[np.ndarray, np.ndarray],
    obstacles: CollisionScene | None = None,
    obstacles_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    plane_normal: np.ndarray | None = None,
    plane_offset: float = 0.0,
    points: BVH | None = None,
    point_radius_m: float = 0.0,
    primitive: CollisionScene | None = None,
    point_normals: np.ndarray | None = None,
) -> ContactWorld:
    """A `ContactWorld`; the bounds must contain every part of their scene. `points` (the
    perceived surface, as balls of point_radius_m) and `primitive` (a scene of the fitted
    primitive alone) give the exact touch the box envelope only bounds."""
    o_lo, o_hi = obstacles_bounds if obstacles_bounds is not None else (np.zeros(3), np.zeros(3))
    n = None
    if plane_normal is not None:
        n = np.asarray(plane_normal, dtype=np.float64)
        norm = float(np.linalg.norm(n))
        n, plane_offset = n / norm, plane_offset / norm
    return ContactWorld(
        target,
        np.asarray(target_bounds[0], float),
        np.asarray(target_bounds[1], float),
        obstacles,
        np.asarray(o_lo, float),
        np.asarray(o_hi, float),
        n,
        float(plane_offset),
        points,
        float(point_radius_m),
        primitive,
        point_normals,
    )


def primitive_bounds(primitive: Primitive) -> tuple[np.ndarray, np.ndarray] | None:
    """The axis-aligned box around a fitted primitive (None for kind "none")."""
    R = np.asarray(primitive.axes, dtype=np.float64)
    c = np.asarray(primitive.centre, dtype=np.float64)
    dims = primitive.dims
    if primitive.kind == "cylinder":
        r, h = float(dims["radius_m"]), float(dims["height_m"]) / 2  # type: ignore[arg-type]
        a = R[:, 2]
        reach = r * np.sqrt(np.maximum(1.0 - a * a, 0.0)) + h * np.abs(a)
    elif primitive.kind == "box":
        reach = np.abs(R) @ (np.asarray(dims["size_m"], dtype=np.float64) / 2)
    elif primitive.kind == "sphere":
        reach = np.full(3, float(dims["radius_m"]))  # type: ignore[arg-type]
    else:
        return None
    return c - reach, c + reach


def _touching(world: ContactWorld, pts: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(n,) configurations whose probes touch the target's envelope or the environment."""
    return (world.target_gaps(pts, radius) <= 0.0) | (world.environment_gaps(pts, radius) <= 0.0)


def _touching_exact(world: ContactWorld, pts: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(n,) configurations whose probes touch the exact surface or the environment."""
    exact, _ = world.exact_target_gaps(pts, radius)
    return (exact <= 0.0) | (world.environment_gaps(pts, radius) <= 0.0)


def _configs(postures: np.ndarray, j: int, angles: np.ndarray) -> np.ndarray:
    """(R * K, 7): each of R postures with joint j at each of its K angles (R, K)."""
    qs = np.repeat(postures, angles.shape[1], axis=0)
    qs[:, j] = angles.ravel()
    return qs


def _first_touch(
    model: HandModel,
    probes: FingerProbes,
    postures: np.ndarray,
    j: int,
    angles: np.ndarray,
    touching: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """For R postures sampled at angles (R, K): whether any sample touches, and the index of
    the first that does (0 where none)."""
    pts = probe_points(model, probes, _configs(postures, j, angles))
    touch = touching(pts, probes.radius).reshape(angles.shape)
    return touch.any(axis=1), np.argmax(touch, axis=1)


def _last_free(
    model: HandModel,
    probes: FingerProbes,
    postures: np.ndarray,
    j: int,
    free: np.ndarray,
    touch: np.ndarray,
    touching: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """(R,) the last free angle of FINE_SAMPLES samples strictly between each free angle and
    the touching one after it (the free end when the first sample already touches)."""
    frac = np.linspace(0.0, 1.0, FINE_SAMPLES + 2)[1:-1]
    angles = free[:, None] + frac[None, :] * (touch - free)[:, None]
    hit, k = _first_touch(model, probes, postures, j, angles, touching)
    rows = np.arange(len(free))
    last = np.where(hit, k - 1, FINE_SAMPLES - 1)
    return np.where(last >= 0, angles[rows, np.maximum(last, 0)], free)


def sweep(
    model: HandModel,
    probes: FingerProbes,
    postures: np.ndarray,
    closing_joint: int,
    world: ContactWorld,
    target_normals_at: NormalLookup,
    touch_tolerance_m: float,
    *,
    coarse_samples: int = COARSE_SAMPLES,
    resting_overlap_m: float = 0.0,
) -> list[Stop | None]:
    """One `Stop` per posture (P, 7), closing `closing_joint` from the posture's value to its
    upper limit, sampled `coarse_samples` times and refined (module docstring); None where
    the posture already touches anything at its start (no closing motion can begin there).
    Every stage is one batch over all the postures.

    `resting_overlap_m` > 0 says the postures are where the finger is now (the wrist fixed):
    one that starts within that of the exact target surface, inside it or not, and clear of
    the environment, is a finger already resting on the object, and stops touched where it
    is. The object cannot be inside the finger, so a model that reaches into it by a few
    millimetres (depth noise, a grown primitive) is a touch, not a reason to give up."""
    postures = np.atleast_2d(np.asarray(postures, dtype=np.float64))
    j = closing_joint
    hi = float(model.upper_act[j])
    stops: list[Stop | None] = [None] * len(postures)
    start_pts = probe_points(model, probes, postures)
    touching = _touching(world, start_pts, probes.radius)
    if resting_overlap_m > 0.0 and touching.any():
        t = np.flatnonzero(touching)
        exact, _ = world.exact_target_gaps(start_pts[t], probes.radius)
        clear = world.environment_gaps(start_pts[t], probes.radius) > 0.0
        rest = t[clear & (exact >= -resting_overlap_m)]
        if len(rest):
            at_start = _stops(
                model,
                probes,
                postures[rest],
                j,
                world,
                target_normals_at,
                touch_tolerance_m,
                reached_limit=np.zeros(len(rest), dtype=bool),
            )
            for i, stop in zip(rest, at_start, strict=True):
                stops[int(i)] = stop if stop.touched else None
    free = np.flatnonzero(~touching)
    if not len(free):
        return stops
    P = postures[free]
    starts = P[:, j]
    frac = np.linspace(0.0, 1.0, coarse_samples)[1:]
    angles = starts[:, None] + frac[None, :] * (hi - starts)[:, None]

    def envelope(pts: np.ndarray, r: np.ndarray) -> np.ndarray:
        return _touching(world, pts, r)

    def exact(pts: np.ndarray, r: np.ndarray) -> np.ndarray:
        return _touching_exact(world, pts, r)

    hit, k = _first_touch(model, probes, P, j, angles, envelope)
    theta = np.full(len(P), hi)
    h = np.flatnonzero(hit)
    if len(h):
        before = np.where(k[h] > 0, angles[h, np.maximum(k[h] - 1, 0)], starts[h])
        theta[h] = _last_free(model, probes, P[h], j, before, angles[h, k[h]], envelope)
        if world.points is not None or world.primitive is not None:
            theta[h] = _advance_exact(model, probes, P[h], j, theta[h], exact)
    qs = P.copy()
    qs[:, j] = theta
    for i, stop in zip(
        free,
        _stops(
            model, probes, qs, j, world, target_normals_at, touch_tolerance_m, reached_limit=~hit
        ),
        strict=True,
    ):
        stops[int(i)] = stop
    return stops


def _advance_exact(
    model: HandModel,
    probes: FingerProbes,
    postures: np.ndarray,
    j: int,
    theta: np.ndarray,
    exact: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """From the box envelope's stops, close on until the exact surface (perceived points and
    primitive) or the environment is touched: the last free angle, to ADVANCE_RAD /
    ADVANCE_STEPS / FINE_SAMPLES. The envelope is conservative, so the exact touch is never
    earlier; a leaf box bulges past a curved surface by up to a few millimetres. A posture
    with no exact touch within the window stops at the window's end."""
    span = np.minimum(model.upper_act[j] - theta, ADVANCE_RAD)
    frac = np.linspace(0.0, 1.0, ADVANCE_STEPS + 1)[1:]
    angles = theta[:, None] + frac[None, :] * span[:, None]
    hit, k = _first_touch(model, probes, postures, j, angles, exact)
    out = angles[:, -1].copy()
    h = np.flatnonzero(hit & (span > 0.0))
    if len(h):
        before = np.where(k[h] > 0, angles[h, np.maximum(k[h] - 1, 0)], theta[h])
        out[h] = _last_free(model, probes, postures[h], j, before, angles[h, k[h]], exact)
    return np.where(span > 0.0, out, theta)


def _surface_points(
    scene: CollisionScene, p: np.ndarray, h: float = _GRADIENT_STEP_M
) -> tuple[np.ndarray, np.ndarray]:
    """For points p (n, 3) outside the scene: the nearest surface point of the scene and the
    outward normal there, from the distance field's central-difference gradient (zero
    normals where the gradient vanishes)."""
    offsets = np.vstack([np.eye(3) * h, -np.eye(3) * h])  # (6, 3)
    probe = np.concatenate([p[:, None, :], p[:, None, :] + offsets[None]], axis=1)  # (n, 7, 3)
    d = scene.point_clearance(probe.reshape(-1, 3)).reshape(len(p), 7)
    grad = (d[:, 1:4] - d[:, 4:7]) / (2 * h)
    norm = np.linalg.norm(grad, axis=1)
    n = np.divide(grad, norm[:, None], out=np.zeros_like(grad), where=norm[:, None] > 0)
    return p - d[:, :1] * n, n


def _stops(
    model: HandModel,
    probes: FingerProbes,
    qs: np.ndarray,
    j: int,
    world: ContactWorld,
    normals_at: NormalLookup,
    tol: float,
    *,
    reached_limit: np.ndarray,
) -> list[Stop]:
    """The Stop records of configurations qs (R, 7), all batched."""
    pts = probe_points(model, probes, qs)  # (R, m, 3)
    rows = np.arange(len(qs))
    if world.points is not None or world.primitive is not None:
        _, per_probe = world.exact_target_gaps(pts, probes.radius)
    else:
        r = np.broadcast_to(probes.radius, pts.shape[:2])
        per_probe = world.target.point_clearance(pts.reshape(-1, 3)).reshape(r.shape) - r
    k = np.argmin(per_probe, axis=1)
    centres = pts[rows, k]
    contact, normal = _contacts(world, centres, normals_at)
    probe = centres - probes.radius[k][:, None] * normal
    q_next, q_prev = qs.copy(), qs.copy()
    q_next[:, j] = np.minimum(qs[:, j] + _MOTION_STEP_RAD, model.upper_act[j])
    q_prev[:, j] = np.maximum(qs[:, j] - _MOTION_STEP_RAD, model.lower_act[j])
    both = probe_points(model, probes, np.vstack([q_next, q_prev]))
    motion = both[rows, k] - both[len(qs) + rows, k]
    m_norm = np.linalg.norm(motion, axis=1)
    approach = np.divide(
        motion, m_norm[:, None], out=np.zeros_like(motion), where=m_norm[:, None] > 0
    )
    g_t = per_probe[rows, k]
    g_e = world.environment_gaps(pts, probes.radius)
    out = []
    for i in range(len(qs)):
        blocked = "target" if g_t[i] <= g_e[i] else "environment"
        if reached_limit[i] and min(g_t[i], g_e[i]) > tol:
            blocked = ""  # closed fully without meeting anything
        out.append(
            Stop(
                finger=probes.finger,
                q_act=_readonly(qs[i]),
                closing_joint=j,
                touched=blocked == "target" and bool(g_t[i] <= tol),
                blocked_by=blocked,
                contact_hand=_readonly(contact[i]),
                normal_hand=_readonly(normal[i]),
                probe_hand=_readonly(probe[i]),
                approach_hand=_readonly(approach[i]),
                gap_m=float(g_t[i]),
                link=probes.links[int(probes.link[k[i]])],
                env_gap_m=float(g_e[i]),
            )
        )
    return out


def _contacts(
    world: ContactWorld, p: np.ndarray, normals_at: NormalLookup
) -> tuple[np.ndarray, np.ndarray]:
    """For probe centres p (n, 3): the object's surface point nearest each, and its outward
    normal: the nearest perceived point (with its normal) or the primitive's surface,
    whichever is nearer; the box envelope's surface when neither is given."""
    n = len(p)
    contact = np.zeros((n, 3))
    normal = np.zeros((n, 3))
    best = np.full(n, np.inf)
    if world.points is not None:
        idx, d = world.points.nearest_batch(p)
        best = d - world.point_radius_m
        contact = np.array(world.points.points[idx])
        if world.point_normals is not None:
            normal = np.array(world.point_normals[idx], dtype=np.float64)
        else:
            normal = np.asarray(normals_at(contact), dtype=np.float64)
    if world.primitive is not None:
        d = world.primitive.point_clearance(p)
        use = np.flatnonzero(d < best)
        if len(use):
            contact[use], normal[use] = _surface_points(world.primitive, p[use])
    if world.points is None and world.primitive is None:
        contact, normal = _surface_points(world.target, p)
    missing = np.flatnonzero(~np.any(normal, axis=1))
    if len(missing):
        normal[missing] = np.asarray(normals_at(contact[missing]), dtype=np.float64)
    return contact, normal


def close_limits(
    model: HandModel,
    probes: Mapping[str, FingerProbes],
    plane: Plane | None,
    q: np.ndarray,
    joints: Mapping[str, int],
    margin_m: float,
    step_rad: float = CLOSE_LIMIT_STEP_RAD,
) -> np.ndarray:
    """(7,) the joint limits, with each finger's closing joint (`joints`: finger -> index)
    lowered to the last angle before its links come within `margin_m` of the support plane
    as it closes on from q, sampled every `step_rad`. At q itself when q is that near
    already; the joint's limit when nothing is in the way or there is no plane.

    Only the support: past the planned touch a finger is inside the target's unseen back,
    where perceived obstacles behind the target are no bound on it (in clutter, such a
    limit stopped four fingers of five short of a block).
    """
    q = np.asarray(q, dtype=np.float64)
    limit = np.array(model.upper_act, dtype=np.float64)
    if plane is None:
        return limit
    for f, j in joints.items():
        angles = np.arange(q[j], limit[j], step_rad)
        if len(angles) == 0:
            continue
        qs = np.repeat(q[None], len(angles), axis=0)
        qs[:, j] = angles
        pts = probe_points(model, probes[f], qs)
        gaps = (plane.signed_distance(pts) - probes[f].radius).min(axis=1)
        blocked = np.flatnonzero(gaps <= margin_m)
        if len(blocked):
            limit[j] = angles[max(int(blocked[0]) - 1, 0)]
    return limit


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a
