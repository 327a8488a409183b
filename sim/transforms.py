"""Small pose helpers between pybullet's (position, quaternion xyzw) and 4x4 matrices."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def matrix(position: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    T[:3, 3] = position
    return T


def pos_quat(T: np.ndarray) -> tuple[list[float], list[float]]:
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


def invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float]) -> np.ndarray:
    """frame_T_cam of a camera at `eye` looking at `target`, OpenCV axes (x right, y down,
    z forward), with `up` the direction that appears upward in the image."""
    eye_, target_, up_ = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target_ - eye_
    z /= np.linalg.norm(z)
    down = -(up_ - (up_ @ z) * z)
    n = np.linalg.norm(down)
    if n < 1e-9:
        raise ValueError("camera up vector is parallel to its viewing direction")
    y = down / n
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye_
    return T


# The handshake pose of the left hand: fingers (+z_hand) along world +x, thumb side (-y_hand)
# up (world +z), so the palm (+x_hand) faces world -y. Columns: hand axes in world axes.
HANDSHAKE_LEFT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# The right hand's thumb is on its +y side: thumb up means +y_hand = world +z, palm faces +y.
HANDSHAKE_RIGHT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def palm_down(world_R_hand_side: np.ndarray, side: str) -> np.ndarray:
    """The handshake pose's rotation turned 90 deg about the forearm (world x, the fingers'
    direction) so that the palm faces down: the left hand's palm faces -y in the handshake
    pose, the right's +y."""
    a = math.pi / 2 if side == "left" else -math.pi / 2
    c, s = math.cos(a), math.sin(a)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return rx @ np.asarray(world_R_hand_side, dtype=float)
