"""The `graspd` entry point, run as a user would: its console script, in a subprocess."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from config import urdf_path
from planning.hand_model import HandModel
from tests.service.cli_helpers import run


def test_help_lists_every_command(graspd_bin: Path) -> None:
    out = run(graspd_bin, "--help")
    assert out.returncode == 0
    for command in ("config", "urdf", "model", "bench", "demo"):
        assert command in out.stdout
    for command in ("config", "urdf", "model", "bench", "demo"):
        sub = run(graspd_bin, command, "--help")
        assert sub.returncode == 0 and "usage: graspd " + command in sub.stdout


def test_config_check_and_show(graspd_bin: Path, tmp_path: Path) -> None:
    ok = run(graspd_bin, "config", "check")
    assert ok.returncode == 0 and ok.stdout.startswith("ok:")
    assert "assumptions" in ok.stdout
    shown = json.loads(
        run(graspd_bin, "config", "show", "--json", "--set", "hand.side=right").stdout
    )
    assert shown["hand"]["side"] == "right" and shown["zenoh"]["listen"].startswith("tcp/127.")
    bad = tmp_path / "bad.toml"
    bad.write_text("[planning.scoring]\nalpha = -2\n")
    out = run(graspd_bin, "config", "check", "--config", str(bad))
    assert out.returncode == 2
    assert "planning.scoring.alpha: must be >= 0" in out.stderr
    assert "Traceback" not in out.stderr


def test_model_json_matches_the_model(graspd_bin: Path) -> None:
    out = run(
        graspd_bin, "model", "--q", "index_mcp_pitch=0.8", "--q", "thumb_cmc_roll=0.5", "--json"
    )
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    m = HandModel.from_urdf(urdf_path("left"))
    q = m.neutral()
    q[3], q[0] = 0.8, 0.5
    tips = m.fingertip_positions(q)
    assert np.allclose(data["fingertips_m"]["index"], tips[1], atol=1e-6)
    assert data["raw_can"]["index_mcp_pitch"] == round(255 * (1 - 0.8 / 1.3607))
    assert data["raw_can"]["middle_mcp_pitch"] == 255


@pytest.mark.parametrize(
    "arg",
    [
        "index_mcp_pitch=9",
        "index_mcp_pitch=nan",
        "elbow=0.1",
        "index_mcp_pitch=wide",
        "index_mcp_pitch",
    ],
)
def test_model_rejects_bad_angles(graspd_bin: Path, arg: str) -> None:
    out = run(graspd_bin, "model", "--q", arg)
    assert out.returncode == 2 and out.stderr and "Traceback" not in out.stderr


def test_urdf_check_and_write(graspd_bin: Path, tmp_path: Path) -> None:
    assert run(graspd_bin, "urdf", "check").returncode == 0
    out = run(graspd_bin, "urdf", "write", "--out", str(tmp_path))
    assert out.returncode == 0
    assert (tmp_path / "linkerhand_o7_left.urdf").read_text() == urdf_path("left").read_text()
    # A changed limit makes the shipped files stale.
    stale = run(graspd_bin, "urdf", "check", "--set", "actuators.max_velocity_rad_s=2.0")
    assert stale.returncode == 1 and "stale" in stale.stderr


def test_bench_model_prints_table_and_json(graspd_bin: Path) -> None:
    out = run(graspd_bin, "bench", "model", "--n", "200", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["bench"] == "model" and len(data["rows"]) == 5
    for row in data["rows"]:
        assert row["n"] == 200 and 0 < row["median_us"] <= row["p95_us"] <= row["p99_us"]
    table = run(graspd_bin, "bench", "model", "--n", "100")
    assert "median us" in table.stdout and "p99 us" in table.stdout


def test_demo_prints_the_closing_and_saves_a_picture(graspd_bin: Path, tmp_path: Path) -> None:
    out = run(graspd_bin, "demo", "--out", str(tmp_path), "--steps", "4")
    assert out.returncode == 0, out.stderr
    rows = [
        line
        for line in out.stdout.splitlines()
        if line.strip()[:1].isdigit() and line.rstrip().endswith("]")
    ]
    assert len(rows) == 4
    assert rows[0].rstrip().endswith("[255, 255, 255, 255, 255, 255, 255]")
    with Image.open(tmp_path / "hand_closing.png") as img:
        assert img.width > 400 and img.height > 300
    # The daemon part: a grasp over zenoh, planned, held through the lift by the simulator's
    # truth, released; the daemon stops cleanly.
    assert "planned in" in out.stdout and "first joint command" in out.stdout
    assert "result: HELD" in out.stdout and "exit code 0" in out.stdout
    for picture in ("camera_front.png", "grasp_timeline.png"):
        with Image.open(tmp_path / picture) as img:
            assert img.width > 400
