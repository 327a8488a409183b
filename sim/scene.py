"""Building a scene for a snapshot, a trial or a test: the world, the objects and their
placement relative to the hand, settled on the table."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from config import GraspdSettings
from sim.objects import resolve
from sim.world import SceneObject, SimWorld

# Clutter: further objects stand this far (m) from the target, evenly spaced round it from a
# seeded angle. The ring is turned in CLUTTER_TURNS steps until none of them stands within the
# request's hand clearance of the hand (a person sets things down beside the hand, not in it).
CLUTTER_SPACING_M = 0.11
CLUTTER_TURNS = 24


@dataclass(frozen=True)
class SceneRequest:
    """What to build. `offset_m` is the target's displacement from the nominal grasp centre,
    world axes: x and y move it on the table; z, which an object standing on a table cannot
    take, moves the hand down by the same amount instead, so that the target sits exactly at
    `offset_m` relative to where the hand would expect it."""

    objects: Sequence[str] = ("cylinder",)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    mass_kg: float | None = None
    seed: int = 0
    hand_clearance_m: float = 0.0  # clutter stands at least this far from the hand, if it can


def build_scene(
    settings: GraspdSettings, request: SceneRequest, renderer: str | None = None
) -> tuple[SimWorld, list[SceneObject]]:
    """A world with the target (first object) placed and the others around it, left to come
    to rest (`SimWorld.settle_to_rest`, which records how long that took)."""
    if not request.objects:
        raise ValueError("a scene needs at least one object")
    offset = np.asarray(request.offset_m, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"offset must be three finite numbers, got {request.offset_m!r}")
    clearance = request.hand_clearance_m
    if not (isinstance(clearance, int | float) and np.isfinite(clearance) and clearance >= 0.0):
        raise ValueError(
            f"hand_clearance_m must be a finite number >= 0 (metres), got {clearance!r}"
        )
    rng = np.random.default_rng(request.seed)
    specs = [
        resolve(name, request.mass_kg if i == 0 else None) for i, name in enumerate(request.objects)
    ]
    world = SimWorld(settings, renderer)
    try:
        if offset[2] != 0.0:
            moved = world.world_T_hand_nominal.copy()
            moved[2, 3] -= offset[2]
            world.place_hand(moved)
        placed = [world.add_object(specs[0], offset[:2], request.yaw_rad)]
        angles = rng.uniform(0, 2 * np.pi) + np.arange(len(specs) - 1) * (
            2 * np.pi / max(1, len(specs) - 1)
        )
        clutter = [
            world.add_object(spec, _ring_xy(offset, angle), float(rng.uniform(-np.pi, np.pi)))
            for spec, angle in zip(specs[1:], angles, strict=True)
        ]
        _turn_clear_of_hand(world, clutter, offset, angles, request.hand_clearance_m)
        placed += clutter
        world.settle_to_rest([p.body for p in placed])
    except BaseException:
        world.close()
        raise
    return world, placed


def _ring_xy(offset: np.ndarray, angle: float) -> np.ndarray:
    return offset[:2] + CLUTTER_SPACING_M * np.array([np.cos(angle), np.sin(angle)])


def _turn_clear_of_hand(
    world: SimWorld,
    clutter: list[SceneObject],
    offset: np.ndarray,
    angles: np.ndarray,
    clearance_m: float,
) -> None:
    """Turn the clutter ring about the target until every clutter object stands more than
    `clearance_m` from the hand (pybullet's closest points; 0: not overlapping it), keeping
    their spacing. Left at the seeded angles when no turn clears them: the caller sees it."""
    import pybullet as pb

    if not clutter:
        return
    poses = [world.object_pose(o) for o in clutter]
    step = 2 * np.pi / CLUTTER_TURNS
    for turn in range(CLUTTER_TURNS):
        for obj, pose, angle in zip(clutter, poses, angles, strict=True):
            moved = pose.copy()
            moved[:2, 3] += _ring_xy(offset, angle + turn * step) - _ring_xy(offset, angle)
            world.place_object(obj, moved)
        if not any(
            pb.getClosestPoints(world.hand, o.body, clearance_m, physicsClientId=world.client)
            for o in clutter
        ):
            return
    for obj, pose in zip(clutter, poses, strict=True):
        world.place_object(obj, pose)
