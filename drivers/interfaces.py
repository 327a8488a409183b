"""The three devices graspd drives. The CAN hand, the simulated hand, the recorded-frame
camera and the RealSense camera each implement one of these and nothing more; the service never
asks which one it has."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from drivers.types import HandState, RGBDFrame


class DeviceError(RuntimeError):
    """A device failed (bus error, lost connection, dead simulator): the grip must hold."""


class Hand(ABC):
    @abstractmethod
    def command(self, positions_rad: np.ndarray) -> None:
        """Set targets for the 7 actuated joints (ACTUATED_JOINTS order), radians."""

    @abstractmethod
    def state(self) -> HandState:
        """The latest state read from the hand."""

    @abstractmethod
    def set_force_limits(self, force_n: Sequence[float]) -> None:
        """Limit the grip force of each finger (FINGERS order), newtons at the fingertip."""

    def close(self) -> None:  # noqa: B027 - optional for devices that hold nothing
        """Release the device (bus, connection); the hand itself keeps its last targets."""


class Camera(ABC):
    @abstractmethod
    def read(self) -> RGBDFrame:
        """The next frame; raises DeviceError when the camera is gone."""

    def close(self) -> None:  # noqa: B027
        """Release the device."""


class Wrist(ABC):
    """Where the hand is: on a worn prosthesis the user's arm (read-only, an estimate or none);
    in simulation and on arms, a carrier that can be commanded."""

    @property
    @abstractmethod
    def commandable(self) -> bool: ...

    @abstractmethod
    def pose(self) -> np.ndarray | None:
        """world_T_hand (4x4), or None where nothing estimates it."""

    def command_pose(self, world_T_hand: np.ndarray) -> None:
        """Move the hand toward a pose (at the carrier's bounded speed)."""
        raise DeviceError("this wrist cannot be commanded (the user holds the arm)")
