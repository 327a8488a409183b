"""The recorded-frame camera: order, looping, the end of a recording, stamps and pacing."""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.frame_dir import FrameDirError, write_frame_dir
from drivers.interfaces import Camera, DeviceError
from drivers.recorded_camera import RecordedCamera
from drivers.types import CameraIntrinsics, RGBDFrame

H, W = 3, 4


def frame(value: int, stamp_ns: int = 1000) -> RGBDFrame:
    """A frame whose every color byte is `value`, so playback order is visible."""
    return RGBDFrame(
        stamp_ns=stamp_ns,
        color=np.full((H, W, 3), value, dtype=np.uint8),
        depth_m=np.full((H, W), 0.5, dtype=np.float32),
        intrinsics=CameraIntrinsics(width=W, height=H, fx=100.0, fy=100.0, cx=1.5, cy=1.0),
        hand_T_cam=np.eye(4),
        meta={"renderer": "test"},
    )


def value_of(f: RGBDFrame) -> int:
    return int(f.color[0, 0, 0])


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """Three frames written out of name order: b (20), c (30), a (10)."""
    folder = tmp_path / "rec"
    for name, value in [("b", 20), ("c", 30), ("a", 10)]:
        write_frame_dir(folder / f"frame_{name}", frame(value, stamp_ns=value * 1000))
    (folder / "notes.txt").write_text("not a frame")
    (folder / "plots").mkdir()  # a subfolder with none of a frame's files is skipped
    return folder


def test_plays_in_sorted_name_order_then_ends(recording: Path) -> None:
    camera = RecordedCamera(recording)
    assert isinstance(camera, Camera)
    assert camera.frames_total == 3
    assert [value_of(camera.read()) for _ in range(3)] == [10, 20, 30]
    for _ in range(2):  # and keeps saying so
        with pytest.raises(DeviceError, match="recording ended after 3 frames"):
            camera.read()


def test_loops(recording: Path) -> None:
    camera = RecordedCamera(recording, loop=True)
    assert [value_of(camera.read()) for _ in range(7)] == [10, 20, 30, 10, 20, 30, 10]


def test_stamps_are_monotonic_read_times(recording: Path) -> None:
    camera = RecordedCamera(recording, loop=True)
    stamps = []
    for _ in range(6):
        before = time.monotonic_ns()
        f = camera.read()
        after = time.monotonic_ns()
        assert before <= f.stamp_ns <= after
        stamps.append(f.stamp_ns)
    assert all(a < b for a, b in itertools.pairwise(stamps))


def test_recorded_stamp_kept_in_meta(recording: Path, tmp_path: Path) -> None:
    f = RecordedCamera(recording).read()
    assert f.meta == {"renderer": "test", "recorded_stamp_ns": "10000"}

    # A frame without a recorded stamp gets no recorded_stamp_ns; sim time 0 is still a stamp.
    single = write_frame_dir(tmp_path / "one", frame(5, stamp_ns=0))
    assert RecordedCamera(single).read().meta["recorded_stamp_ns"] == "0"
    camera = json.loads((single / "camera.json").read_text())
    del camera["stamp_ns"]
    (single / "camera.json").write_text(json.dumps(camera))
    assert "recorded_stamp_ns" not in RecordedCamera(single).read().meta


def test_a_frame_directory_plays_as_one_frame(recording: Path) -> None:
    camera = RecordedCamera(recording / "frame_c")
    assert camera.frames_total == 1
    assert value_of(camera.read()) == 30
    with pytest.raises(DeviceError, match="recording ended after 1 frames"):
        camera.read()


def test_each_read_returns_fresh_arrays(recording: Path) -> None:
    camera = RecordedCamera(recording / "frame_a", loop=True)
    first = camera.read()
    first.color[:] = 0  # a caller scribbling on its frame must not change the recording
    assert value_of(camera.read()) == 10


def test_paced_reads_sleep_until_the_next_frame_is_due(recording: Path) -> None:
    now = [0]
    sleeps: list[float] = []

    def clock() -> int:
        return now[0]

    def sleep(seconds: float) -> None:
        sleeps.append(seconds)
        now[0] += round(seconds * 1e9)

    camera = RecordedCamera(recording, loop=True, rate_hz=10.0, clock=clock, sleep=sleep)
    stamps = [camera.read().stamp_ns]  # the first frame comes at once
    now[0] += 30_000_000  # the caller works for 30 ms
    stamps.append(camera.read().stamp_ns)
    stamps.append(camera.read().stamp_ns)
    assert sleeps == pytest.approx([0.07, 0.1])
    assert stamps == [0, 100_000_000, 200_000_000]

    # After a stall longer than a period the schedule restarts instead of bursting to catch up.
    now[0] += 500_000_000
    sleeps.clear()
    stalled = camera.read().stamp_ns
    assert sleeps == []
    assert camera.read().stamp_ns == stalled + 100_000_000


@pytest.mark.parametrize("rate_hz", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_rate_is_refused(recording: Path, rate_hz: float) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        RecordedCamera(recording, rate_hz=rate_hz)


def test_empty_or_frameless_folder_is_refused(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FrameDirError, match="no frame directories") as caught:
        RecordedCamera(empty)
    assert caught.value.file == empty

    (empty / "plots").mkdir()
    (empty / "readme.txt").write_text("hi")
    with pytest.raises(FrameDirError, match="no frame directories"):
        RecordedCamera(empty)

    with pytest.raises(FrameDirError, match="no such recording folder"):
        RecordedCamera(tmp_path / "absent")


def test_broken_frame_is_refused_at_start(recording: Path) -> None:
    (recording / "frame_b" / "depth.png").unlink()
    with pytest.raises(FrameDirError) as caught:
        RecordedCamera(recording)
    assert caught.value.file == recording / "frame_b" / "depth.png"


def test_frame_broken_during_playback_is_a_device_error(recording: Path) -> None:
    camera = RecordedCamera(recording)
    camera.read()
    (recording / "frame_b" / "camera.json").write_text("{")
    with pytest.raises(DeviceError, match=r"frame_b/camera\.json") as caught:
        camera.read()
    assert isinstance(caught.value.__cause__, FrameDirError)


def test_read_after_close_fails(recording: Path) -> None:
    camera = RecordedCamera(recording)
    camera.close()
    with pytest.raises(DeviceError, match="closed"):
        camera.read()
