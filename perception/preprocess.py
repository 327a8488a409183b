"""From an RGB-D frame to a clean voxel cloud of the workspace: the stages before
segmentation. Pure functions; each keeps, for every surviving point or voxel, the pixels it
came from, so that a segmentation maps back onto the image."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from config.schema import PerceptionParams, WorkspaceSettings
from drivers.types import CameraIntrinsics
from perception.narrow import col_max, col_min, cross, within_columns
from perception.types import Plane


def invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def workspace_roi(
    k: CameraIntrinsics, cam_T_hand: np.ndarray, ws: WorkspaceSettings
) -> tuple[int, int, int, int] | None:
    """The image rectangle (v0, v1, u0, u1), end-exclusive, that the workspace box projects
    into: cropping there first skips most of the pixels that are not the object. The whole
    image when the box reaches behind the camera; None when it projects outside the image."""
    lo, hi = np.asarray(ws.crop_min_m), np.asarray(ws.crop_max_m)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    c = corners @ cam_T_hand[:3, :3].T + cam_T_hand[:3, 3]
    if np.all(c[:, 2] <= 0):
        return None
    if np.any(c[:, 2] <= 1e-6):
        return 0, k.height, 0, k.width
    u = k.fx * c[:, 0] / c[:, 2] + k.cx
    v = k.fy * c[:, 1] / c[:, 2] + k.cy
    u0, u1 = max(0, int(np.floor(u.min()))), min(k.width, int(np.ceil(u.max())) + 1)
    v0, v1 = max(0, int(np.floor(v.min()))), min(k.height, int(np.ceil(v.max())) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def bilateral(depth: np.ndarray, params: PerceptionParams, stride: int = 1) -> np.ndarray:
    """Edge-preserving smoothing of metric depth; pixels without a reading stay without.
    With `stride`, `depth` is every stride-th pixel of the image and the kernel's reach and
    spatial sigma, in full-resolution pixels, are kept (at least one sampled neighbour)."""
    if params.bilateral_kernel_px <= 1 or depth.size == 0:
        return depth
    reach = max(1, round((params.bilateral_kernel_px // 2) / stride))
    img = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth, dtype=np.float32)))
    out = (
        img.filter_bilateral(
            2 * reach + 1,
            params.bilateral_sigma_depth_m,
            params.bilateral_sigma_space_px / stride,
        )
        .as_tensor()
        .numpy()[..., 0]
    )
    return np.where(depth > 0, out, np.float32(0.0))  # a float 0.0 would make it float64


def pixel_stride(depth: np.ndarray, k: CameraIntrinsics, voxel_m: float) -> int:
    """Sample every n-th pixel so that each voxel still gathers about four samples per face
    at the median depth: a close camera puts dozens of pixels in a voxel, and deprojecting all
    of them buys no accuracy. Between 1 and 4."""
    valid = depth[depth > 0]
    if valid.size == 0:
        return 1
    footprint = float(np.median(valid[:: max(1, valid.size // 4096)])) / k.fx
    return int(np.clip(np.floor(voxel_m / (2.0 * footprint)), 1, 4))


def deproject(
    depth: np.ndarray, k: CameraIntrinsics, v0: int, u0: int, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the camera frame of the valid pixels of a depth crop whose top-left
    pixel is (u0, v0), taking every `stride`-th row and column, and their flat pixel indices
    in the full image."""
    x, y, z, pix = _deprojected(depth[::stride, ::stride], k, v0, u0, stride)
    return np.column_stack([x, y, z]), pix


