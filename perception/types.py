"""What perception produces: frozen dataclasses with units in the names. Arrays are float64
unless said otherwise; frames are named as `*_cam` (camera) or `*_hand` (hand frame)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from drivers.types import CameraIntrinsics

if TYPE_CHECKING:
    from perception.bvh import BVH


@dataclass(frozen=True, eq=False)
class AABB:
    """An axis-aligned box, eqs. 2-7: the coordinate-wise extrema of a point set."""

    min: np.ndarray  # (3,)
    max: np.ndarray  # (3,)

    @classmethod
    def of_points(cls, points: np.ndarray) -> AABB:
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"an AABB needs a non-empty (N, 3) point set, got {p.shape}")
        return cls(p.min(axis=0), p.max(axis=0))

    @property
    def centre(self) -> np.ndarray:
        return (self.min + self.max) / 2

    @property
    def half_extents(self) -> np.ndarray:
        return (self.max - self.min) / 2

    @property
    def extents(self) -> np.ndarray:
        """Edge lengths along x, y, z (eq. 8)."""
        return self.max - self.min

    @property
    def volume(self) -> float:
        """Eq. 9."""
        return float(np.prod(self.extents))

    @property
    def surface_area(self) -> float:
        """Eq. 10."""
        lx, ly, lz = self.extents
        return float(2 * (lx * ly + ly * lz + lx * lz))

    def inflated(self, radius: float) -> AABB:
        """Half-extents grown by a radius (eq. 21): h' = h + r 1."""
        return AABB(self.min - radius, self.max + radius)

    def overlaps(self, other: AABB) -> bool:
        """|c_A - c_B| <= h_A + h_B on every axis."""
        return bool(
            np.all(np.abs(self.centre - other.centre) <= self.half_extents + other.half_extents)
        )

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        return np.all((p >= self.min) & (p <= self.max), axis=-1)

    def corners(self) -> np.ndarray:
        """(8, 3) corners."""
        return np.array(
            [
                [x, y, z]
                for x in (self.min[0], self.max[0])
                for y in (self.min[1], self.max[1])
                for z in (self.min[2], self.max[2])
            ]
        )


@dataclass(frozen=True, eq=False)
class Plane:
    """n . p + d = 0 with |n| = 1, n pointing toward the camera side (the free space)."""

    normal: np.ndarray
    offset: float
    inliers: int

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ self.normal + self.offset


PrimitiveKind = Literal["cylinder", "box", "sphere", "none"]


@dataclass(frozen=True, eq=False)
class Primitive:
    """A fitted primitive that covers the object's unseen back: its centre estimates the full
    object's centre. `axes` columns are the primitive's axes (for a cylinder, column 2 is the
    axis); `dims` holds radius_m / height_m / size_m as the kind has them."""

    kind: PrimitiveKind
    centre: np.ndarray
    axes: np.ndarray  # (3, 3)
    dims: dict[str, float | tuple[float, float, float]]
    rms_m: float  # RMS distance of the points to the fitted surface

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: arrays as lists, a non-finite residual (nothing fitted) as None."""
        dims = {
            k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in self.dims.items()
        }
        rms = float(self.rms_m) if np.isfinite(self.rms_m) else None
        return {"kind": self.kind, **dims, "rms_m": rms}


@dataclass(frozen=True, eq=False)
class Cluster:
    """A segmented point set (the target or an obstacle), with the pixels it came from."""

    points_cam: np.ndarray  # (N, 3)
    points_hand: np.ndarray  # (N, 3)
    pixels: np.ndarray  # (M,) flat indices (v * width + u) of every pixel behind the points
    aabb_cam: AABB
    aabb_hand: AABB
    bvh: BVH


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """The target. The hand-frame AABB is refit to the transformed points (not the
    transformed corners of the camera-frame box, which would not stay tight or axis-aligned)."""

    cluster: Cluster
    normals_cam: np.ndarray  # (N, 3), unit, toward the camera
    normals_hand: np.ndarray
    hull_volume_m3: float
    eta_empty: float  # eq. 11 with V_obj = the convex-hull volume, V_AABB in the hand frame
    centre_cam: np.ndarray  # the estimated full object's centre (primitive fit, else AABB)
    centre_hand: np.ndarray
    axes_cam: np.ndarray  # (3, 3) principal axes, columns, largest variance first
    axes_hand: np.ndarray
    primitive_hand: Primitive

    @property
    def points_hand(self) -> np.ndarray:
        return self.cluster.points_hand


class PerceptionFailure(enum.Enum):
    EMPTY_DEPTH = "empty_depth"  # all-zero or all-NaN depth
    BAD_INPUT = "bad_input"  # mismatched sizes, bad intrinsics or extrinsic
    NOTHING_IN_WORKSPACE = "nothing_in_workspace"
    NO_OBJECT = "no_object"  # the workspace holds only the support plane or noise
    OBJECT_TOO_SMALL = "object_too_small"
    OBJECT_TOO_LARGE = "object_too_large"
    SEED_NOT_ON_OBJECT = "seed_not_on_object"


@dataclass(frozen=True, eq=False)
class SceneModel:
    """A frame's scene: the target (None when perception failed: `failure` says why), the
    support plane, the obstacles, and per-stage timings."""

    target: ObjectModel | None
    support_plane_cam: Plane | None
    obstacles: tuple[Cluster, ...]
    hand_T_cam: np.ndarray
    stamp_ns: int
    failure: PerceptionFailure | None = None
    reason: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    intrinsics: CameraIntrinsics | None = None

    @property
    def found(self) -> bool:
        return self.target is not None
