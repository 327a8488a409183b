"""The O7's raw units and graspd's SI units.

Position: each actuated joint is one byte on the bus, linear in angle, raw 255 = the URDF lower
limit (open) and raw 0 = the upper limit (closed): q = lower + (upper - lower) (255 - raw) / 255.
The bus carries the 7 values in the O7's CAN order; graspd's vectors use
`config.o7.ACTUATED_JOINTS` order, and the mapping reorders.

Rounding to the nearest raw step makes the radians -> raw -> radians error at most half a step,
(upper - lower) / 510 rad (about 1.3 mrad for a finger's curl); raw -> radians -> raw is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from config.o7 import ACTUATED_JOINTS
from config.urdf_read import read_joints

RAW_MAX = 255

# The order of the 7 values in an O7 position/torque/speed frame (fact sheet, CAN section).
CAN_ORDER: tuple[str, ...] = (
    "thumb_cmc_pitch",  # thumb flex
    "thumb_cmc_yaw",  # thumb abduction
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
    "thumb_cmc_roll",  # thumb rotation
)
# CAN_ORDER[i] == ACTUATED_JOINTS[_CAN_FROM_ACT[i]]
_CAN_FROM_ACT = np.array([ACTUATED_JOINTS.index(n) for n in CAN_ORDER])
_ACT_FROM_CAN = np.argsort(_CAN_FROM_ACT)

# Torque (current) limit: 6.5 mA per unit, 255 units = 1657.5 mA.
CURRENT_MA_PER_UNIT = 6.5


@dataclass(frozen=True)
class PositionMap:
    """Raw position bytes <-> actuated joint angles, with each joint's limits from the URDF."""

    lower_rad: tuple[float, ...]  # ACTUATED_JOINTS order
    upper_rad: tuple[float, ...]

    @classmethod
    def from_urdf(cls, urdf: Path | str) -> PositionMap:
        joints = read_joints(urdf)
        missing = [n for n in ACTUATED_JOINTS if n not in joints]
        if missing:
            raise ValueError(f"{urdf}: no actuated joints {missing}")
        lower = tuple(joints[n].lower for n in ACTUATED_JOINTS)
        upper = tuple(joints[n].upper for n in ACTUATED_JOINTS)
        for n, lo, hi in zip(ACTUATED_JOINTS, lower, upper, strict=True):
            if not hi > lo:
                raise ValueError(f"{urdf}: joint {n} has an empty range [{lo}, {hi}]")
        return cls(lower, upper)

    @property
    def step_rad(self) -> np.ndarray:
        """One raw step, per actuated joint."""
        return (np.asarray(self.upper_rad) - np.asarray(self.lower_rad)) / RAW_MAX

    def to_raw(self, q_act: Sequence[float] | np.ndarray) -> tuple[int, ...]:
        """Actuated angles (ACTUATED_JOINTS order) -> 7 raw bytes in CAN order, clamped to the
        joint range. NaN or infinite input raises ValueError: it must never become motion."""
        q = np.asarray(q_act, dtype=float)
        if q.shape != (len(ACTUATED_JOINTS),):
            raise ValueError(f"expected {len(ACTUATED_JOINTS)} joint angles, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"joint angles must be finite, got {q.tolist()}")
        lo, hi = np.asarray(self.lower_rad), np.asarray(self.upper_rad)
        frac = (np.clip(q, lo, hi) - lo) / (hi - lo)
        raw = np.rint(RAW_MAX * (1.0 - frac)).astype(int)
        return tuple(int(v) for v in raw[_CAN_FROM_ACT])

    def from_raw(self, raw_can: Sequence[int]) -> np.ndarray:
        """7 raw values in CAN order -> actuated angles (ACTUATED_JOINTS order); values outside
        0..255 are clamped."""
        raw = np.asarray(raw_can, dtype=float)
        if raw.shape != (len(CAN_ORDER),):
            raise ValueError(f"expected {len(CAN_ORDER)} raw values, got shape {raw.shape}")
        raw = np.clip(raw, 0, RAW_MAX)[_ACT_FROM_CAN]
        lo, hi = np.asarray(self.lower_rad), np.asarray(self.upper_rad)
        return lo + (hi - lo) * (RAW_MAX - raw) / RAW_MAX


def current_ma_to_raw(current_ma: float) -> int:
    """A torque (current) limit in mA -> the raw byte, clamped to 0..255 (0..1657.5 mA)."""
    if not math.isfinite(current_ma):
        raise ValueError(f"current must be finite, got {current_ma}")
    return int(min(RAW_MAX, max(0, round(current_ma / CURRENT_MA_PER_UNIT))))


def raw_to_current_ma(raw: int) -> float:
    return min(RAW_MAX, max(0, int(raw))) * CURRENT_MA_PER_UNIT
