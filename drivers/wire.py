"""Byte codecs for the devices' messages when a device sits on the far side of a wire (the
real-time simulator over zenoh, a remote camera). Pure: bytes in, frozen types out.

Small messages are JSON with joint vectors keyed by joint name (the house rule for anything
that leaves the process); frames are binary: a short JSON header, then the colour bytes and
the depth as 16-bit units (a depth camera's own format), little-endian."""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.types import CameraIntrinsics, HandState, JointFault, RGBDFrame

FRAME_MAGIC = b"GRF1"
_U32 = struct.Struct("<I")


class WireError(ValueError):
    """A message that does not decode; the reason says what is wrong."""


@dataclass(frozen=True)
class DeviceKeys:
    """The zenoh key expressions of the device protocol under a prefix."""

    prefix: str

    @property
    def hand_state(self) -> str:
        return f"{self.prefix}/dev/hand/state"

    @property
    def hand_command(self) -> str:
        return f"{self.prefix}/dev/hand/command"

    @property
    def hand_force_limits(self) -> str:
        return f"{self.prefix}/dev/hand/force_limits"

    @property
    def wrist_pose(self) -> str:
        return f"{self.prefix}/dev/wrist/pose"

    @property
    def wrist_command(self) -> str:
        return f"{self.prefix}/dev/wrist/command"

    @property
    def camera_frame(self) -> str:
        return f"{self.prefix}/dev/camera/frame"

    @property
    def sim_status(self) -> str:
        return f"{self.prefix}/dev/sim/status"

    @property
    def sim_reset(self) -> str:
        """Simulator only: put the objects and the hand's carrier back where the scene began."""
        return f"{self.prefix}/dev/sim/reset"


