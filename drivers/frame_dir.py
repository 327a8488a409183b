"""The frame directory: one RGB-D frame on disk, as the simulator's snapshots, the recorded-frame
camera and the perception CLI share it.

    color.png    8-bit RGB
    depth.png    16-bit unsigned grey, depth in units of `depth_scale` metres, 0 = no reading
    camera.json  width, height, fx, fy, cx, cy (OpenCV pinhole: pixel (u, v) at integer
                 coordinates is that pixel's centre; X = (u - cx) Z / fx, Y = (v - cy) Z / fy;
                 the camera looks along +Z, y down), depth_scale (metres per unit), hand_T_cam
                 (4x4 row-major, maps camera-frame points into the hand frame); optional
                 stamp_ns and meta (a string -> string dict)
    mask.png     optional, 16-bit labels, 0 = background (the simulator writes it)
    truth.json   optional, any JSON object (the simulator's ground truth), passed through as is

Depth is quantised to round(depth / depth_scale): the error is at most depth_scale / 2, and a
depth that does not fit in 16 bits (or is NaN, infinite or negative) is written as 0, "no
reading", rather than clipped to a wrong but plausible distance. Reading checks everything and
raises `FrameDirError` naming the file and what is wrong with it.
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from drivers.types import CameraIntrinsics, RGBDFrame

COLOR_PNG = "color.png"
DEPTH_PNG = "depth.png"
CAMERA_JSON = "camera.json"
MASK_PNG = "mask.png"
TRUTH_JSON = "truth.json"
# Optional: the hand's actuated joint angles when the frame was taken, so that perception can
# mask the fingers a hand-mounted camera sees ({"positions_rad": {joint: angle}}).
HAND_JSON = "hand.json"
REQUIRED_FILES: tuple[str, ...] = (COLOR_PNG, DEPTH_PNG, CAMERA_JSON)

DEFAULT_DEPTH_SCALE_M = 0.001  # millimetres, what RealSense and the simulator use
_UINT16_MAX = 65535

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG IHDR colour types (PNG spec, section 11.2.2).
_PNG_GREY = 0
_PNG_RGB = 2
_PNG_COLOUR_TYPES = {0: "greyscale", 2: "RGB", 3: "palette", 4: "greyscale+alpha", 6: "RGBA"}
# Pillow opens 16-bit greyscale PNGs as "I;16" (recent versions), "I;16B" or "I" (older ones).
_PIL_16BIT_MODES = frozenset({"I;16", "I;16B", "I"})


class FrameDirError(ValueError):
    """A frame directory (or one of its files) is missing or malformed; `file` names it."""

    def __init__(self, file: Path | str, reason: str) -> None:
        super().__init__(f"{file}: {reason}")
        self.file = Path(file)
        self.reason = reason

    def __reduce__(self) -> tuple[type[FrameDirError], tuple[Path, str]]:
        # Perception runs in worker processes: the error must survive pickling with its fields.
        return (type(self), (self.file, self.reason))


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One frame directory as read: the frame, and the simulator's label mask and ground truth
    where the directory has them. `frame.stamp_ns` is 0 when camera.json carries no stamp."""

    frame: RGBDFrame
    mask: np.ndarray | None  # (H, W) uint16 labels, 0 = background
    truth: dict[str, Any] | None
    path: Path
    hand_positions_rad: dict[str, float] | None = None


# --------------------------------------------------------------------------------------------
# writing