def _deprojected(
    sub: np.ndarray, k: CameraIntrinsics, v0: int, u0: int, stride: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`deproject`'s coordinates as flat arrays (x, y, z) and the flat pixels, from the
    sampled pixels `sub` (every stride-th of the crop)."""
    vv, uu = np.nonzero(sub > 0)
    z = sub[vv, uu].astype(np.float64)
    v, u = vv * stride + v0, uu * stride + u0
    return (u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z, v * k.width + u


def deproject_in_box(
    sampled: np.ndarray,
    k: CameraIntrinsics,
    v0: int,
    u0: int,
    stride: int,
    hand_T_cam: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`deproject` of the already sampled crop `sampled` (every stride-th pixel), keeping
    only the points whose hand-frame position lies in the box [lo, hi]: (points in the
    camera frame, the same in the hand frame, flat pixels).

    Coordinate by coordinate on flat arrays: the (N, 3) matmul and row-wise `all` cost four
    times as much on the tens of thousands of points of a frame."""
    x, y, z, pix = _deprojected(sampled, k, v0, u0, stride)
    R, t = hand_T_cam[:3, :3], hand_T_cam[:3, 3]
    hand = [R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)]
    inside = within_columns(hand, lo, hi)
    pts_cam = np.column_stack([x[inside], y[inside], z[inside]])
    pts_hand = np.column_stack([c[inside] for c in hand])
    return pts_cam, pts_hand, pix[inside]


@dataclass(frozen=True)
class VoxelGrid:
    """A dense voxel grid over the workspace box in the hand frame."""

    origin: np.ndarray  # the box's min corner
    voxel_m: float
    dims: tuple[int, int, int]

    @classmethod
    def over(cls, lo: np.ndarray, hi: np.ndarray, voxel_m: float) -> VoxelGrid:
        lo = np.asarray(lo, dtype=float)
        dims = np.maximum(1, np.ceil((np.asarray(hi) - lo) / voxel_m).astype(int))
        return cls(lo, voxel_m, (int(dims[0]), int(dims[1]), int(dims[2])))

    @property
    def size(self) -> int:
        return self.dims[0] * self.dims[1] * self.dims[2]

    def keys(self, points_hand: np.ndarray) -> np.ndarray:
        # Column by column (`perception.narrow`): the same arithmetic, several times faster.
        return np.column_stack(
            [
                np.clip(
                    np.floor((points_hand[:, j] - self.origin[j]) / self.voxel_m).astype(np.int64),
                    0,
                    self.dims[j] - 1,
                )
                for j in range(3)
            ]
        )

    def flat(self, keys: np.ndarray) -> np.ndarray:
        return np.ravel_multi_index(keys.T, self.dims)


@dataclass(frozen=True, eq=False)
class VoxelCloud:
    """Voxel centroids with their mean colour, and the sampled pixels behind each voxel (CSR:
    `pixels[offsets[i]:offsets[i + 1]]` are voxel i's)."""

    hand: np.ndarray  # (V, 3) centroids, hand frame
    cam: np.ndarray  # (V, 3) centroids, camera frame
    colour: np.ndarray  # (V, 3) mean RGB in [0, 1]
    keys: np.ndarray  # (V, 3) int voxel coordinates in the grid
    flat: np.ndarray  # (V,) flat grid index
    pixels: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.hand)

    def subset(self, keep: np.ndarray) -> VoxelCloud:
        keep = np.flatnonzero(keep) if keep.dtype == bool else keep
        counts = np.diff(self.offsets)[keep]
        ends = np.cumsum(counts)
        total = int(ends[-1]) if len(ends) else 0
        idx = np.arange(total) + np.repeat(self.offsets[keep] - (ends - counts), counts)
        # `take`, not `a[keep]`: on numpy 2.4 an index of (V, 3) rows costs 7x as much (58 vs
        # 8 us for 5500 rows); operations along rows of width 3 pay a per-row overhead.
        return VoxelCloud(
            self.hand.take(keep, axis=0),
            self.cam.take(keep, axis=0),
            self.colour.take(keep, axis=0),
            self.keys.take(keep, axis=0),
            self.flat[keep],
            self.pixels[idx],
            np.concatenate([[0], ends]),
        )


