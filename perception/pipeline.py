"""The perception pipeline, one RGB-D frame to a scene model (the paper's BVH-AABB module):

validate -> crop to the workspace in image space -> sample every n-th pixel -> bilateral filter
of the samples -> deproject, keeping the workspace box in the hand frame -> voxel subsampling
-> remove the hand's own points ->
RANSAC support plane -> statistical outlier removal -> seeded region growing -> the target's
model (normals, BVH, AABBs, hull, eta, principal axes, primitive) and the obstacles.

Pure: a frame, the settings and the hand's posed geometry in; a `SceneModel` out. Bad input is a
`SceneModel` whose `failure` says what went wrong, never an exception and never a guess.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from config.schema import PerceptionParams, PerceptionSettings
from drivers.types import RGBDFrame
from perception import preprocess as pre
from perception import segment, shape
from perception.bvh import BVH
from perception.hand_mask import HandShape, near_hand
from perception.narrow import col_max, col_min, col_ptp, within
from perception.types import (
    AABB,
    Cluster,
    ObjectModel,
    PerceptionFailure,
    Plane,
    SceneModel,
)

FIT_MAX_POINTS = 400


@dataclass(frozen=True, eq=False)
class _MaskSource:
    """What it takes to map every pixel (not only the sampled ones) onto the voxels."""

    depth: np.ndarray  # the depth crop, unfiltered (filtered here at full resolution)
    params: PerceptionParams
    roi: tuple[int, int, int, int]
    grid: pre.VoxelGrid
    target_cells: np.ndarray  # bool over the grid
    color: np.ndarray  # the frame's (H, W, 3) colour image
    blocked_pixels: np.ndarray  # flat pixels of the hand's and of other objects' voxels
    grow_px: int
    colour_threshold: float
    target_flat: np.ndarray  # sorted flat cells of the target's voxels
    target_chroma: np.ndarray  # their mean chromaticity
    target_cam: np.ndarray  # their points, camera frame (the footprint on the support)


@dataclass(frozen=True, eq=False)
class Perception:
    """A scene model, and the target's pixels: `target_pixels` are the sampled pixels behind
    its voxels; `target_mask` marks every valid-depth pixel whose point falls in one of them."""

    scene: SceneModel
    target_pixels: np.ndarray
    _mask: _MaskSource | None = None

    def target_mask(self, width: int, height: int) -> np.ndarray:
        mask = np.zeros(width * height, dtype=bool)
        src = self._mask
        if src is None:
            mask[self.target_pixels] = True
            return mask.reshape(height, width)
        v0, _, u0, _ = src.roi
        hand_T_cam = self.scene.hand_T_cam
        depth = pre.bilateral(src.depth, src.params)
        pts, pix = pre.deproject(depth, self._intrinsics, v0, u0)
        ph = pts @ hand_T_cam[:3, :3].T + hand_T_cam[:3, 3]
        lo, voxel, dims = src.grid.origin, src.grid.voxel_m, np.asarray(src.grid.dims)
        k = np.floor((ph - lo) / voxel).astype(np.int64)
        ok = np.all((k >= 0) & (k < dims), axis=1)
        target = src.target_cells
        hit = np.zeros(len(pix), dtype=bool)
        cell = np.ravel_multi_index(k[ok].T, src.grid.dims)
        hit[ok] = target[cell]
        # A cell at the object's rim also holds background points (the table at its foot):
        # a pixel joins only if its colour agrees with the target voxel it fell in.
        at = np.clip(np.searchsorted(src.target_flat, cell), 0, len(src.target_flat) - 1)
        own = src.target_flat[at] == cell
        ok_idx = np.flatnonzero(ok)
        pv, pu = np.divmod(pix[ok_idx[own]], width)
        v0, v1, u0, u1 = src.roi
        crop = np.asarray(src.color, dtype=np.float64)[v0:v1, u0:u1] / 255.0
        chroma = segment.chromaticity(crop.reshape(-1, 3)).reshape(crop.shape)
        blocked = np.zeros(width * height, dtype=bool)
        blocked[src.blocked_pixels] = True
        d = chroma[pv - v0, pu - u0] - src.target_chroma[at[own]]
        hit[ok_idx[own]] &= np.einsum("ij,ij->i", d, d) <= src.colour_threshold**2
        mask[pix[hit]] = True
        table = self._table_around(pts, pix, mask)
        mask[table] = False  # a rim cell of the reclaimed band holds the table too
        blocked[table] = True
        blocked = blocked.reshape(height, width)[v0:v1, u0:u1]
        mask = mask.reshape(height, width)
        v0, v1, u0, u1 = src.roi
        mask[v0:v1, u0:u1] = _grow_in_image(
            mask[v0:v1, u0:u1],
            depth,
            chroma,
            blocked,
            src.grow_px,
            src.colour_threshold,
        )
        return mask

    def _table_around(self, pts: np.ndarray, pix: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The flat pixels near the target's mask whose points lie in the support plane's
        band (or below it) but not under the target's footprint: the table round its foot,
        which the image growing must not take however alike its colour (random_urdfs/133, a
        tan bar on the brown table: a rim of table 8 px wide, precision 0.90)."""
        src, plane = self._mask, self.scene.support_plane_cam
        if src is None or plane is None or not mask.any():
            return np.zeros(0, dtype=np.int64)
        width = self._intrinsics.width
        v, u = np.divmod(pix, width)
        mv, mu = np.divmod(np.flatnonzero(mask), width)
        reach = src.grow_px + 1
        near = (v >= mv.min() - reach) & (v <= mv.max() + reach)
        near &= (u >= mu.min() - reach) & (u <= mu.max() + reach)
        near[near] = plane.signed_distance(pts[near]) <= src.params.plane_distance_m
        at = np.flatnonzero(near)
        # The footprint of the walls: the reclaimed band voxels reach 1.5 voxels beyond them.
        walls = src.target_cam[plane.signed_distance(src.target_cam) > src.params.plane_distance_m]
        under = _under_target(pts[at], walls, plane.normal, src.grid.voxel_m, reach=1.0)
        return pix[at[~under]]

    @property
    def _intrinsics(self):
        return self.scene.intrinsics


class _Clock:
    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._t0 = self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = (now - self._last) * 1e3
        self._last = now

    def total(self) -> dict[str, float]:
        return {**self.timings, "total": (time.perf_counter() - self._t0) * 1e3}