def write_frame_dir(
    path: Path,
    frame: RGBDFrame,
    *,
    depth_scale: float = DEFAULT_DEPTH_SCALE_M,
    mask: np.ndarray | None = None,
    truth: dict[str, Any] | None = None,
    hand_positions_rad: dict[str, float] | None = None,
) -> Path:
    """Write `frame` (and the optional mask and truth) as a frame directory at `path`, creating
    it. Everything is checked before any file is written, so a bad frame raises ValueError and
    leaves no half-written directory; what this writes, `read_frame_dir` accepts."""
    path = Path(path)
    if isinstance(depth_scale, bool) or not (
        isinstance(depth_scale, int | float) and math.isfinite(depth_scale) and depth_scale > 0
    ):
        raise ValueError(
            f"depth_scale must be a positive finite number of metres, got {depth_scale!r}"
        )
    depth_scale = float(depth_scale)
    camera = _camera_json(frame, depth_scale)
    # The same checks the reader makes, so the writer can never produce a directory it rejects.
    _parse_camera(camera, path / CAMERA_JSON)
    h, w = frame.intrinsics.height, frame.intrinsics.width

    color = np.asarray(frame.color)
    if color.shape != (h, w, 3) or color.dtype != np.uint8:
        raise ValueError(
            f"color must be a ({h}, {w}, 3) uint8 array to match the intrinsics, "
            f"got {color.shape} {color.dtype}"
        )
    depth = np.asarray(frame.depth_m)
    if depth.shape != (h, w) or not (
        np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)
    ):
        raise ValueError(
            f"depth_m must be a ({h}, {w}) real array to match the intrinsics, "
            f"got {depth.shape} {depth.dtype}"
        )
    depth_units = quantise_depth(depth, depth_scale)
    mask_u16 = None if mask is None else _mask_u16(np.asarray(mask), (h, w))
    truth_text = None if truth is None else _truth_text(truth)
    hand_text = None if hand_positions_rad is None else _hand_text(hand_positions_rad)

    path.mkdir(parents=True, exist_ok=True)
    _save_png(path / COLOR_PNG, Image.fromarray(np.ascontiguousarray(color)), "RGB")
    _save_png(path / DEPTH_PNG, Image.fromarray(depth_units), "I;16")
    # An overwritten directory must not keep a mask or truth that belonged to an older frame.
    if mask_u16 is None:
        (path / MASK_PNG).unlink(missing_ok=True)
    else:
        _save_png(path / MASK_PNG, Image.fromarray(mask_u16), "I;16")
    if truth_text is None:
        (path / TRUTH_JSON).unlink(missing_ok=True)
    else:
        _save_text(path / TRUTH_JSON, truth_text)
    if hand_text is None:
        (path / HAND_JSON).unlink(missing_ok=True)
    else:
        _save_text(path / HAND_JSON, hand_text)
    # camera.json last: a first write interrupted midway leaves no camera.json, and the
    # reader refuses the directory instead of pairing images with nothing.
    _save_text(path / CAMERA_JSON, json.dumps(camera, indent=2, allow_nan=False) + "\n")
    return path


def quantise_depth(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """Metres -> uint16 units of `depth_scale`: round to nearest (ties to even, like Python's
    round), and 0 ("no reading") for NaN, infinite, negative or too-far values."""
    with np.errstate(invalid="ignore", over="ignore"):
        units = np.rint(np.asarray(depth_m, dtype=np.float64) / depth_scale)
    valid = np.isfinite(units) & (units >= 0) & (units <= _UINT16_MAX)
    return np.where(valid, units, 0.0).astype(np.uint16)


def _camera_json(frame: RGBDFrame, depth_scale: float) -> dict[str, Any]:
    k = frame.intrinsics
    hand_T_cam = np.asarray(frame.hand_T_cam, dtype=np.float64)

    def as_int(name: str, value: Any) -> int:
        # numpy integers are fine, 640.5 or True are not: JSON must say exactly what the frame is.
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ValueError(f"intrinsics.{name} must be an integer, got {value!r}")
        return int(value)

    return {
        "width": as_int("width", k.width),
        "height": as_int("height", k.height),
        "fx": float(k.fx),
        "fy": float(k.fy),
        "cx": float(k.cx),
        "cy": float(k.cy),
        "depth_scale": depth_scale,
        "hand_T_cam": hand_T_cam.tolist(),
        "stamp_ns": as_int("stamp_ns", frame.stamp_ns),
        "meta": dict(frame.meta),
    }


def _mask_u16(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if mask.shape != shape:
        raise ValueError(f"mask must be {shape} to match the intrinsics, got {mask.shape}")
    if mask.dtype == np.bool_:
        return mask.astype(np.uint16)
    if not np.issubdtype(mask.dtype, np.integer):
        raise ValueError(f"mask must hold integer labels, got {mask.dtype}")
    # Labels are identities: wrapping or clipping one would silently merge two objects.
    if mask.size and (mask.min() < 0 or mask.max() > _UINT16_MAX):
        raise ValueError(f"mask labels must be in 0..{_UINT16_MAX}, got {mask.min()}..{mask.max()}")
    return np.ascontiguousarray(mask, dtype=np.uint16)


def _hand_text(positions: dict[str, float]) -> str:
    clean = {str(k): float(v) for k, v in positions.items()}
    if not all(math.isfinite(v) for v in clean.values()):
        raise ValueError("hand joint angles must be finite")
    return json.dumps({"positions_rad": clean}, indent=2) + "\n"


def _read_hand(file: Path) -> dict[str, float]:
    obj = _load_json_object(file)
    positions = obj.get("positions_rad")
    if not isinstance(positions, dict) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in positions.values()
    ):
        raise FrameDirError(file, "positions_rad must map joint names to finite angles")
    return {str(k): float(v) for k, v in positions.items()}


def _truth_text(truth: dict[str, Any]) -> str:
    if not isinstance(truth, dict):
        raise ValueError(f"truth must be a dict (a JSON object), got {type(truth).__name__}")

    def numpy_to_json(value: Any) -> Any:
        # The simulator's poses are numpy arrays; JSON wants lists and plain numbers.
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.generic):
            return value.item()
        raise TypeError(f"truth holds a {type(value).__name__}, which JSON cannot represent")

    try:
        # allow_nan=False: NaN is not JSON, and other tools reading truth.json would choke on it.
        return json.dumps(truth, indent=2, allow_nan=False, default=numpy_to_json) + "\n"
    except (TypeError, ValueError) as e:
        raise ValueError(f"truth is not JSON-serialisable: {e}") from e


