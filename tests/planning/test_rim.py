"""The top-edge rule (`planning.rim`) against closed-form geometry.

Truth: on a sphere of radius R, the highest surface point within r of the vertical line
through a surface point at horizontal distance rho from the sphere's axis lies at height
sqrt(R^2 - max(rho - r, 0)^2) above the centre; on a box, a point of a vertical face d below
the top has the top face (height d above it) within any r > 0 of its vertical line."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from perception.types import Plane, Primitive
from planning.fallback import primitive_surface
from planning.finger_jobs import FingerJob, JobParams, run_finger_job
from planning.grasp_problem import GraspProblem
from planning.planner import thumb_edge_held
from planning.rim import below_rim, depth_below_top
from tests.planning.test_closing import MODEL, PARAMS, STATE, problem

UP = np.array([0.0, 0.0, 1.0])


def sphere_points(radius: float, n: int = 40000) -> np.ndarray:
    """A Fibonacci sphere: n nearly evenly spread surface points (spacing ~ R sqrt(4 pi / n))."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (1.0 + math.sqrt(5.0)) * k
    s = np.sqrt(1.0 - z * z)
    return radius * np.c_[s * np.cos(phi), s * np.sin(phi), z]


def local_top_truth(radius: float, polar: float, r: float) -> float:
    rho = radius * math.sin(polar)
    return math.sqrt(radius**2 - max(rho - r, 0.0) ** 2) - radius * math.cos(polar)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.02, 0.05),
    st.floats(0.0, math.radians(150.0)),
    st.floats(0.003, 0.012),
    st.floats(0.0, 2.0 * math.pi),
)
def test_depth_below_the_top_of_a_sphere(radius: float, polar: float, r: float, az: float):
    pts = sphere_points(radius)
    c = radius * np.array(
        [math.sin(polar) * math.cos(az), math.sin(polar) * math.sin(az), math.cos(polar)]
    )
    got = float(depth_below_top(pts, UP, c[None], r)[0])
    spacing = radius * math.sqrt(4.0 * math.pi / len(pts))
    # A sampled sphere's highest point near the line is up to one spacing's sag short of the
    # true one (the sag of a chord that long, plus the slope over it).
    slope = max(0.0, radius * math.sin(polar) - r) / radius
    assert abs(got - local_top_truth(radius, polar, r)) <= spacing * (slope + 0.1) + 1e-4


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 0.05), st.floats(0.004, 0.02), st.sampled_from([0, 1, 2, 3]))
def test_depth_below_the_top_of_a_box_face(d: float, r: float, face: int) -> None:
    size = (0.05, 0.06, 0.1)
    prim = Primitive("box", np.zeros(3), np.eye(3), {"size_m": size}, 0.0)
    pts, _ = primitive_surface(prim, 0.002)
    half = np.array(size) / 2.0
    normal = [np.eye(3)[0], -np.eye(3)[0], np.eye(3)[1], -np.eye(3)[1]][face]
    c = normal * half
    c[2] = half[2] - d
    got = float(depth_below_top(pts, UP, c[None], r)[0])
    assert abs(got - d) <= 0.002  # the surface samples' spacing


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_the_depth_does_not_depend_on_the_frame(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = sphere_points(0.03, 5000) + rng.normal(0.0, 0.001, (5000, 3))
    contacts = pts[rng.choice(len(pts), 20)]
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.uniform(-1.0, 1.0, 3)
    here = depth_below_top(pts, UP, contacts, 0.008)
    there = depth_below_top(pts @ R.T + t, R @ UP, contacts @ R.T + t, 0.008)
    np.testing.assert_allclose(there, here, atol=1e-9)


def test_no_point_near_the_line_tells_nothing() -> None:
    pts = sphere_points(0.03, 2000)
    far = np.array([[0.2, 0.0, 0.0]])
    assert depth_below_top(pts, UP, far, 0.008)[0] == math.inf
    assert below_rim(pts, UP, far, 0.006, 0.008)[0]


def test_the_rule_is_off_without_a_plane_or_a_depth() -> None:
    pts = sphere_points(0.03, 2000)
    top = np.array([[0.0, 0.0, 0.03]])
    assert not below_rim(pts, UP, top, 0.006, 0.008)[0]
    assert below_rim(pts, None, top, 0.006, 0.008)[0]
    assert below_rim(pts, UP, top, 0.0, 0.008)[0]


# --- a finger job on a sphere near its top ----------------------------------------------

HAND_UP = np.array([0.0, -1.0, 0.0])  # the handshake pose: the thumb side is up


def params(rim_depth_m: float) -> JobParams:
    return dataclasses.replace(PARAMS, rim_depth_m=rim_depth_m, rim_radius_m=0.008)


def sphere_problem(centre: np.ndarray, radius: float) -> GraspProblem:
    prim = Primitive("sphere", centre, np.eye(3), {"radius_m": radius}, 0.0)
    # The table under the sphere: n . p + d = 0 with n up (toward the free side).
    plane = Plane(HAND_UP, float(-(HAND_UP @ (centre - radius * HAND_UP))), 1000)
    return problem(prim, plane)


RADIUS, DEPTH = 0.03, 0.006


def middle_on_sphere(lower_m: float) -> tuple[float | None, bool, str]:
    """The middle finger closing on a sphere set lower_m lower than one it just grazes: the
    closed-form depth of its touch below the local top (None: it misses), whether the job
    keeps it with the rule on, and the job's note."""
    radius, depth = RADIUS, DEPTH
    centre = np.array([0.05, -0.008 + radius - 0.004 + lower_m, 0.16])
    p = sphere_problem(centre, radius)
    job = FingerJob("middle", p, MODEL.neutral(), params(0.0), budget_s=1.0)
    off = run_finger_job(STATE, job)
    if not off.candidates:
        return None, False, off.note
    c = off.candidates[0].stop.contact_hand - centre
    # The touch's angle from the top, about the centre.
    polar = math.acos(float(np.clip((c @ HAND_UP) / np.linalg.norm(c), -1.0, 1.0)))
    truth = local_top_truth(radius, polar, 0.008)
    on = run_finger_job(STATE, FingerJob("middle", p, MODEL.neutral(), params(depth), 1.0))
    return truth, bool(on.candidates), on.note


@settings(max_examples=10, deadline=None)
@given(st.floats(-0.01, 0.02))
def test_a_curl_finger_on_a_sphere_top_is_no_candidate(lower_m: float) -> None:
    """The touch is a candidate exactly when it lies rim_depth below the sphere's local top
    (closed form), up to the surface samples' spacing either side of the threshold."""
    truth, kept, note = middle_on_sphere(lower_m)
    if truth is None:
        return  # the finger misses this sphere: nothing for the rule to judge
    if truth >= DEPTH + 0.002:
        assert kept, f"{truth * 1e3:.1f} mm below the top, rejected"
    elif truth <= DEPTH - 0.002:
        assert not kept, f"{truth * 1e3:.1f} mm below the top, kept"
        assert note == "it lands on the object's top edge"


def test_the_rule_keeps_a_side_touch_and_drops_a_top_one() -> None:
    side, kept_side, _ = middle_on_sphere(-0.01)
    top, kept_top, _ = middle_on_sphere(0.008)
    assert side is not None and side >= DEPTH + 0.001 and kept_side
    assert top is not None and top <= DEPTH - 0.002 and not kept_top


# --- the thumb on a top edge against too few fingers ----------------------------------------


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.05), st.integers(0, 4), st.sampled_from([0, 1, 2, 3]))
def test_a_thumb_on_the_top_edge_needs_enough_fingers(d: float, curl: int, face: int) -> None:
    """A box standing on its support, the thumb's contact on a vertical face d below the
    top (closed form): held when d is at least rim_depth_m or enough curl fingers touch;
    within a sample spacing (2 mm) of the threshold either answer is right."""
    size = (0.05, 0.06, 0.05)
    prim = Primitive("box", np.zeros(3), np.eye(3), {"size_m": size}, 0.0)
    plane = Plane(UP, size[2] / 2.0, 1000)  # n . p + d = 0 at the box's foot
    p = problem(prim, plane)
    half = np.array(size) / 2.0
    c = [np.eye(3)[0], -np.eye(3)[0], np.eye(3)[1], -np.eye(3)[1]][face] * half
    c[2] = half[2] - d
    depth, fingers = 0.006, 3
    held = thumb_edge_held(p, c, curl, depth, 0.008, fingers)
    if curl >= fingers:
        assert held
    elif abs(d - depth) > 0.002:
        assert held == (d > depth)
    # Off without a support plane, or with the depth 0.
    assert thumb_edge_held(dataclasses.replace(p, plane=None), c, curl, depth, 0.008, fingers)
    assert thumb_edge_held(p, c, curl, 0.0, 0.008, fingers)