def _fail(
    frame: RGBDFrame,
    failure: PerceptionFailure,
    reason: str,
    clock: _Clock,
    plane: Plane | None = None,
) -> Perception:
    scene = SceneModel(
        None,
        plane,
        (),
        np.asarray(frame.hand_T_cam, dtype=float),
        frame.stamp_ns,
        failure,
        reason,
        clock.total(),
        frame.intrinsics,
    )
    return Perception(scene, np.zeros(0, dtype=np.int64))


def _validate(frame: RGBDFrame) -> tuple[PerceptionFailure, str] | None:
    k = frame.intrinsics
    depth, color = np.asarray(frame.depth_m), np.asarray(frame.color)
    if depth.shape != (k.height, k.width):
        return PerceptionFailure.BAD_INPUT, (
            f"depth is {depth.shape[::-1]} (w, h) but the intrinsics say {k.width}x{k.height}"
        )
    if color.shape != (k.height, k.width, 3):
        return PerceptionFailure.BAD_INPUT, (
            f"colour is {color.shape} but the intrinsics say ({k.height}, {k.width}, 3)"
        )
    if not (k.fx > 0 and k.fy > 0 and all(map(math.isfinite, (k.fx, k.fy, k.cx, k.cy)))):
        return PerceptionFailure.BAD_INPUT, "focal lengths must be positive and finite"
    T = np.asarray(frame.hand_T_cam, dtype=float)
    if (
        T.shape != (4, 4)
        or not np.all(np.isfinite(T))
        or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        or not np.allclose(T[3], [0, 0, 0, 1])
    ):
        return PerceptionFailure.BAD_INPUT, "hand_T_cam must be a finite rigid transform"
    return None


def _valid_depth(depth: np.ndarray) -> np.ndarray:
    """Readings that are finite and positive (NaN compares false; +inf is no reading)."""
    with np.errstate(invalid="ignore"):
        return (depth > 0) & (depth < np.inf)


