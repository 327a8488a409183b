"""Building a scene for a snapshot, a trial or a test: the world, the objects and their
placement relative to the hand, settled on the table."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from config import GraspdSettings
from sim.objects import resolve
from sim.world import SceneObject, SimWorld

# Clutter: further objects stand this far (m) from the target, at seeded angles.
CLUTTER_SPACING_M = 0.11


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
        for spec, angle in zip(specs[1:], angles, strict=True):
            xy = offset[:2] + CLUTTER_SPACING_M * np.array([np.cos(angle), np.sin(angle)])
            placed.append(world.add_object(spec, xy, float(rng.uniform(-np.pi, np.pi))))
        world.settle_to_rest([p.body for p in placed])
    except BaseException:
        world.close()
        raise
    return world, placed
