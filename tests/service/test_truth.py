"""The ground-truth judge: signed distances of catalogue shapes on hand-computed points, and
the hand's penetration of an object placed through its own palm."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import urdf_path
from planning.hand_model import HandModel
from service.eval.truth import box_surface, hand_penetration, object_sdf


def placed(kind: str, centre=(0.0, 0.0, 0.0), R=None, **shape) -> dict:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = (np.eye(3) if R is None else R), centre
    return {"hand_T_obj": T.tolist(), "shape": {"kind": kind, **shape}}


def test_cylinder_distances_by_hand() -> None:
    cyl = placed("cylinder", (0.1, 0.0, 0.0), radius=0.02, height=0.1)
    pts = np.array(
        [
            [0.1, 0.0, 0.0],  # centre: -radius (the side is nearer than the caps)
            [0.13, 0.0, 0.0],  # 1 cm outside the side
            [0.1, 0.0, 0.07],  # 2 cm above the cap
            [0.13, 0.0, 0.07],  # beyond the rim: sqrt(1 + 4) cm
            [0.1, 0.0, 0.045],  # inside near the cap: -5 mm
        ]
    )
    assert object_sdf(pts, cyl) == pytest.approx([-0.02, 0.01, 0.02, np.hypot(0.01, 0.02), -0.005])


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 2 * np.pi), st.floats(-0.03, 0.03), st.floats(0.0, 0.05))
def test_a_rotated_box_is_zero_on_its_faces(yaw: float, along: float, out: float) -> None:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    box = placed("box", (0.05, -0.02, 0.1), R, size=[0.04, 0.08, 0.06])
    # A point pushed `out` from the centre of the +x face, slid `along` its y.
    local = np.array([0.02 + out, along, 0.0])
    p = R @ local + np.array([0.05, -0.02, 0.1])
    assert object_sdf(p, box)[0] == pytest.approx(out, abs=1e-12)


def test_box_surface_points_lie_on_the_faces() -> None:
    half = np.array([0.01, 0.02, 0.03])
    pts = box_surface(half)
    box = placed("box", size=list(2 * half))
    assert np.allclose(object_sdf(pts, box), 0.0, atol=1e-12)


def test_penetration_of_the_hand() -> None:
    model = HandModel.from_urdf(urdf_path("left"))
    q = model.neutral()
    far = placed("sphere", (0.3, 0.0, 0.0), radius=0.01)
    assert hand_penetration(model, q, np.eye(4), far) == 0.0
    # A sphere of radius 1 cm centred on the palm's front face (x = 15 mm) is 1 cm deep in it.
    palm = placed("sphere", (0.015, 0.0, 0.06), radius=0.01)
    # (The face grid is 4 mm: its nearest sample may sit 2 mm off the sphere's axis.)
    assert hand_penetration(model, q, np.eye(4), palm) == pytest.approx(-0.01, abs=1.5e-3)
    # Moving the hand base 5 cm back along x takes it out again.
    back = np.eye(4)
    back[0, 3] = -0.05
    assert hand_penetration(model, q, back, palm) == 0.0
