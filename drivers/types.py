"""The data that crosses the drivers' edge: frozen, SI units and radians, monotonic stamps."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class JointFault(enum.IntFlag):
    """The O7's per-joint fault bits (command 0x35, mask 0x2F)."""

    NONE = 0
    VOLTAGE = 0x01  # over- or under-voltage
    ENCODER = 0x02
    OVER_TEMPERATURE = 0x04
    OVER_CURRENT = 0x08
    OVERLOAD = 0x20


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics, OpenCV convention: pixel (u, v) at integer coordinates is that
    pixel's centre; X = (u - cx) Z / fx, Y = (v - cy) Z / fy; the camera looks along +Z, y down."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One RGB-D image. `depth_m` is metric depth along the optical axis, 0 where the camera
    has no reading; `hand_T_cam` maps camera-frame points into the hand frame."""

    stamp_ns: int
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth_m: np.ndarray  # (H, W) float32
    intrinsics: CameraIntrinsics
    hand_T_cam: np.ndarray  # (4, 4)
    meta: dict[str, str] = field(default_factory=dict)  # e.g. {"renderer": "egl"}


@dataclass(frozen=True, eq=False)
class HandState:
    """The hand as last read. Vectors of the 7 actuated joints use `config.o7.ACTUATED_JOINTS`
    order; full vectors follow `joint_names`; per-finger ones `config.o7.FINGERS` order."""

    stamp_ns: int
    positions_rad: np.ndarray  # (7,)
    velocities_rad_s: np.ndarray  # (7,)
    joint_names: tuple[str, ...]  # the full set, in the order of the two arrays below
    full_positions_rad: np.ndarray
    full_velocities_rad_s: np.ndarray
    contact_n: np.ndarray  # (5,) contact signal c_i(t) per finger, newtons
    tactile: np.ndarray | None = None  # (5, 12, 6) matrices where the hand has them
    temperatures_c: np.ndarray | None = None  # (7,)
    faults: tuple[JointFault, ...] = ()  # (7,) where the hand reports them

    @property
    def faulted(self) -> bool:
        return any(f != JointFault.NONE for f in self.faults)
