"""`graspd sim snapshot|view` as a user runs them; their files read back through the drivers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from drivers.frame_dir import read_frame_dir
from drivers.recorded_camera import RecordedCamera
from tests.service.cli_helpers import run


def test_snapshot_writes_a_frame_directory_and_prints_only_its_path(
    graspd_bin: Path, tmp_path: Path
) -> None:
    out_dir = tmp_path / "shot"
    out = run(
        graspd_bin,
        "sim",
        "snapshot",
        "--object",
        "block",
        "--camera",
        "top",
        "--out",
        str(out_dir),
        "--seed",
        "3",
        "--noise",
        "realsense",
        "--offset",
        "0.01",
        "0",
        "0",
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(out_dir)  # pybullet's chatter goes to stderr
    record = read_frame_dir(out_dir)
    truth = record.truth
    assert truth["objects"][0]["name"] == "block" and truth["noise"] == "realsense"
    assert truth["camera"] == "top" and record.frame.meta["renderer"] in ("egl", "tiny")
    assert np.count_nonzero(record.mask == truth["objects"][0]["label"]) > 500
    # The camera.json written is the OpenCV pinhole of a 640x480 frame.
    cam = json.loads((out_dir / "camera.json").read_text())
    assert (cam["width"], cam["height"], cam["depth_scale"]) == (640, 480, 0.001)
    # The recorded-frame camera plays it back as the perception worker would see it.
    frame = RecordedCamera(out_dir).read()
    assert np.array_equal(frame.depth_m, record.frame.depth_m)


def test_snapshot_offset_moves_the_target_relative_to_the_hand(
    graspd_bin: Path, tmp_path: Path
) -> None:
    centres = {}
    for name, offset in (("a", ("0", "0", "0")), ("b", ("0.02", "-0.01", "0.015"))):
        out = run(
            graspd_bin,
            "sim",
            "snapshot",
            "--renderer",
            "tiny",
            "--camera",
            "fixed",
            "--out",
            str(tmp_path / name),
            "--offset",
            *offset,
        )
        assert out.returncode == 0, out.stderr
        truth = read_frame_dir(tmp_path / name).truth
        world_T_hand = np.asarray(truth["world_T_hand"])
        centre_hand = np.append(truth["objects"][0]["centre_hand"], 1.0)
        centres[name] = (world_T_hand @ centre_hand)[:3] - world_T_hand[:3, 3]
    # In world axes relative to the hand base, the target moved by exactly the offset.
    assert np.allclose(centres["b"] - centres["a"], [0.02, -0.01, 0.015], atol=1e-3)


def test_view_saves_a_picture(graspd_bin: Path, tmp_path: Path) -> None:
    png = tmp_path / "scene.png"
    out = run(
        graspd_bin,
        "sim",
        "view",
        "--object",
        "cylinder",
        "--object",
        "cube",
        "--camera",
        "front",
        "--out",
        str(png),
    )
    assert out.returncode == 0, out.stderr
    with Image.open(png) as img:
        assert img.width >= 800 and img.height >= 600
        pixels = np.asarray(img.convert("RGB"))
    assert pixels.std() > 20  # a real picture, not a blank canvas


def test_unknown_object_is_a_clear_error(graspd_bin: Path, tmp_path: Path) -> None:
    out = run(graspd_bin, "sim", "snapshot", "--object", "teapot", "--out", str(tmp_path / "x"))
    assert out.returncode == 2
    assert "unknown object 'teapot'" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "x").exists()