def _save_png(path: Path, image: Image.Image, expect_mode: str) -> None:
    # Pillow picks the mode from the dtype; if a future Pillow picked another (e.g. "I", which it
    # cannot even save as PNG), the file would not be the 16-bit PNG the format promises.
    if image.mode != expect_mode:
        raise RuntimeError(
            f"Pillow made a {image.mode!r} image for {path.name}, not {expect_mode!r}"
        )
    tmp = path.with_name(path.name + ".tmp")
    image.save(tmp, format="PNG")
    os.replace(tmp, path)  # a reader never sees a half-written file


def _save_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------
# reading


def read_frame_dir(path: Path) -> FrameRecord:
    """Read and check a frame directory; raises FrameDirError naming the file at fault."""
    return _read_frame_dir(Path(path))[0]


def is_frame_dir(path: Path) -> bool:
    """Whether `path` looks like a frame directory (holds any of its required files); whether
    it is a valid one is for `read_frame_dir` to say."""
    path = Path(path)
    return path.is_dir() and any((path / name).exists() for name in REQUIRED_FILES)


def _read_frame_dir(path: Path) -> tuple[FrameRecord, int | None]:
    """The record, and the stamp camera.json carries (None when it has none): the recorded
    camera must tell "no stamp" from a stamp of 0, which sim time starts at."""
    if not path.is_dir():
        raise FrameDirError(path, "not a directory" if path.exists() else "no such directory")
    for name in REQUIRED_FILES:
        if not (path / name).is_file():
            raise FrameDirError(
                path / name,
                "missing (a frame directory needs color.png, depth.png and camera.json)",
            )

    camera_file = path / CAMERA_JSON
    camera = _load_json_object(camera_file)
    intrinsics, depth_scale, hand_T_cam, stamp_ns, meta = _parse_camera(camera, camera_file)
    size = (intrinsics.width, intrinsics.height)

    color = _load_png(
        path / COLOR_PNG, bit_depth=8, colour_type=_PNG_RGB, size=size, what="8-bit RGB"
    )
    depth_units = _load_png(
        path / DEPTH_PNG, bit_depth=16, colour_type=_PNG_GREY, size=size, what="16-bit greyscale"
    )
    # float64 product, then one rounding to float32: exactly float32(units * depth_scale).
    depth_m = (depth_units.astype(np.float64) * depth_scale).astype(np.float32)

    mask = None
    if (path / MASK_PNG).exists():
        mask = _load_png(
            path / MASK_PNG, bit_depth=16, colour_type=_PNG_GREY, size=size, what="16-bit greyscale"
        )
    truth = _load_json_object(path / TRUTH_JSON) if (path / TRUTH_JSON).exists() else None
    hand = _read_hand(path / HAND_JSON) if (path / HAND_JSON).exists() else None

    frame = RGBDFrame(
        stamp_ns=0 if stamp_ns is None else stamp_ns,
        color=color,
        depth_m=depth_m,
        intrinsics=intrinsics,
        hand_T_cam=hand_T_cam,
        meta=meta,
    )
    record = FrameRecord(frame=frame, mask=mask, truth=truth, path=path, hand_positions_rad=hand)
    return record, stamp_ns