def perceive(
    frame: RGBDFrame,
    settings: PerceptionSettings,
    hand: HandShape | None = None,
    seed_pixel: tuple[int, int] | None = None,
) -> Perception:
    """Segment the object to grasp. `hand` is the hand's geometry posed at the frame's joint
    state (hand-mounted cameras see the fingers); `seed_pixel` (u, v) names the object,
    else the cluster nearest the nominal grasp centre is the target."""
    p, ws = settings.params, settings.workspace
    clock = _Clock()
    bad = _validate(frame)
    if bad is not None:
        return _fail(frame, *bad, clock)
    k = frame.intrinsics
    hand_T_cam = np.asarray(frame.hand_T_cam, dtype=float)
    cam_T_hand = pre.invert(hand_T_cam)
    if seed_pixel is not None and not (
        0 <= seed_pixel[0] < k.width and 0 <= seed_pixel[1] < k.height
    ):
        return _fail(
            frame,
            PerceptionFailure.BAD_INPUT,
            f"seed pixel {seed_pixel} lies outside the {k.width}x{k.height} image",
            clock,
        )
    roi = pre.workspace_roi(k, cam_T_hand, ws)
    if roi is None:
        return _fail(
            frame,
            PerceptionFailure.NOTHING_IN_WORKSPACE,
            "the workspace box is outside the camera's view",
            clock,
        )
    v0, v1, u0, u1 = roi
    # Crop before converting: a float64 frame costs its whole image otherwise.
    depth = np.asarray(np.asarray(frame.depth_m)[v0:v1, u0:u1], dtype=np.float32)
    valid = _valid_depth(depth)
    if not valid.any():
        # Only now the whole image: it tells an empty frame from an empty workspace.
        if not _valid_depth(np.asarray(frame.depth_m)).any():
            return _fail(
                frame, PerceptionFailure.EMPTY_DEPTH, "the depth image has no valid reading", clock
            )
        return _fail(
            frame,
            PerceptionFailure.NOTHING_IN_WORKSPACE,
            "no depth reading inside the workspace",
            clock,
        )
    depth = np.where(valid, depth, np.float32(0.0))
    clock.lap("crop_image")
    # The filter runs on the sampled pixels only: a hand-mounted camera close to the object
    # samples every 2nd to 4th pixel, and filtering every pixel cost 3 ms for samples never
    # used.
    stride = pre.pixel_stride(depth, k, p.voxel_size_m)
    sampled = pre.bilateral(depth[::stride, ::stride], p, stride)
    clock.lap("bilateral")
    pts_cam, pts_hand, pix = pre.deproject_in_box(
        sampled, k, v0, u0, stride, hand_T_cam, np.asarray(ws.crop_min_m), np.asarray(ws.crop_max_m)
    )
    clock.lap("deproject_crop")
    if len(pix) == 0:
        return _fail(
            frame,
            PerceptionFailure.NOTHING_IN_WORKSPACE,
            "no depth reading inside the workspace",
            clock,
        )
    rgb = np.asarray(frame.color).reshape(-1, 3)[pix].astype(np.float64) / 255.0
    grid = pre.VoxelGrid.over(ws.crop_min_m, ws.crop_max_m, p.voxel_size_m)
    vox = pre.voxelize(pts_hand, pts_cam, rgb, pix, grid)
    clock.lap("voxelize")
    # The hand's own points first: a hand-mounted camera sees the open fingers face-on, a
    # flat patch that RANSAC took for the support when little table lay in the workspace (the
    # hand held high, an object knocked over in front of it); the planner then completed the
    # object down to that "support", at the palm.
    hand_pixels = np.zeros(0, dtype=np.int64)
    if hand is not None:
        is_hand = near_hand(vox.hand, hand, p.hand_mask_margin_m)
        hand_pixels = vox.subset(is_hand).pixels
        vox = vox.subset(~is_hand)
    clock.lap("hand_mask")
    # The support plane before the outliers: the table is most of the cloud, and removing it
    # leaves the outlier statistic to the objects (RANSAC itself is robust to outliers).
    band = None
    plane, on_plane = pre.support_plane(vox.cam, p)
    if plane is not None:
        # Drop the plane and whatever lies beneath it (the table cannot be seen through).
        dist = plane.signed_distance(vox.cam)
        above = dist > p.plane_distance_m
        band = vox.subset(~above & (dist > -p.plane_distance_m))
        vox = vox.subset(above & ~on_plane)
    clock.lap("support_plane")
    kept = pre.outlier_mask(vox, p.outlier_neighbours, p.outlier_std_ratio, p.outlier_radius_cells)
    # The statistic also takes thin parts for outliers (a post or a leg one or two voxels
    # across has few neighbours): kept aside, they still tell which pieces they joined.
    shaved = vox.subset(~kept)
    vox = vox.subset(kept)
    clock.lap("outliers")
    if len(vox) == 0:
        return _fail(
            frame,
            PerceptionFailure.NO_OBJECT,
            "the workspace holds only the support plane",
            clock,
            plane,
        )
    radius_cells = max(1, round(p.region_radius_m / p.voxel_size_m))
    geo = segment.components(vox.keys, radius_cells)
    candidates = (np.bincount(geo) >= p.min_object_points)[geo]
    if not candidates.any():
        return _fail(
            frame,
            PerceptionFailure.NO_OBJECT,
            f"no cluster of at least {p.min_object_points} voxels in the workspace",
            clock,
            plane,
        )
    seed = _seed_voxel(vox, candidates, ws.nominal_grasp_centre_m, seed_pixel, k.width, stride)
    if seed is None:
        return _fail(
            frame,
            PerceptionFailure.SEED_NOT_ON_OBJECT,
            f"seed pixel {seed_pixel} is not on any object (no reading, the support "
            "plane, the hand, or noise)",
            clock,
            plane,
        )
    cluster = geo == geo[seed]
    members = segment.seeded_region_grow(
        vox.keys, vox.colour, seed, radius_cells, p.region_colour_threshold, cluster
    )
    members = _absorb_fragments(members, cluster, vox.keys, radius_cells, p.min_object_points)
    members = _merge_smooth_pieces(members, cluster, vox, radius_cells, p)
    members = _join_split_pieces(members, geo, vox, radius_cells, p, shaved)
    seen_through = _SeenThrough(depth, roi, k, hand_T_cam, p.seen_through_tolerance_m)
    members = _join_occluded_pieces(members, geo, vox, seen_through, p)
    rest = segment.components(vox.keys, radius_cells, allowed=~members)
    rest_sizes = np.bincount(rest[rest >= 0]) if np.any(rest >= 0) else np.zeros(0, int)
    obstacle_labels = [r for r in np.argsort(-rest_sizes) if rest_sizes[r] >= p.min_object_points]
    clock.lap("region_growing")
    if not members.any():
        return _fail(
            frame,
            PerceptionFailure.NO_OBJECT,
            "region growing kept nothing of the seeded cluster",
            clock,
            plane,
        )
    tvox = vox.subset(members)
    if band is not None and len(band):
        # The plane's inlier band hides the object's lowest millimetres: grow the target into
        # band voxels that touch it and share its colour (the table's colour differs).
        near = within(band.keys, col_min(tvox.keys) - 3, col_max(tvox.keys) + 3)
        near[near] = _under_target(band.cam[near], tvox.cam, plane.normal, p.voxel_size_m)
        if near.any():
            tvox = _reclaim(tvox, band.subset(near), radius_cells, p.region_colour_threshold)
    extent = float(np.linalg.norm(col_ptp(tvox.hand)))
    if extent < p.min_object_extent_m:
        return _fail(
            frame,
            PerceptionFailure.OBJECT_TOO_SMALL,
            f"the object spans {extent * 1e3:.1f} mm, less than "
            f"{p.min_object_extent_m * 1e3:.0f} mm",
            clock,
            plane,
        )
    if extent > p.max_object_extent_m:
        return _fail(
            frame,
            PerceptionFailure.OBJECT_TOO_LARGE,
            f"the object spans {extent * 1e3:.0f} mm, more than "
            f"{p.max_object_extent_m * 1e3:.0f} mm",
            clock,
            plane,
        )
    obstacles = tuple(_cluster(vox.subset(rest == r), p.bvh_leaf_size) for r in obstacle_labels)
    clock.lap("clusters")
    model = _object_model(tvox, hand_T_cam, plane, p, clock.lap, seen_through)
    scene = SceneModel(
        model, plane, obstacles, hand_T_cam, frame.stamp_ns, None, "", clock.total(), k
    )
    cells = np.zeros(grid.size, dtype=bool)
    cells[tvox.flat] = True
    blocked = np.concatenate([hand_pixels, *(ob.pixels for ob in obstacles)])
    order = np.argsort(tvox.flat)
    source = _MaskSource(
        depth,
        p,
        roi,
        grid,
        cells,
        np.asarray(frame.color),
        blocked,
        p.mask_grow_px,
        p.region_colour_threshold,
        tvox.flat[order],
        segment.chromaticity(tvox.colour)[order],
        tvox.cam,
    )
    return Perception(scene, tvox.pixels, source)


def _seed_voxel(
    vox: pre.VoxelCloud,
    candidates: np.ndarray,
    centre: tuple[float, float, float],
    seed_pixel: tuple[int, int] | None,
    width: int,
    stride: int,
) -> int | None:
    """The voxel to grow the target from: the one behind the client's seed pixel (the nearest
    sampled pixel within two sampling steps), else the one nearest the nominal grasp centre."""
    if seed_pixel is not None:
        owner = np.repeat(np.arange(len(vox)), np.diff(vox.offsets))
        v, u = np.divmod(vox.pixels, width)
        d2 = (u - seed_pixel[0]) ** 2 + (v - seed_pixel[1]) ** 2
        best = int(np.argmin(d2)) if len(d2) else -1
        if best < 0 or d2[best] > (2 * stride) ** 2 or not candidates[owner[best]]:
            return None
        return int(owner[best])
    idx = np.flatnonzero(candidates)
    d = np.linalg.norm(vox.hand[idx] - np.asarray(centre), axis=1)
    return int(idx[np.argmin(d)])


def _absorb_fragments(
    members: np.ndarray, cluster: np.ndarray, keys: np.ndarray, radius_cells: int, min_voxels: int
) -> np.ndarray:
    """Pieces of the target's spatial cluster that the colour test left out but that are too
    small to be an object and border only the target (a highlight, a printed label): the
    target's. Larger pieces stay out: another object touching it."""
    idx = np.flatnonzero(cluster)
    rest = ~members[idx]
    if not rest.any():
        return members
    labels = segment.components(keys[idx], radius_cells, allowed=rest)
    target = labels.max() + 1
    labels[~rest] = target  # the target as one region
    merged = segment.absorb_fragments(labels, keys[idx], radius_cells, min_voxels)
    # The target may itself be the fragment (a small seeded piece of a multi-coloured
    # object): absorbed into its neighbour, the target is what it joined.
    joined = np.unique(merged[~rest])
    out = members.copy()
    out[idx] = np.isin(merged, joined if len(joined) else [target])
    return out


