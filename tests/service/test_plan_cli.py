"""`graspd plan DIR` on simulated frame directories, as a user runs it: the documented JSON,
judged by the frame's truth; a typed failure with exit 1; unreadable input with exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.frame_dir import read_frame_dir
from service.eval.truth import object_sdf
from tests.service.cli_helpers import run


def snapshot(graspd_bin: Path, out: Path, *args: str) -> Path:
    done = run(graspd_bin, "sim", "snapshot", "--renderer", "tiny", "--out", str(out), *args)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def cylinder_frame(graspd_bin: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return snapshot(graspd_bin, tmp_path_factory.mktemp("plan") / "cyl", "--camera", "front")


def test_plan_prints_the_documented_json(graspd_bin: Path, cylinder_frame: Path) -> None:
    out = run(graspd_bin, "plan", str(cylinder_frame), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["ok"] is True and data["failure"] is None
    assert set(data["actuated_rad"]) == set(ACTUATED_JOINTS)
    assert np.allclose(data["hand_T_grasp"], np.eye(4))  # the wrist is fixed by default
    assert set(data["fingers"]) == set(FINGERS)
    assert data["timings_ms"]["total"] > 0.0
    obj = read_frame_dir(cylinder_frame).truth["objects"][0]
    for name, finger in data["fingers"].items():
        assert len(finger["tip_hand"]) == 3
        if finger["touching"]:
            # The cylinder's contacts lie on its true surface (hand frame of the frame).
            d = float(object_sdf(np.asarray(finger["contact_hand"]), obj)[0])
            assert abs(d) <= 0.003, (name, d)
            assert isinstance(finger["score"], float)


def test_a_planned_wrist_moves_the_hand_to_an_offset_object(
    graspd_bin: Path, tmp_path: Path
) -> None:
    frame = snapshot(
        graspd_bin, tmp_path / "far", "--camera", "fixed", "--offset", "0.07", "-0.04", "0"
    )
    fixed = run(graspd_bin, "plan", str(frame), "--json")
    assert fixed.returncode == 1
    failure = json.loads(fixed.stdout)["failure"]
    assert failure["code"] == "out_of_reach" and len(failure["offset_m"]) == 3
    planned = run(graspd_bin, "plan", str(frame), "--wrist", "planned", "--json")
    assert planned.returncode == 0, planned.stderr
    data = json.loads(planned.stdout)
    T = np.asarray(data["hand_T_grasp"])
    assert np.allclose(T[:3, 3], failure["offset_m"], atol=0.002)
    # Planned contacts are reported in the frame the object was perceived in.
    obj = read_frame_dir(frame).truth["objects"][0]
    for finger in data["fingers"].values():
        if finger["touching"]:
            assert abs(float(object_sdf(np.asarray(finger["contact_hand"]), obj)[0])) <= 0.003


def test_no_object_is_exit_one_and_a_bad_directory_exit_two(
    graspd_bin: Path, tmp_path: Path
) -> None:
    empty = snapshot(graspd_bin, tmp_path / "empty", "--offset", "0", "-0.6", "0")
    out = run(graspd_bin, "plan", str(empty), "--json")
    assert out.returncode == 1
    assert json.loads(out.stdout)["failure"]["code"] == "no_object_model"
    bad = run(graspd_bin, "plan", str(tmp_path / "missing"))
    assert bad.returncode == 2 and "graspd plan" in bad.stderr