def voxelize(
    points_hand: np.ndarray,
    points_cam: np.ndarray,
    colour: np.ndarray,
    pixels: np.ndarray,
    grid: VoxelGrid,
) -> VoxelCloud:
    """Average the points (and colours) falling in each occupied voxel of the grid."""
    flat = grid.flat(grid.keys(points_hand))
    occupied, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    n = counts.astype(float)

    def mean(a: np.ndarray) -> np.ndarray:
        return np.column_stack([np.bincount(inverse, a[:, j], len(occupied)) / n for j in range(3)])

    # A stable sort of 16-bit keys is a radix sort: a tenth of the time of int64's on a
    # frame's tens of thousands of points.
    narrow = np.uint16 if len(occupied) <= np.iinfo(np.uint16).max + 1 else inverse.dtype
    order = np.argsort(inverse.astype(narrow), kind="stable")
    offsets = np.concatenate([[0], np.cumsum(counts)])

    vkeys = np.stack(np.unravel_index(occupied, grid.dims), axis=1)
    return VoxelCloud(
        mean(points_hand), mean(points_cam), mean(colour), vkeys, occupied, pixels[order], offsets
    )


class NeighbourIndex:
    """Voxel neighbourhood lookups as flat-index arithmetic on a grid padded by `radius`
    cells: a neighbour at offset o of voxel i is `grid[flat_i + flat(o)]`, one gather for all
    voxels and offsets at once."""

    def __init__(self, keys: np.ndarray, radius_cells: int) -> None:
        r = radius_cells
        # The grid spans the keys' own box, not the workspace's from its origin: an object's
        # voxels fill a few thousand cells of a workspace grid of millions, and filling the
        # latter cost more than the lookups.
        if len(keys):
            lo = col_min(keys)
            self.dims = tuple(int(v) for v in col_max(keys) - lo + 2 * r + 1)
            # ravel_multi_index of keys - lo + r, column by column (`perception.narrow`).
            d1, d2 = self.dims[1], self.dims[2]
            self.flat = ((keys[:, 0] - (lo[0] - r)) * d1 + (keys[:, 1] - (lo[1] - r))) * d2 + (
                keys[:, 2] - (lo[2] - r)
            )
        else:
            self.dims = (1, 1, 1)
            self.flat = np.zeros(0, np.int64)
        self.grid = np.full(int(np.prod(self.dims)), -1, dtype=np.int64)
        self.grid[self.flat] = np.arange(len(keys))
        self.radius = r

    def offsets(self, offs: np.ndarray) -> np.ndarray:
        strides = np.array([self.dims[1] * self.dims[2], self.dims[2], 1])
        return offs @ strides

    def neighbours(self, offs: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, len(offs)) voxel index of each neighbour, -1 where the cell is empty."""
        flat = self.flat if rows is None else self.flat[rows]
        return self.grid[flat[:, None] + self.offsets(offs)[None, :]]


@functools.cache
def _offsets_by_distance(radius_cells: int) -> tuple[np.ndarray, np.ndarray]:
    r = radius_cells
    g = np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1].reshape(3, -1).T
    d = np.sqrt(np.einsum("ij,ij->i", g, g))
    keep = (d > 0) & (d <= r + 1e-9)
    order = np.argsort(d[keep], kind="stable")
    offs, dist = g[keep][order], d[keep][order]
    offs.setflags(write=False)  # cached: shared by every call
    dist.setflags(write=False)
    return offs, dist


def outlier_mask(
    vox: VoxelCloud, neighbours: int, std_ratio: float, radius_cells: int = 3
) -> np.ndarray:
    """Statistical outlier removal on the voxel grid: a voxel's mean distance to its k nearest
    occupied voxels (searched within radius_cells; missing neighbours count as just beyond)
    against the cloud's mean plus std_ratio standard deviations. On voxel centres this is the
    classic kNN statistic at grid resolution, without a KD-tree."""
    n = len(vox)
    if n <= neighbours:
        return np.ones(n, dtype=bool)
    offs, dist = _offsets_by_distance(radius_cells)
    hit = NeighbourIndex(vox.keys, radius_cells).neighbours(offs) >= 0
    take = hit & (np.cumsum(hit, axis=1, dtype=np.int16) <= neighbours)
    found = take.sum(axis=1)
    mean_d = (take @ dist + (neighbours - found) * (radius_cells + 1)) / neighbours
    # Grid distances are quantised and a clean surface's statistic barely varies, so mean +
    # std_ratio * std alone would shave a surface's rim (a rim voxel has half its neighbours):
    # a voxel whose neighbours lie on average within the search radius is never an outlier.
    limit = max(mean_d.mean() + std_ratio * mean_d.std(), float(radius_cells))
    return mean_d <= limit


def support_plane(
    points_cam: np.ndarray, params: PerceptionParams
) -> tuple[Plane | None, np.ndarray]:
    """RANSAC's dominant plane, if it is large enough to be the support (a table spans beyond
    any object the hand can hold): the plane and its inlier mask, else (None, all False).

    `plane_iterations` planes through seeded random triples of points, each scored by its
    inliers (within `plane_distance_m`) among `plane_score_points` seeded sample points (the
    table is most of the cloud, so a sample ranks the candidates as all the points would);
    the best is refitted by least squares to its inliers among all the points, twice. No
    threads of its own and a seeded generator: the same cloud gives the same plane however
    loaded the machine is, for one build of numpy and its BLAS (open3d's threaded RANSAC did
    not under load, and a seeded trial could then end differently from run to run)."""
    pts = np.asarray(points_cam, dtype=float)
    none = np.zeros(len(pts), dtype=bool)
    if len(pts) < 50:
        return None, none
    model = _ransac_plane(
        pts,
        params.plane_distance_m,
        params.plane_iterations,
        params.plane_score_points,
        np.random.default_rng(params.seed),
    )
    if model is None:
        return None, none
    n, d = model
    mask = np.abs(pts @ n + d) <= params.plane_distance_m
    if np.count_nonzero(mask) < 50:
        return None, none
    if d < 0:  # orient the normal toward the camera (the origin): the free side
        n, d = -n, -d
    # In-plane extent: project onto two axes spanning the plane.
    a = cross(n, np.array([1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0]))
    a /= np.linalg.norm(a)
    inl = pts.take(np.flatnonzero(mask), axis=0)
    span = max(np.ptp(inl @ a), np.ptp(inl @ cross(n, a)))
    if span < params.plane_min_extent_m:
        return None, none
    return Plane(n, float(d), int(np.count_nonzero(mask))), mask


_PLANE_REFITS = 2


def _ransac_plane(
    pts: np.ndarray, threshold: float, iterations: int, score_points: int, rng: np.random.Generator
) -> tuple[np.ndarray, float] | None:
    """(n, d) with |n| = 1 of the plane n . p + d = 0 that RANSAC finds (see
    `support_plane`), or None when every sampled triple is degenerate (collinear)."""
    m = len(pts)
    triples = rng.integers(0, m, size=(iterations, 3))
    a = pts[triples[:, 0]]
    normals = cross(pts[triples[:, 1]] - a, pts[triples[:, 2]] - a)
    length = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    # A triple spanning less than about a square millimetre defines no plane.
    ok = length > 1e-6
    if not ok.any():
        return None
    normals = normals[ok] / length[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    sample = pts[rng.integers(0, m, size=score_points)] if m > score_points else pts
    # In place: a temporary of this size is fresh memory from the kernel each time, and its
    # page faults cost several times the arithmetic.
    dist = sample @ normals.T
    dist += offsets
    np.abs(dist, out=dist)
    scores = np.count_nonzero(dist <= threshold, axis=0)
    best = int(np.argmax(scores))  # the first of equals: deterministic
    n, d = normals[best], float(offsets[best])
    for _ in range(_PLANE_REFITS):
        # `take` of the indices, not a boolean row index: 5x faster on (m, 3) rows.
        inliers = pts.take(np.flatnonzero(np.abs(pts @ n + d) <= threshold), axis=0)
        k = len(inliers)
        if k < 3:
            break
        # The least-squares plane's normal: the covariance's smallest eigenvector, from the
        # moments of the points (one product; at table distances the cancellation in
        # E[p p^T] - c c^T is far below the noise's millimetre scale).
        moments = inliers.T @ inliers / k
        centre = np.ones(k) @ inliers / k
        _, vectors = np.linalg.eigh(moments - np.outer(centre, centre))
        n = vectors[:, 0]
        d = -float(n @ centre)
    return n, d