def _cluster(vox: pre.VoxelCloud, leaf_size: int) -> Cluster:
    return Cluster(
        vox.cam,
        vox.hand,
        vox.pixels,
        AABB.of_points(vox.cam),
        AABB.of_points(vox.hand),
        BVH.build(vox.hand, leaf_size),
    )


def _object_model(
    tvox: pre.VoxelCloud,
    hand_T_cam: np.ndarray,
    plane: Plane | None,
    p,
    lap: Callable[[str], None],
    seen_through: _SeenThrough | None = None,
) -> ObjectModel:
    R, t = hand_T_cam[:3, :3], hand_T_cam[:3, 3]
    cluster = _cluster(tvox, p.bvh_leaf_size)
    lap("bvh")
    normals_cam = shape.estimate_normals(
        tvox.cam, p.normal_max_neighbours, np.zeros(3), radius_m=p.normal_radius_m
    )
    normals_hand = normals_cam @ R.T
    lap("normals")
    hull = shape.hull_volume(tvox.hand)
    eta = shape.eta_empty(tvox.hand, cluster.aabb_hand, hull_volume_m3=hull)
    _, axes_hand, _ = shape.principal_axes(tvox.hand)
    up_hand = None if plane is None else R @ plane.normal
    view_hand = t  # the camera's origin in the hand frame
    # The fit needs the surface's shape, not every voxel: a deterministic subsample bounds
    # its time on close views with thousands of voxels.
    step = max(1, len(tvox.hand) // FIT_MAX_POINTS)
    # Objects stand on the support, so its normal is the axis to try; the search over free
    # axes when nothing fits costs 35-60 ms on shapes no primitive explains (a duck, a teddy),
    # and the "none" result that follows is the same AABB either way.
    primitive = shape.fit_best(
        tvox.hand[::step],
        up_hand,
        view_hand,
        max_rms_m=p.primitive_max_rms_m,
        retry_without_hint=plane is None,
    )
    primitive = _complete_unseen(
        _depth_unmeasured_face_on(primitive, tvox.hand, up_hand, view_hand),
        tvox.hand,
        up_hand,
        None if plane is None else plane.offset - up_hand @ t,
        view_hand,
    )
    if plane is not None:
        primitive = _stand_on_support(
            primitive,
            up_hand,
            plane.offset - up_hand @ t,
            p.support_completion_max_m,
            view_hand,
            seen_through,
            p.seen_through_max_share,
        )
        primitive = _round_if_extended(primitive, tvox.hand, up_hand)
    lap("shape")
    centre_hand = primitive.centre if primitive.kind != "none" else cluster.aabb_hand.centre
    centre_cam = R.T @ (centre_hand - t)
    return ObjectModel(
        cluster=cluster,
        normals_cam=normals_cam,
        normals_hand=normals_hand,
        hull_volume_m3=hull,
        eta_empty=eta,
        centre_cam=centre_cam,
        centre_hand=centre_hand,
        axes_cam=R.T @ axes_hand,
        axes_hand=axes_hand,
        primitive_hand=primitive,
    )


class _SeenThrough:
    """Which points (hand frame) the camera saw through: a valid depth reading at the point's
    pixel lies farther than the point by more than `tolerance_m`, so nothing stood there. A
    nearer reading (the point is behind something) or none (a dropout) cannot tell."""

    def __init__(
        self,
        depth: np.ndarray,
        roi: tuple[int, int, int, int],
        k,
        hand_T_cam: np.ndarray,
        tolerance_m: float,
    ) -> None:
        self._depth, self._roi, self._k = depth, roi, k
        self._R, self._t = hand_T_cam[:3, :3], hand_T_cam[:3, 3]
        self._tol = tolerance_m

    def __call__(self, points_hand: np.ndarray) -> tuple[int, int]:
        """(points that land in the image crop in front of the camera, of them seen through)."""
        inside, through, _ = self.hidden(points_hand)
        return inside, through

    def hidden(self, points_hand: np.ndarray) -> tuple[int, int, int]:
        """(points in the crop, of them seen through, of them behind a reading nearer by more
        than the tolerance: something in front hid them)."""
        d, z = self._readings(points_hand)
        valid = d > 0
        return (
            len(z),
            int((valid & (d > z + self._tol)).sum()),
            int((valid & (d < z - self._tol)).sum()),
        )

    def beyond(self, points_hand: np.ndarray) -> np.ndarray:
        """Where the camera's view went past the points it saw through: per such point, the
        surface its pixel's reading lies on, in the hand frame (M, 3)."""
        pc, d, z = self._project(points_hand)
        through = (d > 0) & (d > z + self._tol)
        # The reading lies on the point's own ray: the point scaled to the reading's depth.
        surface = pc[through] * (d[through] / z[through])[:, None]
        return surface @ self._R.T + self._t

    def _readings(self, points_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, d, z = self._project(points_hand)
        return d, z

    def _project(self, points_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For the points in front of the camera that land in the image crop: their camera-
        frame positions, the depth readings at their pixels and their own depths."""
        pc = (np.asarray(points_hand, dtype=float) - self._t) @ self._R
        z = pc[:, 2]
        front = z > 1e-3
        pc, z = pc[front], z[front]
        k, (v0, v1, u0, u1) = self._k, self._roi
        u = np.round(k.fx * pc[:, 0] / z + k.cx).astype(np.int64)
        v = np.round(k.fy * pc[:, 1] / z + k.cy).astype(np.int64)
        inside = (u >= u0) & (u < u1) & (v >= v0) & (v < v1)
        return pc[inside], self._depth[v[inside] - v0, u[inside] - u0], z[inside]


# The extension is tested on a core of the primitive's cross-section: a fit to little more than
# the top overestimates a cylinder's radius by a few millimetres (33 mm for 28), and the rim of
# a column that wide sees the table beside the object.
_CORE = 0.7


def _extension_surface(prim, a: np.ndarray, bottom: np.ndarray, gap: float, view: np.ndarray):
    """Points on the camera-facing side of the column the primitive would add below its
    bottom, down to the support `gap` lower (ends left out: the table's band hides them),
    taken on `_CORE` of its cross-section."""
    drops = np.linspace(0.1, 0.9, 6) * gap
    axes = np.asarray(prim.axes)
    if prim.kind == "cylinder":
        r = _CORE * float(prim.dims["radius_m"])
        e1, e2 = shape._perp_basis(a)
        th = np.linspace(0.0, 2.0 * np.pi, 36, endpoint=False)
        radial = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
        pts = bottom - drops[:, None, None] * a + r * radial[None]
        normals = np.broadcast_to(radial[None], pts.shape)
    else:
        j = int(np.argmax(np.abs(axes.T @ a)))
        size = _CORE * np.asarray(prim.dims["size_m"], dtype=float)
        sides = [i for i in range(3) if i != j]
        w = np.linspace(-0.9, 0.9, 8)
        faces, normals_l = [], []
        for i, other in (sides, sides[::-1]):
            for sign in (-1.0, 1.0):
                n = sign * axes[:, i]
                along = w[:, None] * axes[:, other] * size[other] / 2
                faces.append(bottom + n * size[i] / 2 + along)
                normals_l.append(np.broadcast_to(n, along.shape))
        face = np.concatenate(faces)
        pts = bottom - drops[:, None, None] * a + (face - bottom)[None]
        normals = np.broadcast_to(np.concatenate(normals_l)[None], pts.shape)
    pts, normals = pts.reshape(-1, 3), normals.reshape(-1, 3)
    facing = np.einsum("ij,ij->i", normals, view - pts) > 0
    return pts[facing]


def _stand_on_support(
    prim,
    up: np.ndarray,
    offset: float,
    max_gap_m: float,
    view: np.ndarray | None = None,
    seen_through: Callable[[np.ndarray], tuple[int, int]] | None = None,
    max_share: float = 0.15,
):
    """Objects stand on the support: the plane under a cylinder or box hides its lowest few
    millimetres (they fall within the plane's inlier band), so a fit to what is seen stops
    short of the table. When the primitive's axis is vertical and its bottom floats at most
    `max_gap_m` above the plane, extend it down to the plane; its centre moves by half the gap.
    A larger gap is what a steep view leaves: it sees the top and little of the sides (a
    stereo camera drops a face seen edge-on: the fixed camera saw 2 cm of a 12 cm cylinder).
    It is extended too when the camera cannot have seen the space it would fill: at most
    `max_share` of the side surface it would add was seen through (`seen_through`, the depth
    image). An object that really stands on something else, in view, keeps its height.
    `up` and `offset` are the plane in the hand frame (up . p + offset = 0)."""
    if prim.kind not in ("cylinder", "box"):
        return prim
    axes = np.asarray(prim.axes)
    if prim.kind == "cylinder":
        j = 2
        length = float(prim.dims["height_m"])
    else:
        j = int(np.argmax(np.abs(axes.T @ up)))
        length = float(prim.dims["size_m"][j])
    a = axes[:, j] * np.sign(axes[:, j] @ up)
    if a @ up < np.cos(np.radians(10.0)):
        return prim
    bottom = prim.centre - a * length / 2
    gap = float(up @ bottom + offset)
    if gap <= 0.0:
        return prim
    if gap > max_gap_m:
        if view is None or seen_through is None:
            return prim
        landed, through = seen_through(_extension_surface(prim, a, bottom, gap, view))
        if landed == 0 or through > max_share * landed:
            return prim
    dims = dict(prim.dims)
    if prim.kind == "cylinder":
        dims["height_m"] = length + gap
    else:
        size = list(dims["size_m"])
        size[j] = length + gap
        dims["size_m"] = tuple(size)
        if "size_observed" in dims:
            seen = list(dims["size_observed"])
            seen[j] = 0.0 if gap > max_gap_m else seen[j]  # the height is now a prior
            dims["size_observed"] = tuple(seen)
    return replace(prim, centre=prim.centre - a * gap / 2, dims=dims)


def _round_if_extended(prim, points: np.ndarray, up: np.ndarray):
    """A box whose height the support completion supplied (its top seen, its sides barely) is
    a cylinder when its top is round, as in `_complete_unseen`."""
    if prim.kind != "box" or "size_observed" not in prim.dims:
        return prim
    vertical = int(np.argmax(np.abs(np.asarray(prim.axes).T @ up)))
    if prim.dims["size_observed"][vertical] > 0:
        return prim
    return _as_cylinder_if_round(prim, points, vertical)


def _under_target(
    points: np.ndarray, target: np.ndarray, normal: np.ndarray, voxel_m: float, reach: float = 1.5
) -> np.ndarray:
    """Which points lie under the target's footprint: within `reach` voxels, across the
    support's normal, of one of its points. The object's foot in the plane's band lies under
    its walls; the table around it does not, however alike their colours (random_urdfs/133, a
    tan bar on the brown table, took a skirt of table 2-3 cm wide around its foot). A foot
    that reaches out beyond everything above the band (a base plate under 4 mm thick, a
    glass's foot) is left out with the table."""
    from scipy.spatial import cKDTree

    if len(points) == 0 or len(target) == 0:
        return np.zeros(len(points), dtype=bool)
    u, w = shape._perp_basis(np.asarray(normal, dtype=float))
    flat = np.column_stack([target @ u, target @ w])
    d, _ = cKDTree(flat).query(
        np.column_stack([points @ u, points @ w]), distance_upper_bound=reach * voxel_m
    )
    return np.isfinite(d)


def _reclaim(
    tvox: pre.VoxelCloud,
    band: pre.VoxelCloud,
    radius_cells: int,
    colour_threshold: float,
    rounds: int = 4,
) -> pre.VoxelCloud:
    """Band voxels joined to the target by region growing (adjacent, same chromaticity)."""
    taken = np.zeros(len(band), dtype=bool)
    front_keys, front_chroma = tvox.keys, segment.chromaticity(tvox.colour)
    band_chroma = segment.chromaticity(band.colour)
    for _ in range(rounds):
        free = np.flatnonzero(~taken)
        if len(free) == 0 or len(front_keys) == 0:
            break
        index = pre.NeighbourIndex(np.vstack([front_keys, band.keys[free]]), radius_cells)
        offs = segment.neighbour_offsets(radius_cells)
        nb = index.neighbours(offs, np.arange(len(front_keys), len(front_keys) + len(free)))
        n_front = len(front_keys)
        is_front = (nb >= 0) & (nb < n_front)
        # Only the (band voxel, front neighbour) pairs: a dense (voxels x offsets x 3) array
        # of differences cost 1-2 ms a frame, nearly all of it for pairs with no neighbour.
        i, j = np.nonzero(is_front)
        diff = front_chroma.take(nb[i, j], axis=0) - band_chroma.take(free[i], axis=0)
        close = np.zeros(len(free), dtype=bool)
        close[i[np.einsum("ij,ij->i", diff, diff) <= colour_threshold**2]] = True
        new = free[close]
        if len(new) == 0:
            break
        taken[new] = True
        # A reclaimed voxel carries the colour of a target voxel next to it (the first one
        # found, not necessarily the one it matched), not its own: the colour cannot drift.
        j = np.argmax(np.where(is_front[close], 1, 0), axis=1)
        front_keys = band.keys[new]
        front_chroma = front_chroma[np.clip(nb[close], 0, n_front - 1)[np.arange(len(new)), j]]
    if not taken.any():
        return tvox
    extra = band.subset(taken)
    return pre.VoxelCloud(
        np.vstack([tvox.hand, extra.hand]),
        np.vstack([tvox.cam, extra.cam]),
        np.vstack([tvox.colour, extra.colour]),
        np.vstack([tvox.keys, extra.keys]),
        np.concatenate([tvox.flat, extra.flat]),
        np.concatenate([tvox.pixels, extra.pixels]),
        np.concatenate([tvox.offsets, tvox.offsets[-1] + extra.offsets[1:]]),
    )


def _grow_in_image(
    mask: np.ndarray,
    depth: np.ndarray,
    chroma: np.ndarray,
    blocked: np.ndarray,
    steps: int,
    colour_threshold: float,
    max_jump_m: float = 0.005,
) -> np.ndarray:
    """Grow a target mask into 4-neighbour pixels that continue its surface (depth within
    max_jump_m of the pixel it grows from) and its colour: recovers the object's rim that the
    voxel stages shave off (its foot in the plane's inlier band, rim voxels the outlier filter
    dropped), never crossing onto the table, the hand or another object. A grown pixel carries
    the colour of the mask pixel it came from, so colours cannot drift step by step."""
    m = mask.copy()
    ref = np.where(m[..., None], chroma, 0.0)
    free = (depth > 0) & ~blocked
    h, w = m.shape
    for _ in range(steps):
        grown = np.zeros_like(m)
        new_ref = ref.copy()
        for dv, du in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            s_sl = (slice(max(0, -dv), h - max(0, dv)), slice(max(0, -du), w - max(0, du)))
            dst = (slice(max(0, dv), h - max(0, -dv)), slice(max(0, du), w - max(0, -du)))
            ok = m[s_sl] & ~m[dst] & ~grown[dst] & free[dst]
            ok &= np.abs(depth[dst] - depth[s_sl]) <= max_jump_m
            dc = chroma[dst] - ref[s_sl]
            ok &= np.einsum("ijk,ijk->ij", dc, dc) <= colour_threshold**2
            grown[dst] |= ok
            new_ref[dst] = np.where(ok[..., None], ref[s_sl], new_ref[dst])
        if not grown.any():
            break
        m |= grown
        ref = new_ref
    return m


# A flat face whose points reach at most this share past the inscribed circle is a disk.
_DISK_REACH = 1.15
# A box seen face-on: at least this share of its points within _FACE_BAND_M of the face
# toward the camera (along the horizontal axis nearest the line of sight).
_FACE_ON_SHARE = 0.7
_FACE_BAND_M = 0.003


def _depth_unmeasured_face_on(prim, points: np.ndarray, up: np.ndarray | None, view: np.ndarray):
    """A box seen face-on whose depth along the line of sight came out shorter than its
    width, as that face alone: its depth unobserved (`size_observed` 0, size 0, the centre on
    the face), for `_complete_unseen` to fill in with the square footprint.

    The noise model leaves a face seen head-on with a sliver of a side face seen at a grazing
    angle and stragglers at the silhouette, 6-20 mm off it; the box fit measures its depth
    there and finds the face's thickness more than `thin_m`, so it takes that span for the
    depth. Bars about 30 mm square stood on end (random_urdfs 133, 166, 641, 898) came out
    5-19 mm deep, their centres 6.5-15 mm toward the camera. A depth seen to be as deep as the
    box is wide, or more, is kept (the block from the front at a 10-15 deg yaw: 70-80 % of
    its points on its 45 mm face, its whole side spanning the 60 mm depth); so is any box
    not seen face-on (blocks and cubes on two or three faces put at most 62 % of their
    points within _FACE_BAND_M of a face: the perception benchmark's frames)."""
    if prim.kind != "box" or up is None or "size_observed" not in prim.dims:
        return prim
    seen = np.asarray(prim.dims["size_observed"], dtype=float).copy()
    axes = np.asarray(prim.axes)
    size = np.asarray(prim.dims["size_m"], dtype=float).copy()
    centre = np.asarray(prim.centre, dtype=float)
    vertical = int(np.argmax(np.abs(axes.T @ up)))
    sight = centre - view
    if not np.linalg.norm(sight) > 0.0:
        return prim
    j, w = sorted((i for i in range(3) if i != vertical), key=lambda i: -abs(axes[:, i] @ sight))
    if seen[j] == 0 or seen[w] == 0 or size[j] >= size[w]:
        return prim
    away = axes[:, j] * (np.sign(axes[:, j] @ sight) or 1.0)
    depth = (points - centre) @ away
    face = float(np.median(depth))
    on_face = np.mean(np.abs(depth - face) <= _FACE_BAND_M)
    if on_face < _FACE_ON_SHARE:
        return prim  # not face-on
    # The face most points lie on is the one toward the camera (the only one of the two it
    # can see), wherever the stragglers toward the camera put the fitted box's near end.
    size[j] = 0.0
    seen[j] = 0.0
    dims = {
        **prim.dims,
        "size_m": tuple(float(v) for v in size),
        "size_observed": tuple(float(v) for v in seen),
    }
    return replace(prim, centre=centre + away * face, dims=dims)


def _complete_unseen(
    prim, points: np.ndarray, up: np.ndarray | None, plane_offset: float | None, view: np.ndarray
):
    """Fill in a box's sizes the view could not measure (`size_observed` 0: one face seen
    along that axis, the centre on that face). Along the support's normal the object stands on
    the plane, so its height reaches down to it (a camera above sees only the top); a top face
    that is round rather than square is a cylinder's. Along a horizontal axis the depth behind
    the only visible face is not in the data: assume a square footprint (the depth equals the
    other horizontal size; with no plane to say which seen size is horizontal, the smaller one)
    and push the centre back from the camera by half of it. Both are
    priors, not measurements: `size_observed` stays 0 so that a planner can tell."""
    if prim.kind != "box" or "size_observed" not in prim.dims:
        return prim
    seen = np.asarray(prim.dims["size_observed"], dtype=float)
    if np.all(seen > 0):
        return prim
    axes = np.asarray(prim.axes)
    size = np.asarray(prim.dims["size_m"], dtype=float).copy()
    centre = np.asarray(prim.centre, dtype=float).copy()
    vertical = -1 if up is None else int(np.argmax(np.abs(axes.T @ up)))
    for j in np.flatnonzero(seen == 0):
        a = axes[:, j]
        if j == vertical and plane_offset is not None:
            a = a * np.sign(a @ up)
            height = float(up @ centre + plane_offset)  # the top face above the plane
            if height <= 0:
                continue
            size[j] = height
            centre = centre - a * height / 2
        else:
            others = [i for i in range(3) if i != j and i != vertical and seen[i] > 0]
            if not others:
                continue
            # Without a support plane the vertical is unknown and both seen sizes are
            # candidates: the smaller is taken, as an object's height is usually its longest
            # side (the block from the wrist camera: 60 mm, not its 110 mm height).
            size[j] = min(size[i] for i in others)
            away = np.sign(a @ (centre - view)) or 1.0
            centre = centre + a * away * size[j] / 2
    dims = {**prim.dims, "size_m": tuple(float(v) for v in size)}
    out = replace(prim, centre=centre, dims=dims)
    if vertical >= 0 and seen[vertical] == 0 and plane_offset is not None:
        return _as_cylinder_if_round(out, points, vertical)
    return out


def _as_cylinder_if_round(box, points: np.ndarray, vertical: int):
    axes = np.asarray(box.axes)
    horiz = [i for i in range(3) if i != vertical]
    size = np.asarray(box.dims["size_m"])
    rel = (points - box.centre) @ axes[:, horiz]
    r = float(np.mean(size[horiz]) / 2)
    if r <= 0 or np.max(np.linalg.norm(rel, axis=1)) > _DISK_REACH * r:
        return box
    a = axes[:, vertical]
    x = axes[:, horiz[0]]
    cyl_axes = np.column_stack([x, np.cross(a, x), a])
    return replace(
        box, kind="cylinder", axes=cyl_axes, dims={"radius_m": r, "height_m": float(size[vertical])}
    )


# Two pieces of one spatial cluster are one surface where their normals agree across the
# border: a printed texture changes colour on a smooth surface; two touching objects meet at a
# crease.
SMOOTH_COS = float(np.cos(np.radians(25.0)))
SMOOTH_SHARE = 0.7


def _merge_smooth_pieces(
    members: np.ndarray, cluster: np.ndarray, vox: pre.VoxelCloud, radius_cells: int, p
) -> np.ndarray:
    """Join to the target the pieces of its spatial cluster that the colour test split off but
    that continue its surface smoothly (a multi-coloured object), as long as the whole stays
    within the largest object size."""
    idx = np.flatnonzero(cluster)
    inside = members[idx]
    if inside.all():
        return members
    keys = vox.keys[idx]
    pieces = segment.components(keys, radius_cells, allowed=~inside)
    normals = shape.estimate_normals(
        vox.cam[idx], p.normal_max_neighbours, np.zeros(3), radius_m=p.normal_radius_m
    )
    index = pre.NeighbourIndex(keys, 1)
    offs = segment.neighbour_offsets(1)
    merged = inside.copy()
    for _ in range(3):
        rows = np.flatnonzero(merged)
        nb = index.neighbours(offs, rows)
        a = np.repeat(rows, nb.shape[1])
        b = nb.ravel()
        keep = b >= 0
        a, b = a[keep], b[keep]
        keep = ~merged[b]
        a, b = a[keep], b[keep]
        if len(a) == 0:
            break
        smooth = np.einsum("ij,ij->i", normals[a], normals[b]) >= SMOOTH_COS
        changed = False
        for piece in np.unique(pieces[b]):
            at = pieces[b] == piece
            if smooth[at].mean() < SMOOTH_SHARE:
                continue
            grown = merged | (pieces == piece)
            if np.linalg.norm(np.ptp(vox.hand[idx[grown]], axis=0)) > p.max_object_extent_m:
                continue
            merged = grown
            changed = True
        if not changed:
            break
    out = members.copy()
    out[idx] = merged
    return out


def _join_split_pieces(
    members: np.ndarray,
    geo: np.ndarray,
    vox: pre.VoxelCloud,
    radius_cells: int,
    p,
    shaved: pre.VoxelCloud | None = None,
) -> np.ndarray:
    """Join to the target the other spatial clusters in its colour that come within
    `split_gap_m` of it, directly or in hops of at most that through the voxels of its colour
    that the outlier stage shaved off (`shaved`): pieces of the same object that a gap split
    off (a depth edge the bilateral filter pulled open where a face is seen edge-on, a strip
    the hand mask cut out next to a finger, a post or a leg too thin for the camera and the
    outlier statistic, its few voxels left scattered). Each piece joins as far as the colour
    test takes it from its voxel nearest the target, as long as the whole stays within the
    largest object size; a second round takes the pieces beyond those. Touching objects of
    other colours stay apart, as in the target's own cluster."""
    from scipy.spatial import cKDTree

    if p.split_gap_m <= 0 or not members.any():
        return members
    chroma = segment.chromaticity(vox.colour)
    ref = chroma[members].mean(axis=0)
    out = members.copy()
    bridge: np.ndarray | None = None
    for _ in range(2):
        own = np.isin(geo, np.unique(geo[out]))
        idx = np.flatnonzero(~own)
        if len(idx) == 0:
            break
        if bridge is None:
            bridge = _bridged_clusters(geo, vox, shaved, ref, p)
        tree = cKDTree(vox.hand[out])
        d, _ = tree.query(vox.hand[idx], distance_upper_bound=p.split_gap_m)
        linked = ~np.isfinite(d) & np.isin(bridge[idx], np.unique(bridge[out]))
        if linked.any():
            d[linked] = tree.query(vox.hand[idx[linked]])[0]
        near, d = idx[np.isfinite(d)], d[np.isfinite(d)]
        same = np.linalg.norm(chroma[near] - ref, axis=1) <= p.region_colour_threshold
        near, d = near[same], d[same]
        changed = False
        for label in np.unique(geo[near]):
            at = geo[near] == label
            seed = int(near[at][np.argmin(d[at])])
            piece = segment.seeded_region_grow(
                vox.keys, vox.colour, seed, radius_cells, p.region_colour_threshold, geo == label
            )
            grown = out | piece
            if np.linalg.norm(np.ptp(vox.hand[grown], axis=0)) > p.max_object_extent_m:
                continue
            out, changed = grown, True
        if not changed:
            break
    return out


def _bridged_clusters(
    geo: np.ndarray, vox: pre.VoxelCloud, shaved: pre.VoxelCloud | None, ref: np.ndarray, p
) -> np.ndarray:
    """Per voxel, a label shared by the spatial clusters that shaved voxels of the target's
    chromaticity (`ref`, within `region_colour_threshold`) chain together, each hop (shaved
    to shaved, shaved to a cluster's voxel) at most `split_gap_m`; -1 outside any cluster.
    Without such voxels each cluster is its own."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n_geo = int(geo.max()) + 1 if len(geo) else 0
    out = np.full(len(geo), -1, dtype=np.int64)
    if shaved is None or len(shaved) == 0 or n_geo == 0:
        out[geo >= 0] = geo[geo >= 0]
        return out
    same = np.linalg.norm(segment.chromaticity(shaved.colour) - ref, axis=1)
    stones = shaved.hand[same <= p.region_colour_threshold]
    gap = p.split_gap_m
    # Nodes: the clusters 0..n_geo-1, then the stones.
    stone_tree = cKDTree(stones)
    pairs = stone_tree.query_pairs(gap, output_type="ndarray") + n_geo
    near = stone_tree.sparse_distance_matrix(cKDTree(vox.hand), gap, output_type="ndarray")
    labels = geo[near["j"]]
    hops = np.column_stack([n_geo + near["i"][labels >= 0], labels[labels >= 0]])
    edges = np.concatenate([pairs.reshape(-1, 2), hops.astype(np.int64).reshape(-1, 2)])
    n = n_geo + len(stones)
    # A stone meets a cluster once per voxel of it within the gap: one edge each. Repeated
    # entries would be summed in the int8 weights and wrap (scipy 1.17 still keeps such an
    # entry as an edge, but that is its internals, not its contract).
    edges = np.unique(edges[:, 0] * n + edges[:, 1])
    edges = np.column_stack([edges // n, edges % n])
    graph = coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    out[geo >= 0] = comp[geo[geo >= 0]]
    return out


def _join_occluded_pieces(
    members: np.ndarray,
    geo: np.ndarray,
    vox: pre.VoxelCloud,
    seen_through: _SeenThrough,
    p,
) -> np.ndarray:
    """Join to the target the other spatial clusters of its colour that lie within
    `occluded_gap_m` of it across a gap the camera could not see: no point of the straight
    gap between their nearest points was seen through, and most lie behind something nearer
    the camera. Fingers closed in front of an object cut it in two (random_urdfs/133 after
    a failed grip: its lower half became an obstacle, and the ring and pinky "met an obstacle
    before the object"). A gap the camera saw through (the table beyond) keeps two objects of
    one colour apart, as does the largest object size.

    A piece too small to be an object (fewer than `min_object_points` voxels, which would
    make it neither the target nor an obstacle: no part of the scene at all) joins on weaker
    evidence: no point of the gap was seen through to anything but the target or the piece
    itself. Its gap may then lie in front of their own surfaces, or where the camera has no
    reading. That is a part whose root is hidden: a teddy's arm held out in front of its body
    (18 mm from the body's nearest voxel, its root behind the arm), the arms of a cross seen
    past its body, the readings between them dropped at the depth edges. The table or
    another object seen through the gap still keeps the piece apart."""
    from scipy.spatial import cKDTree

    if p.occluded_gap_m <= 0 or not members.any():
        return members
    chroma = segment.chromaticity(vox.colour)
    ref = chroma[members].mean(axis=0)
    out = members.copy()
    own = np.isin(geo, np.unique(geo[out]))
    idx = np.flatnonzero(~own & (geo >= 0))
    if len(idx) == 0:
        return out
    target = np.flatnonzero(out)
    d, j = cKDTree(vox.hand[target]).query(vox.hand[idx], distance_upper_bound=p.occluded_gap_m)
    hit = np.isfinite(d)
    near, d, j = idx[hit], d[hit], j[hit]
    for label in np.unique(geo[near]):
        at = np.flatnonzero(geo[near] == label)
        best = at[np.argmin(d[at])]
        a, b = vox.hand[target[j[best]]], vox.hand[near[best]]
        piece = geo == label
        if np.linalg.norm(chroma[piece].mean(axis=0) - ref) > p.region_colour_threshold:
            continue
        steps = max(3, int(np.ceil(d[best] / p.voxel_size_m)))
        gap = a + np.linspace(0.0, 1.0, steps + 1)[1:-1, None] * (b - a)
        inside, through, hidden = seen_through.hidden(gap)
        if inside < len(gap):
            continue
        if np.count_nonzero(piece) < p.min_object_points:
            own = vox.hand[out | piece]
            if through > 0 and not _onto(seen_through.beyond(gap), own, p.voxel_size_m):
                continue
        elif through > 0 or 2 * hidden < inside:
            continue
        grown = out | piece
        if np.linalg.norm(np.ptp(vox.hand[grown], axis=0)) > p.max_object_extent_m:
            continue
        out = grown
    return out


def _onto(surface_hand: np.ndarray, voxels_hand: np.ndarray, voxel_m: float) -> bool:
    """Whether every surface point lies on the voxels (both hand frame): within two voxels of
    one of them (a reading is sampled, then voxelised)."""
    from scipy.spatial import cKDTree

    if len(surface_hand) == 0:
        return True
    d, _ = cKDTree(voxels_hand).query(surface_hand, distance_upper_bound=2.0 * voxel_m)
    return bool(np.all(np.isfinite(d)))