def _load_json_object(file: Path) -> dict[str, Any]:
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FrameDirError(file, f"cannot read: {e}") from e
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise FrameDirError(file, f"not valid JSON: {e}") from e
    if not isinstance(value, dict):
        raise FrameDirError(file, f"must hold a JSON object, not a {type(value).__name__}")
    return value


_CameraFields = tuple[CameraIntrinsics, float, np.ndarray, int | None, dict[str, str]]


def _parse_camera(camera: dict[str, Any], file: Path) -> _CameraFields:
    def fail(reason: str) -> FrameDirError:
        return FrameDirError(file, reason)

    def get(key: str) -> Any:
        if key not in camera:
            raise fail(f"missing key {key!r}")
        return camera[key]

    def positive_int(key: str) -> int:
        value = get(key)
        # bool is an int in Python, but `"width": true` is a broken file, not a width of 1.
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise fail(f"{key!r} must be a positive integer, got {value!r}")
        return value

    def finite(key: str, *, positive: bool = False) -> float:
        value = get(key)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise fail(f"{key!r} must be a finite number, got {value!r}")
        if positive and value <= 0:
            raise fail(f"{key!r} must be positive, got {value!r}")
        return float(value)

    width, height = positive_int("width"), positive_int("height")
    fx, fy = finite("fx", positive=True), finite("fy", positive=True)
    cx, cy = finite("cx"), finite("cy")
    depth_scale = finite("depth_scale", positive=True)

    raw = get("hand_T_cam")
    if not (
        isinstance(raw, list)
        and len(raw) == 4
        and all(isinstance(row, list) and len(row) == 4 for row in raw)
        and all(isinstance(x, int | float) and not isinstance(x, bool) for row in raw for x in row)
    ):
        raise fail("'hand_T_cam' must be a 4x4 nested list of numbers (row-major)")
    hand_T_cam = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(hand_T_cam)):
        raise fail("'hand_T_cam' has non-finite entries")
    if not np.array_equal(hand_T_cam[3], [0.0, 0.0, 0.0, 1.0]):
        raise fail(f"'hand_T_cam' bottom row must be [0, 0, 0, 1], got {raw[3]}")

    stamp_ns = camera.get("stamp_ns")
    if stamp_ns is not None and (isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int)):
        raise fail(f"'stamp_ns' must be an integer (nanoseconds), got {stamp_ns!r}")
    meta = camera.get("meta", {})
    if not (
        isinstance(meta, dict)
        and all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items())
    ):
        raise fail("'meta' must be an object of string values")

    intrinsics = CameraIntrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)
    return intrinsics, depth_scale, hand_T_cam, stamp_ns, dict(meta)


def _load_png(
    file: Path, *, bit_depth: int, colour_type: int, size: tuple[int, int], what: str
) -> np.ndarray:
    """Decode a PNG after checking its header: Pillow alone would hide a wrong bit depth (it
    opens 16-bit RGB as 8-bit "RGB", and 1/2/4-bit grey as "L" or "1")."""
    try:
        with file.open("rb") as f:
            head = f.read(26)
    except OSError as e:
        raise FrameDirError(file, f"cannot read: {e}") from e
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise FrameDirError(file, "not a PNG file")
    got_depth, got_type = head[24], head[25]
    if (got_depth, got_type) != (bit_depth, colour_type):
        got = _PNG_COLOUR_TYPES.get(got_type, f"colour type {got_type}")
        raise FrameDirError(file, f"must be {what}, but is {got_depth}-bit {got}")
    png_size = struct.unpack(">II", head[16:24])
    if png_size != size:
        raise FrameDirError(
            file,
            f"is {png_size[0]}x{png_size[1]} but camera.json says {size[0]}x{size[1]}",
        )
    try:
        with Image.open(file) as image:
            image.load()
            mode = image.mode
            pixels = np.array(image)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:
        raise FrameDirError(file, f"cannot decode: {e}") from e

    if bit_depth == 8:
        if mode != "RGB" or pixels.shape != (size[1], size[0], 3):
            raise FrameDirError(file, f"decoded as {mode} {pixels.shape}, expected 8-bit RGB")
        return pixels.astype(np.uint8, copy=False)
    if mode not in _PIL_16BIT_MODES or pixels.shape != (size[1], size[0]):
        raise FrameDirError(file, f"decoded as {mode} {pixels.shape}, expected 16-bit greyscale")
    # "I" decodes to int32 and "I;16B" to big-endian: both hold 0..65535, so this is exact.
    return pixels.astype(np.uint16)
