"""The person's approach from above (`service.eval.approach`, `graspd trial --approach above`):
the hand held palm down over the object, just clear of it, judged by the simulator's own
pose of the hand and object and its closest points; and refused where a camera on the hand
would go under the table or too near it."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from config import load_settings
from service.eval import trial_cli
from service.eval.trial import TrialSpec, build_trial_world
from sim.transforms import HANDSHAKE_LEFT, HANDSHAKE_RIGHT, palm_down

SETTINGS = load_settings(env={})
RIGHT = load_settings(env={"GRASPD_HAND_SIDE": "right"})
SHORT_MESH = "random_urdfs/882/882.obj@0.00876"  # 57 mm tall as it stands


@pytest.mark.parametrize("side, R", [("left", HANDSHAKE_LEFT), ("right", HANDSHAKE_RIGHT)])
def test_palm_down_turns_the_palm_to_the_table_about_the_fingers(side: str, R) -> None:
    down = palm_down(R, side)
    assert np.allclose(down @ down.T, np.eye(3)) and np.linalg.det(down) == pytest.approx(1.0)
    assert np.allclose(down[:, 0], [0.0, 0.0, -1.0])  # the palm normal (hand x) faces down
    assert np.allclose(down[:, 2], R[:, 2])  # the fingers point where they did (world +x)
    # The thumb (hand -y for the left hand, +y for the right) no longer points up.
    thumb = -down[:, 1] if side == "left" else down[:, 1]
    assert abs(thumb[2]) < 1e-12


def _gap(world, body: int) -> tuple[float, int]:
    """The hand's closest approach to a body by pybullet, and the hand link that makes it."""
    points = pb.getClosestPoints(world.hand, body, 0.5, physicsClientId=world.client)
    nearest = min(points, key=lambda p: p[8])
    return float(nearest[8]), int(nearest[3])


@pytest.mark.parametrize("settings", [SETTINGS, RIGHT], ids=["left", "right"])
def test_the_hand_is_held_palm_down_just_over_the_object(settings) -> None:
    spec = TrialSpec("cylinder", "top", seed=3, offset_range_m=0.01, approach="above")
    world, placed, _ = build_trial_world(settings, spec, "tiny")
    with world:
        pose = world.wrist_pose()
        obj = world.object_pose(placed[0])
        # By the simulator: the palm faces the table, and the hand's nominal grasp centre is
        # over the cylinder's axis.
        assert pose[:3, 0] @ np.array([0.0, 0.0, -1.0]) > 0.999
        centre = pose @ np.append(settings.workspace.nominal_grasp_centre_m, 1.0)
        assert np.linalg.norm(centre[:2] - obj[:2, 3]) < 1e-3
        # Its closest approach to the cylinder is the configured clearance, and that is the
        # palm's (the open thumb hangs down beside the cylinder, farther off).
        gap, link = _gap(world, placed[0].body)
        assert gap == pytest.approx(settings.eval.above_clearance_m, abs=5e-4)
        assert link == -1
        assert _gap(world, world.table)[0] > settings.eval.guided_table_clearance_m


def test_clutter_keeps_clear_of_the_hand_held_above() -> None:
    """Four catalogue objects around the target: the layout is drawn again until none stands
    within `eval.clearance_m` of the hand where it is held (it once went into them)."""
    for seed in range(3):
        spec = TrialSpec("cylinder", "top", seed=seed, offset_range_m=0.01, clutter=4)
        world, placed, _ = build_trial_world(SETTINGS, replace(spec, approach="above"), "tiny")
        with world:
            assert len(placed) == 5
            assert _gap(world, placed[0].body)[0] == pytest.approx(
                SETTINGS.eval.above_clearance_m, abs=5e-4
            )
            for other in placed[1:]:
                assert _gap(world, other.body)[0] >= SETTINGS.eval.clearance_m - 1e-4


@pytest.mark.parametrize(
    "camera, words",
    [("front", "mm under the table top"), ("wrist", "mm over the table top")],
)
def test_a_camera_that_would_meet_the_table_is_refused(camera: str, words: str) -> None:
    """Over a 57 mm mesh the front camera (24 cm along the palm normal) would be under the
    table; the wrist-adjacent one (7 cm along it) within the 10 mm clearance."""
    spec = TrialSpec(SHORT_MESH, camera, approach="above")
    with pytest.raises(ValueError, match="approach above") as err:
        build_trial_world(SETTINGS, spec, "tiny")
    assert words in str(err.value) and "use another camera" in str(err.value)


def test_the_trial_command_says_why_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    trial_cli.add_parser(sub, lambda p: None, trial_cli.run)
    args = parser.parse_args(
        ["trial", "--object", SHORT_MESH, "--camera", "front", "--approach", "above"]
    )
    assert trial_cli.run(args, SETTINGS) == 2
    err = capsys.readouterr().err
    assert "front camera" in err and "under the table" in err


def test_an_unknown_approach_is_refused() -> None:
    with pytest.raises(ValueError, match="approach must be one of side, above"):
        TrialSpec("cylinder", approach="below")