def _loads(data: bytes | bytearray | memoryview, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(bytes(data))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WireError(f"{what}: not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise WireError(f"{what}: expected a JSON object")
    return obj


def _dumps(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def _finite_vector(obj: Any, names: Sequence[str], what: str) -> np.ndarray:
    if not isinstance(obj, Mapping):
        raise WireError(f"{what}: expected an object keyed by name")
    unknown = sorted(set(obj) - set(names))
    missing = [n for n in names if n not in obj]
    if unknown or missing:
        raise WireError(f"{what}: unknown names {unknown}, missing {missing}")
    out = np.empty(len(names))
    for i, n in enumerate(names):
        v = obj[n]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise WireError(f"{what}.{n}: expected a finite number, got {v!r}")
        out[i] = v
    return out


def _stamp(obj: Mapping[str, Any], what: str) -> int:
    s = obj.get("stamp_ns")
    if isinstance(s, bool) or not isinstance(s, int) or s < 0:
        raise WireError(f"{what}.stamp_ns: expected a non-negative integer, got {s!r}")
    return s


# --- joint targets, force limits, wrist poses --------------------------------------------


def encode_joint_targets(positions_rad: Sequence[float], stamp_ns: int) -> bytes:
    return _dumps(
        {
            "stamp_ns": stamp_ns,
            "positions_rad": dict(zip(ACTUATED_JOINTS, map(float, positions_rad), strict=True)),
        }
    )


def decode_joint_targets(data: bytes) -> tuple[int, np.ndarray]:
    obj = _loads(data, "joint targets")
    return _stamp(obj, "joint targets"), _finite_vector(
        obj.get("positions_rad"), ACTUATED_JOINTS, "positions_rad"
    )


def encode_force_limits(force_n: Sequence[float]) -> bytes:
    return _dumps({"force_n": dict(zip(FINGERS, map(float, force_n), strict=True))})


def decode_force_limits(data: bytes) -> np.ndarray:
    force = _finite_vector(_loads(data, "force limits").get("force_n"), FINGERS, "force_n")
    if np.any(force < 0):
        raise WireError("force_n: forces must be non-negative")
    return force


def _matrix(obj: Any, what: str) -> np.ndarray:
    try:
        T = np.asarray(obj, dtype=float)
    except (TypeError, ValueError):
        raise WireError(f"{what}: expected a 4x4 array of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise WireError(f"{what}: expected a finite 4x4 array, got shape {T.shape}")
    return T


def encode_pose(world_T_hand: np.ndarray, stamp_ns: int) -> bytes:
    return _dumps({"stamp_ns": stamp_ns, "world_T_hand": np.asarray(world_T_hand).tolist()})


def decode_pose(data: bytes) -> tuple[int, np.ndarray]:
    obj = _loads(data, "pose")
    return _stamp(obj, "pose"), _matrix(obj.get("world_T_hand"), "world_T_hand")


# --- hand state ---------------------------------------------------------------------------


def encode_hand_state(state: HandState) -> bytes:
    obj: dict[str, Any] = {
        "stamp_ns": state.stamp_ns,
        "positions_rad": dict(zip(ACTUATED_JOINTS, state.positions_rad.tolist(), strict=True)),
        "velocities_rad_s": dict(
            zip(ACTUATED_JOINTS, state.velocities_rad_s.tolist(), strict=True)
        ),
        "full_positions_rad": dict(
            zip(state.joint_names, state.full_positions_rad.tolist(), strict=True)
        ),
        "full_velocities_rad_s": dict(
            zip(state.joint_names, state.full_velocities_rad_s.tolist(), strict=True)
        ),
        "contact_n": dict(zip(FINGERS, state.contact_n.tolist(), strict=True)),
        "faults": {n: int(f) for n, f in zip(ACTUATED_JOINTS, state.faults, strict=False)},
    }
    if state.temperatures_c is not None:
        obj["temperatures_c"] = dict(
            zip(ACTUATED_JOINTS, state.temperatures_c.tolist(), strict=True)
        )
    if state.tactile is not None:
        obj["tactile"] = np.asarray(state.tactile).tolist()
    return _dumps(obj)


def decode_hand_state(data: bytes) -> HandState:
    what = "hand state"
    obj = _loads(data, what)
    full = obj.get("full_positions_rad")
    if not isinstance(full, Mapping) or not full:
        raise WireError(f"{what}.full_positions_rad: expected an object keyed by joint name")
    names = tuple(full)
    faults_obj = obj.get("faults", {})
    if not isinstance(faults_obj, Mapping) or any(
        isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in faults_obj.values()
    ):
        raise WireError(f"{what}.faults: expected non-negative integers keyed by joint")
    faults = tuple(JointFault(faults_obj.get(n, 0) & 0x2F) for n in ACTUATED_JOINTS)
    temps = obj.get("temperatures_c")
    tactile = obj.get("tactile")
    if tactile is not None:
        try:
            tactile = np.asarray(tactile, dtype=float)
        except (TypeError, ValueError):
            raise WireError(f"{what}.tactile: expected (5, 12, 6) numbers") from None
        if tactile.shape != (5, 12, 6) or not np.all(np.isfinite(tactile)):
            raise WireError(f"{what}.tactile: expected finite (5, 12, 6), got {tactile.shape}")
    return HandState(
        stamp_ns=_stamp(obj, what),
        positions_rad=_finite_vector(obj.get("positions_rad"), ACTUATED_JOINTS, "positions_rad"),
        velocities_rad_s=_finite_vector(
            obj.get("velocities_rad_s"), ACTUATED_JOINTS, "velocities_rad_s"
        ),
        joint_names=names,
        full_positions_rad=_finite_vector(full, names, "full_positions_rad"),
        full_velocities_rad_s=_finite_vector(
            obj.get("full_velocities_rad_s"), names, "full_velocities_rad_s"
        ),
        contact_n=_finite_vector(obj.get("contact_n"), FINGERS, "contact_n"),
        tactile=tactile,
        temperatures_c=None
        if temps is None
        else _finite_vector(temps, ACTUATED_JOINTS, "temperatures_c"),
        faults=faults,
    )


# --- frames -------------------------------------------------------------------------------


def encode_frame(frame: RGBDFrame, depth_scale_m: float = 0.001) -> bytes:
    k = frame.intrinsics
    color = np.ascontiguousarray(frame.color, dtype=np.uint8)
    if color.shape != (k.height, k.width, 3) or frame.depth_m.shape != (k.height, k.width):
        raise ValueError("frame arrays do not match its intrinsics")
    depth = np.nan_to_num(
        np.asarray(frame.depth_m, dtype=np.float64) / depth_scale_m, nan=0.0, posinf=0.0, neginf=0.0
    )
    units = np.where((depth >= 0) & (depth <= 65535), np.rint(depth), 0).astype("<u2")
    header = _dumps(
        {
            "stamp_ns": frame.stamp_ns,
            "intrinsics": {
                "width": k.width,
                "height": k.height,
                "fx": k.fx,
                "fy": k.fy,
                "cx": k.cx,
                "cy": k.cy,
            },
            "hand_T_cam": np.asarray(frame.hand_T_cam).tolist(),
            "depth_scale": depth_scale_m,
            "meta": dict(frame.meta),
        }
    )
    return FRAME_MAGIC + _U32.pack(len(header)) + header + color.tobytes() + units.tobytes()


def decode_frame(data: bytes | bytearray | memoryview) -> RGBDFrame:
    buf = memoryview(data)
    if len(buf) < 8 or bytes(buf[:4]) != FRAME_MAGIC:
        raise WireError("frame: bad magic (not a graspd frame)")
    (n,) = _U32.unpack(buf[4:8])
    if 8 + n > len(buf):
        raise WireError("frame: truncated header")
    head = _loads(buf[8 : 8 + n], "frame header")
    try:
        ik = head["intrinsics"]
        k = CameraIntrinsics(
            int(ik["width"]),
            int(ik["height"]),
            float(ik["fx"]),
            float(ik["fy"]),
            float(ik["cx"]),
            float(ik["cy"]),
        )
        scale = float(head["depth_scale"])
        meta = {str(a): str(b) for a, b in dict(head.get("meta", {})).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise WireError(f"frame header: missing or bad field ({exc})") from None
    if k.width <= 0 or k.height <= 0 or not k.fx > 0 or not k.fy > 0 or not scale > 0:
        raise WireError("frame header: sizes, focal lengths and depth_scale must be positive")
    hand_T_cam = _matrix(head.get("hand_T_cam"), "frame header.hand_T_cam")
    pixels = k.width * k.height
    body = buf[8 + n :]
    if len(body) != pixels * 5:
        raise WireError(
            f"frame: {len(body)} bytes of pixels for {k.width}x{k.height}, expected {pixels * 5}"
        )
    color = np.frombuffer(body[: pixels * 3], dtype=np.uint8).reshape(k.height, k.width, 3)
    units = np.frombuffer(body[pixels * 3 :], dtype="<u2").reshape(k.height, k.width)
    depth = (units.astype(np.float64) * scale).astype(np.float32)
    return RGBDFrame(_stamp(head, "frame header"), color.copy(), depth, k, hand_T_cam, meta)
