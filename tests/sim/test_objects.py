"""Standing objects on a chosen face (`^+y` specs): pybullet's own bounding box is the truth."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from config import load_settings
from sim.objects import UP_AXES, resolve
from sim.scene import SceneRequest, build_scene

BLOCK = (0.045, 0.06, 0.11)  # the catalogue block's size along its own x, y, z


@pytest.mark.parametrize("up", UP_AXES)
def test_the_up_rotation_turns_that_axis_to_the_world_z(up: str) -> None:
    R = resolve(f"block^{up}").up_rotation()
    axis = np.eye(3)["xyz".index(up[1])] * (1.0 if up[0] == "+" else -1.0)
    assert np.allclose(R @ axis, [0.0, 0.0, 1.0])
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("up, height", [("+x", BLOCK[0]), ("-y", BLOCK[1]), ("+z", BLOCK[2])])
def test_a_block_stood_on_a_face_is_as_tall_as_that_side(up: str, height: float) -> None:
    settings = load_settings(env={})
    # 5 cm farther from the palm (the left hand's palm faces -y) than the nominal grasp centre:
    # stood on -y the block is 11 cm long along the palm's normal, and at the centre its near
    # end is set down into the fingers, which jam it tilted.
    request = SceneRequest(objects=(f"block^{up}",), offset_m=(0.0, -0.05, 0.0))
    world, placed = build_scene(settings, request, "tiny")
    with world:
        assert world.settled is not None and not world.settled.hand_touched
        lo, hi = pb.getAABB(placed[0].body, -1, physicsClientId=world.client)
    assert hi[2] - lo[2] == pytest.approx(height, abs=0.002)
    assert lo[2] == pytest.approx(0.0, abs=0.002)  # standing on the table


def test_a_bad_up_axis_is_refused() -> None:
    with pytest.raises(ValueError, match="up axis"):
        resolve("block^up")
