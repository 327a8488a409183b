"""The frame directory format: exact round trips, depth quantisation, and a named error for
every malformed directory."""

from __future__ import annotations

import itertools
import json
import pickle
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from drivers.frame_dir import (
    FrameDirError,
    quantise_depth,
    read_frame_dir,
    write_frame_dir,
)
from drivers.types import CameraIntrinsics, RGBDFrame

HAND_T_CAM = np.array(
    [
        [0.0, 0.0, 1.0, 0.05],
        [-1.0, 0.0, 0.0, 0.01],
        [0.0, -1.0, 0.0, 0.12],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def make_frame(h: int = 4, w: int = 6, *, seed: int = 0, stamp_ns: int = 123) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 2.0, (h, w)).astype(np.float32)
    depth[0, 0] = 0.0  # one pixel with no reading
    return RGBDFrame(
        stamp_ns=stamp_ns,
        color=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        depth_m=depth,
        intrinsics=CameraIntrinsics(width=w, height=h, fx=500.0, fy=501.5, cx=w / 2, cy=h / 2),
        hand_T_cam=HAND_T_CAM.copy(),
        meta={"renderer": "tiny"},
    )


def expected_depth(depth_m: np.ndarray, scale: float) -> np.ndarray:
    """The documented quantisation: round(depth / scale) * scale, then float32."""
    units = np.rint(np.asarray(depth_m, dtype=np.float64) / scale)
    return (units * scale).astype(np.float32)


def png_header(path: Path) -> tuple[int, int]:
    """(bit depth, colour type) straight from the file's IHDR."""
    head = path.read_bytes()[:26]
    return head[24], head[25]


def raw_png(path: Path, pixels: np.ndarray, *, bit_depth: int, colour_type: int) -> None:
    """A minimal PNG encoder for layouts Pillow will not write (16-bit RGB)."""
    h, w = pixels.shape[:2]
    data = pixels.astype(">u2" if bit_depth == 16 else np.uint8).reshape(h, -1).tobytes()
    row = len(data) // h
    raw = b"".join(b"\x00" + data[i * row : (i + 1) * row] for i in range(h))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


# --------------------------------------------------------------------------------------------
# round trips

_counter = itertools.count()


@st.composite
def frames(draw: st.DrawFn) -> tuple[RGBDFrame, np.ndarray, float]:
    h = draw(st.integers(1, 9))
    w = draw(st.integers(1, 9))
    scale = draw(st.sampled_from([0.001, 0.0001, 0.00025, 0.005]))
    # Stay in range here (overflow has its own test): the largest float32 <= 65535 units.
    max_depth = np.float32(65535 * scale)
    if max_depth > 65535 * scale:
        max_depth = np.nextafter(max_depth, np.float32(0))
    depth = draw(
        hnp.arrays(
            np.float32,
            (h, w),
            elements=st.one_of(st.just(0.0), st.floats(0.0, float(max_depth), width=32)),
        )
    )
    color = draw(hnp.arrays(np.uint8, (h, w, 3)))
    mask = draw(hnp.arrays(np.uint16, (h, w)))
    finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
    top = draw(hnp.arrays(np.float64, (3, 4), elements=finite))
    hand_T_cam = np.vstack([top, [0.0, 0.0, 0.0, 1.0]])
    positive = st.floats(1e-3, 1e5, allow_nan=False, allow_infinity=False)
    intrinsics = CameraIntrinsics(
        width=w,
        height=h,
        fx=draw(positive),
        fy=draw(positive),
        cx=draw(finite),
        cy=draw(finite),
    )
    frame = RGBDFrame(
        stamp_ns=draw(st.integers(0, 2**63 - 1)),
        color=color,
        depth_m=depth,
        intrinsics=intrinsics,
        hand_T_cam=hand_T_cam,
        meta=draw(st.dictionaries(st.text(max_size=5), st.text(max_size=5), max_size=3)),
    )
    return frame, mask, scale


@settings(
    max_examples=60,
    deadline=None,
    database=None,  # write nothing outside tmp_path
    # tmp_path is shared across examples; each example writes its own numbered subfolder.
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(frames())
def test_round_trip_is_exact(tmp_path: Path, drawn: tuple[RGBDFrame, np.ndarray, float]) -> None:
    frame, mask, scale = drawn
    truth = {"objects": [{"name": "cup", "label": 2}], "label": 1}
    path = write_frame_dir(
        tmp_path / f"f{next(_counter)}", frame, depth_scale=scale, mask=mask, truth=truth
    )
    record = read_frame_dir(path)
    got = record.frame

    assert record.path == path
    assert got.color.dtype == np.uint8 and np.array_equal(got.color, frame.color)
    assert got.depth_m.dtype == np.float32
    assert np.array_equal(got.depth_m, expected_depth(frame.depth_m, scale))
    assert np.array_equal(got.depth_m == 0, np.rint(frame.depth_m.astype(np.float64) / scale) == 0)
    assert record.mask is not None and record.mask.dtype == np.uint16
    assert np.array_equal(record.mask, mask)
    assert np.array_equal(got.hand_T_cam, frame.hand_T_cam)
    assert got.intrinsics == frame.intrinsics
    assert got.stamp_ns == frame.stamp_ns
    assert got.meta == frame.meta
    assert record.truth == truth


@settings(max_examples=200, deadline=None, database=None)
@given(
    depth=hnp.arrays(np.float64, 16, elements=st.floats(0.0, 65.535, allow_nan=False)),
    scale=st.sampled_from([0.001, 0.0001, 0.00025]),
)
def test_quantisation_error_is_at_most_half_a_unit(depth: np.ndarray, scale: float) -> None:
    depth = depth * (scale / 0.001)  # keep within 16 bits for every scale
    back = (quantise_depth(depth, scale).astype(np.float64) * scale).astype(np.float32)
    # Half a unit (a depth on a tie rounds either way, and depth * factor itself carries a
    # float64 rounding, hence the relative 1e-9), plus the one float32 rounding of the result.
    # (The float32 spacing is widened first: float32 + a Python float stays float32 in numpy 2,
    # which rounded the tolerance of an exact tie, 0.5 units, below it.)
    tolerance = scale / 2 * (1 + 1e-9) + np.spacing(np.abs(back)).astype(np.float64)
    assert np.all(np.abs(back.astype(np.float64) - depth) <= tolerance)


def test_written_pngs_really_are_16_bit(tmp_path: Path) -> None:
    frame = make_frame()
    mask = np.full((4, 6), 65535, dtype=np.uint16)
    mask[1, 2] = 0
    path = write_frame_dir(tmp_path / "f", frame, mask=mask)
    assert png_header(path / "color.png") == (8, 2)  # 8-bit RGB
    assert png_header(path / "depth.png") == (16, 0)  # 16-bit grey
    assert png_header(path / "mask.png") == (16, 0)
    with Image.open(path / "mask.png") as image:
        assert np.array_equal(np.array(image).astype(np.uint16), mask)


def test_invalid_and_far_depth_become_no_reading(tmp_path: Path) -> None:
    frame = make_frame(1, 8)
    depth = np.array(
        [[np.nan, np.inf, -np.inf, -0.5, 65.535, 65.5354, 65.5356, 1000.0]], dtype=np.float64
    )
    frame = RGBDFrame(
        stamp_ns=0,
        color=frame.color,
        depth_m=depth,
        intrinsics=frame.intrinsics,
        hand_T_cam=frame.hand_T_cam,
    )
    got = read_frame_dir(write_frame_dir(tmp_path / "f", frame)).frame.depth_m
    # 65.535 m and 65.5354 m round to 65535 mm, the largest unit; 65.5356 m would need 65536.
    want = np.array([[0, 0, 0, 0, 65.535, 65.535, 0, 0]], dtype=np.float32)
    assert np.array_equal(got, want)


def test_overwrite_drops_stale_mask_and_truth(tmp_path: Path) -> None:
    frame = make_frame()
    path = tmp_path / "f"
    write_frame_dir(path, frame, mask=np.ones((4, 6), np.uint16), truth={"label": 1})
    record = read_frame_dir(write_frame_dir(path, frame))
    assert record.mask is None and record.truth is None
    assert sorted(p.name for p in path.iterdir()) == ["camera.json", "color.png", "depth.png"]


def test_truth_with_numpy_values_is_written_as_plain_json(tmp_path: Path) -> None:
    truth = {"objects": [{"hand_T_obj": np.eye(4), "label": np.uint16(3)}]}
    record = read_frame_dir(write_frame_dir(tmp_path / "f", make_frame(), truth=truth))
    assert record.truth == {"objects": [{"hand_T_obj": np.eye(4).tolist(), "label": 3}]}


def test_missing_stamp_reads_as_zero(tmp_path: Path) -> None:
    path = write_frame_dir(tmp_path / "f", make_frame())
    camera = json.loads((path / "camera.json").read_text())
    del camera["stamp_ns"], camera["meta"]
    (path / "camera.json").write_text(json.dumps(camera))
    frame = read_frame_dir(path).frame
    assert frame.stamp_ns == 0 and frame.meta == {}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"depth_scale": 0.0}, "depth_scale"),
        ({"depth_scale": float("nan")}, "depth_scale"),
        ({"mask": np.zeros((3, 6), np.uint16)}, "mask"),
        ({"mask": np.full((4, 6), 70000, np.int64)}, "mask labels"),
        ({"mask": np.zeros((4, 6), np.float32)}, "integer"),
        ({"truth": {"x": float("nan")}}, "truth"),
        ({"truth": {"x": object()}}, "truth"),
    ],
)
def test_write_rejects_bad_arguments(tmp_path: Path, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        write_frame_dir(tmp_path / "f", make_frame(), **kwargs)
    assert not (tmp_path / "f").exists()  # checked before anything is written


def test_write_rejects_bad_frames(tmp_path: Path) -> None:
    good = make_frame()
    bad_frames = [
        RGBDFrame(0, good.color[:, :-1], good.depth_m, good.intrinsics, good.hand_T_cam),
        RGBDFrame(0, good.color, good.depth_m[:-1], good.intrinsics, good.hand_T_cam),
        RGBDFrame(0, good.color.astype(np.float32), good.depth_m, good.intrinsics, good.hand_T_cam),
        RGBDFrame(0, good.color, good.depth_m, good.intrinsics, np.eye(3)),
        RGBDFrame(0, good.color, good.depth_m, good.intrinsics, HAND_T_CAM * 2),
    ]
    for frame in bad_frames:
        with pytest.raises(ValueError):
            write_frame_dir(tmp_path / "f", frame)
    assert not (tmp_path / "f").exists()


# --------------------------------------------------------------------------------------------
# malformed directories: each raises FrameDirError naming the file at fault


def edit_camera(**changes: object) -> Callable[[Path], None]:
    def edit(path: Path) -> None:
        camera = json.loads((path / "camera.json").read_text())
        for key, value in changes.items():
            if value is ...:
                del camera[key]
            else:
                camera[key] = value
        (path / "camera.json").write_text(json.dumps(camera))  # NaN/Infinity written as is

    return edit


def replace_png(name: str, pixels: np.ndarray) -> Callable[[Path], None]:
    return lambda path: Image.fromarray(pixels).save(path / name)


def write_text(name: str, text: str) -> Callable[[Path], None]:
    return lambda path: (path / name).write_text(text)


def truncate(name: str) -> Callable[[Path], None]:
    def edit(path: Path) -> None:
        data = (path / name).read_bytes()
        (path / name).write_bytes(data[: len(data) // 2])

    return edit


def delete(name: str) -> Callable[[Path], None]:
    return lambda path: (path / name).unlink()


BOTTOM_WRONG = [*HAND_T_CAM[:3].tolist(), [0.0, 0.0, 0.1, 1.0]]
WITH_NAN = [[float("nan"), *HAND_T_CAM[0, 1:].tolist()], *HAND_T_CAM[1:].tolist()]

MALFORMED: dict[str, tuple[Callable[[Path], None], str, str]] = {
    # case: (edit, file at fault, words in the reason)
    "no color.png": (delete("color.png"), "color.png", "missing"),
    "no depth.png": (delete("depth.png"), "depth.png", "missing"),
    "no camera.json": (delete("camera.json"), "camera.json", "missing"),
    "camera.json not JSON": (write_text("camera.json", "{width: 6"), "camera.json", "JSON"),
    "camera.json a list": (write_text("camera.json", "[1, 2]"), "camera.json", "object"),
    "truth.json not JSON": (write_text("truth.json", "{'a': 1}"), "truth.json", "JSON"),
    "truth.json a string": (write_text("truth.json", '"cup"'), "truth.json", "object"),
    "8-bit depth": (
        replace_png("depth.png", np.zeros((4, 6), np.uint8)),
        "depth.png",
        "16-bit",
    ),
    "8-bit mask": (replace_png("mask.png", np.zeros((4, 6), np.uint8)), "mask.png", "16-bit"),
    "RGB depth": (
        replace_png("depth.png", np.zeros((4, 6, 3), np.uint8)),
        "depth.png",
        "16-bit greyscale",
    ),
    "grey color": (replace_png("color.png", np.zeros((4, 6), np.uint8)), "color.png", "RGB"),
    "RGBA color": (replace_png("color.png", np.zeros((4, 6, 4), np.uint8)), "color.png", "RGBA"),
    # Pillow would silently open this as 8-bit RGB: only the header check catches it.
    "16-bit color": (
        lambda p: raw_png(p / "color.png", np.zeros((4, 6, 3)), bit_depth=16, colour_type=2),
        "color.png",
        "16-bit RGB",
    ),
    "color.png not a PNG": (write_text("color.png", "hello"), "color.png", "not a PNG"),
    "truncated depth.png": (truncate("depth.png"), "depth.png", "decode"),
    "depth size mismatch": (
        replace_png("depth.png", np.zeros((4, 5), np.uint16)),
        "depth.png",
        "5x4",
    ),
    "color size mismatch": (
        replace_png("color.png", np.zeros((3, 6, 3), np.uint8)),
        "color.png",
        "6x3",
    ),
    "mask size mismatch": (
        replace_png("mask.png", np.zeros((6, 4), np.uint16)),
        "mask.png",
        "4x6",
    ),
    "camera.json size mismatch": (edit_camera(width=7), "color.png", "camera.json says 7x4"),
    "no width": (edit_camera(width=...), "camera.json", "'width'"),
    "width is true": (edit_camera(width=True), "camera.json", "'width'"),
    "width not integer": (edit_camera(width=6.5), "camera.json", "'width'"),
    "fx zero": (edit_camera(fx=0.0), "camera.json", "'fx'"),
    "fy negative": (edit_camera(fy=-1.0), "camera.json", "'fy'"),
    "fx a string": (edit_camera(fx="500"), "camera.json", "'fx'"),
    "cx NaN": (edit_camera(cx=float("nan")), "camera.json", "'cx'"),
    "cy infinite": (edit_camera(cy=float("inf")), "camera.json", "'cy'"),
    "no depth_scale": (edit_camera(depth_scale=...), "camera.json", "'depth_scale'"),
    "depth_scale zero": (edit_camera(depth_scale=0), "camera.json", "'depth_scale'"),
    "no hand_T_cam": (edit_camera(hand_T_cam=...), "camera.json", "'hand_T_cam'"),
    "hand_T_cam 3x4": (edit_camera(hand_T_cam=HAND_T_CAM[:3].tolist()), "camera.json", "4x4"),
    "hand_T_cam flat": (edit_camera(hand_T_cam=HAND_T_CAM.ravel().tolist()), "camera.json", "4x4"),
    "hand_T_cam ragged": (
        edit_camera(hand_T_cam=[*HAND_T_CAM[:3].tolist(), [0, 0, 1]]),
        "camera.json",
        "4x4",
    ),
    "hand_T_cam NaN": (edit_camera(hand_T_cam=WITH_NAN), "camera.json", "non-finite"),
    "hand_T_cam bottom row": (edit_camera(hand_T_cam=BOTTOM_WRONG), "camera.json", "bottom row"),
    "stamp_ns a float": (edit_camera(stamp_ns=1.5), "camera.json", "'stamp_ns'"),
    "meta not strings": (edit_camera(meta={"gpu": 1}), "camera.json", "'meta'"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_directory_raises_naming_the_file(tmp_path: Path, case: str) -> None:
    edit, file, reason = MALFORMED[case]
    path = write_frame_dir(
        tmp_path / "f", make_frame(), mask=np.zeros((4, 6), np.uint16), truth={"label": 1}
    )
    edit(path)
    with pytest.raises(FrameDirError) as caught:
        read_frame_dir(path)
    assert caught.value.file == path / file
    assert str(path / file) in str(caught.value)
    assert reason in str(caught.value)


def test_not_a_directory(tmp_path: Path) -> None:
    with pytest.raises(FrameDirError, match="no such directory") as caught:
        read_frame_dir(tmp_path / "absent")
    assert caught.value.file == tmp_path / "absent"


def test_error_survives_pickling() -> None:
    # Perception workers run in other processes and send their errors back.
    error = pickle.loads(pickle.dumps(FrameDirError(Path("/x/depth.png"), "missing")))
    assert isinstance(error, FrameDirError)
    assert (error.file, error.reason, str(error)) == (
        Path("/x/depth.png"),
        "missing",
        "/x/depth.png: missing",
    )
