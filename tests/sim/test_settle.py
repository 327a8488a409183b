"""A scene's objects are at rest when it is handed over (`SimWorld.settle_to_rest`).

Truth is the simulator's own: an object at rest does not move when the world runs on with
nothing touching it. random_urdfs/641 stood on end rocks on its uneven base for 2-4.5 s; after
the fixed 0.3 s that used to be all the settling, it went on to move 3-5 mm and 4-10 deg.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from config import GraspdSettings
from sim.objects import resolve
from sim.scene import SceneRequest, build_scene
from sim.world import SimWorld

ROCKING_BAR = "random_urdfs/641/641.urdf^+y"


def _moved_over(world: SimWorld, seconds: float) -> tuple[float, float]:
    """How far (mm, deg) the scene's target moves while the world runs on for `seconds`."""
    obj = world.objects[0]
    before = world.object_pose(obj)
    world.step(round(seconds / world.dt))
    after = world.object_pose(obj)
    turn = np.clip((np.trace(before[:3, :3].T @ after[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return (
        float(np.linalg.norm(after[:3, 3] - before[:3, 3]) * 1e3),
        float(np.degrees(np.arccos(turn))),
    )


@pytest.mark.parametrize("seed", [0, 3])
def test_a_rocking_bar_is_at_rest_when_the_scene_is_handed_over(
    settings: GraspdSettings, seed: int
) -> None:
    world, _ = build_scene(
        settings, SceneRequest(objects=(ROCKING_BAR,), yaw_rad=0.7 * seed, seed=seed), "tiny"
    )
    try:
        assert world.settled is not None and world.settled.at_rest
        # It rocked past the old fixed 0.3 s: the settling waited for it.
        assert world.settled.seconds > settings.sim.settle.min_s + 0.5
        mm, deg = _moved_over(world, 1.0)
        assert mm < 0.3 and deg < 0.3, (mm, deg)
    finally:
        world.close()


def test_a_primitive_is_handed_over_after_the_minimum_and_the_hold(
    settings: GraspdSettings,
) -> None:
    world, _ = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
    try:
        s = settings.sim.settle
        assert world.settled is not None and world.settled.at_rest
        assert world.settled.seconds == pytest.approx(max(s.min_s, s.rest_hold_s), abs=0.05)
        assert not world.settled.hand_touched
    finally:
        world.close()


def test_settling_gives_up_at_its_bound_and_says_so(settings: GraspdSettings) -> None:
    short = replace(
        settings, sim=replace(settings.sim, settle=replace(settings.sim.settle, max_s=0.5))
    )
    world, _ = build_scene(short, SceneRequest(objects=(ROCKING_BAR,)), "tiny")
    try:
        assert world.settled is not None
        assert not world.settled.at_rest
        assert world.settled.seconds == pytest.approx(0.5, abs=2 * world.dt)
        # Not at rest indeed: it moves on.
        mm, deg = _moved_over(world, 1.0)
        assert mm > 0.5 or deg > 0.5, (mm, deg)
    finally:
        world.close()


def test_an_object_that_falls_off_the_table_ends_the_wait_not_at_rest(
    settings: GraspdSettings,
) -> None:
    """A sphere set down past the table's edge falls: the settling stops once it is under the
    table top (by pybullet's bounding box), long before `max_s`, and says it is not at rest."""
    import pybullet as pb

    world = SimWorld(settings, "tiny")
    try:
        half = settings.sim.table_size_m[0] / 2
        ball = world.add_object(resolve("sphere"), (0.15 + half + 0.1, 0.0), 0.0)
        settled = world.settle_to_rest([ball.body])
        assert not settled.at_rest
        assert settled.seconds < settings.sim.settle.max_s / 4
        top = pb.getAABB(world.table, physicsClientId=world.client)[1][2]
        assert pb.getAABB(ball.body, physicsClientId=world.client)[1][2] < top
    finally:
        world.close()


def test_an_object_set_down_into_the_hand_is_recorded_as_having_touched_it(
    settings: GraspdSettings,
) -> None:
    """A sphere set down 5 cm toward the palm from the nominal grasp centre overlaps the
    fingers: pybullet pushes the two apart (the truth here: a sphere set down on the level
    table, touching nothing, stays where it was set; this one is pushed more than 5 cm away)."""
    offset = np.array([0.0, 0.05, 0.0])
    world, placed = build_scene(
        settings, SceneRequest(objects=("sphere",), offset_m=tuple(offset)), "tiny"
    )
    try:
        assert world.settled is not None and world.settled.hand_touched
        nominal = world.world_T_hand_nominal
        gc = np.asarray(settings.workspace.nominal_grasp_centre_m)
        set_down = (nominal[:3, :3] @ gc + nominal[:3, 3] + offset)[:2]
        moved = np.linalg.norm(world.object_pose(placed[0])[:2, 3] - set_down)
        assert moved > 0.05, moved
    finally:
        world.close()
