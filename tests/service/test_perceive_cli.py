"""`graspd perceive DIR` on a simulated frame directory, as a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from drivers.frame_dir import read_frame_dir
from tests.service.cli_helpers import run


def test_perceive_prints_the_scene_model_and_saves_the_mask(
    graspd_bin: Path, tmp_path: Path
) -> None:
    shot = tmp_path / "shot"
    assert (
        run(
            graspd_bin,
            "sim",
            "snapshot",
            "--object",
            "block",
            "--camera",
            "fixed",
            "--out",
            str(shot),
        ).returncode
        == 0
    )
    mask_file = tmp_path / "mask.png"
    out = run(graspd_bin, "perceive", str(shot), "--save-mask", str(mask_file), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in (
        "found",
        "points",
        "aabb_cam",
        "position_cam",
        "axes_cam",
        "shape",
        "eta_empty",
        "obstacles",
        "timings_ms",
    ):
        assert key in data, key
    assert data["found"] and data["timings_ms"]["total"] > 0
    record = read_frame_dir(shot)
    truth = record.truth["objects"][0]
    with Image.open(mask_file) as img:
        assert img.mode in ("I;16", "I") and img.size == (640, 480)
        mask = np.asarray(img) > 0
    true = (record.mask == truth["label"]) & (record.frame.depth_m > 0)
    iou = np.count_nonzero(mask & true) / np.count_nonzero(mask | true)
    assert iou > 0.95
    # position_cam, mapped into the hand frame, is the true centre of the block.
    hand_T_cam = record.frame.hand_T_cam
    centre = hand_T_cam[:3, :3] @ np.asarray(data["position_cam"]) + hand_T_cam[:3, 3]
    assert np.linalg.norm(centre - truth["centre_hand"]) < 0.005


def test_perceive_reports_failures_without_a_traceback(graspd_bin: Path, tmp_path: Path) -> None:
    shot = tmp_path / "shot"
    assert (
        run(
            graspd_bin,
            "sim",
            "snapshot",
            "--object",
            "cube",
            "--camera",
            "front",
            "--offset",
            "0.6",
            "0.4",
            "0",
            "--out",
            str(shot),
        ).returncode
        == 0
    )
    out = run(graspd_bin, "perceive", str(shot), "--json")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    data = json.loads(out.stdout)
    assert data["found"] is False and data["failure"] and data["reason"]
    missing = run(graspd_bin, "perceive", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "no such directory" in missing.stderr
