"""The simulated hand, camera and wrist: the drivers' interfaces over a lock-step `SimWorld`.

The caller steps the world; these only read and command it, as the real drivers read and
command hardware. (The real-time simulator process serves the same devices over zenoh.)"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.interfaces import Camera, Hand, Wrist
from drivers.types import HandState, RGBDFrame
from sim.cameras import render, with_depth_noise
from sim.world import SimWorld


class SimHand(Hand):
    def __init__(self, world: SimWorld) -> None:
        self._world = world

    def command(self, positions_rad: np.ndarray) -> None:
        self._world.command_hand(positions_rad)

    def state(self) -> HandState:
        return self._world.hand_state()

    def set_force_limits(self, force_n: Sequence[float]) -> None:
        self._world.set_force_limits(force_n)


class SimCamera(Camera):
    """One placement's camera; with `noise`, the configured depth noise, seeded per camera."""

    def __init__(self, world: SimWorld, mount: str, noise: bool = False, seed: int = 0) -> None:
        if mount not in world.settings.camera.mounts:
            raise ValueError(f"unknown camera placement {mount!r}")
        self._world = world
        self._mount = mount
        self._rng = np.random.default_rng(seed) if noise else None

    def read(self) -> RGBDFrame:
        frame = render(self._world, self._mount).frame
        if self._rng is None:
            return frame
        return with_depth_noise(frame, self._world.settings, self._rng)


class SimWrist(Wrist):
    def __init__(self, world: SimWorld) -> None:
        self._world = world

    @property
    def commandable(self) -> bool:
        return True

    def pose(self) -> np.ndarray:
        return self._world.wrist_pose()

    def command_pose(self, world_T_hand: np.ndarray) -> None:
        self._world.command_wrist(world_T_hand)
