"""The wrist approach: the hand at a moved base in the collision scene (against scenes built
from moved geometry), the grasp pose on synthetic objects with known centres and yaws (against
the URDF's palm box and the analytic faces), and the wrist RRT* path, re-checked pose by pose
at 1 mm against a scene rebuilt from shifted points."""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from config import load_settings, urdf_path
from perception.bvh import BVH
from perception.types import AABB, Cluster, ObjectModel, Plane, Primitive
from planning.collision import CollisionScene
from planning.hand_model import HandModel
from planning.wrist import (
    WristGoal,
    grasp_pose,
    palm_front_x,
    plan_wrist_path,
    wrist_problem,
    yaw_axis,
)

SETTINGS = load_settings()
WRIST = SETTINGS.planning.wrist
RRT = SETTINGS.planning.rrt
WORKSPACE = SETTINGS.workspace
NOMINAL = np.array(WORKSPACE.nominal_grasp_centre_m)
MODEL = HandModel.from_urdf(urdf_path("left"))
OPEN = MODEL.neutral()
RADIUS_CYL = 0.028  # the simulator's catalogue cylinder (sim/objects.py)
HALF_LENGTH = 0.06
# Cylinder axis along hand y (world up in the handshake pose); column 2 is the axis.
CYL_AXES = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CHECK_STEP_M = 0.001  # the independent path check's resolution


def cylinder_points(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2016 points (96 around, 21 along hand y) with outward normals, as the thumb tests."""
    a, y = np.meshgrid(np.linspace(0, 2 * np.pi, 96, endpoint=False), np.linspace(-1, 1, 21))
    a, y = a.ravel(), y.ravel() * HALF_LENGTH
    normals = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=1)
    points = centre + RADIUS_CYL * normals + np.outer(y, [0.0, 1.0, 0.0])
    return points, normals


def box_surface(centre: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Points on a box's six faces (a 7 x 7 grid each), posed by R about its centre."""
    g = np.linspace(-1.0, 1.0, 7)
    u, v = (a.ravel() for a in np.meshgrid(g, g))
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            local = np.zeros((len(u), 3))
            local[:, axis] = sign
            others = [k for k in range(3) if k != axis]
            local[:, others[0]], local[:, others[1]] = u, v
            faces.append(local * half)
    return np.concatenate(faces) @ R.T + centre


def object_model(points: np.ndarray, primitive: Primitive) -> ObjectModel:
    """A perceived target in the hand frame (the camera frame is the hand frame here)."""
    aabb = AABB.of_points(points)
    cluster = Cluster(points, points, np.arange(len(points)), aabb, aabb, BVH.build(points, 16))
    zeros = np.zeros_like(points)
    centre = np.asarray(primitive.centre, dtype=float)
    return ObjectModel(
        cluster, zeros, zeros, 0.0, 0.0, centre, centre, np.eye(3), np.eye(3), primitive
    )


def cylinder_target(centre: np.ndarray) -> ObjectModel:
    points, _ = cylinder_points(centre)
    dims = {"radius_m": RADIUS_CYL, "height_m": 2 * HALF_LENGTH}
    return object_model(points, Primitive("cylinder", centre, CYL_AXES, dims, 0.0))


def box_target(centre: np.ndarray, yaw_deg: float, half: np.ndarray) -> ObjectModel:
    R = Rotation.from_rotvec([0.0, math.radians(yaw_deg), 0.0]).as_matrix()
    points = box_surface(centre, R, half)
    prim = Primitive("box", centre, R, {"size_m": tuple(2 * half)}, 0.0)
    return object_model(points, prim)


def table_below(centre: np.ndarray) -> Plane:
    """The table under a standing cylinder: world up is hand -y, so the table top is the
    plane y = centre_y + HALF_LENGTH, free toward -y."""
    return Plane(np.array([0.0, -1.0, 0.0]), float(centre[1] + HALF_LENGTH) + 1e-3, 100)


def shifted_plane(plane: Plane, t: np.ndarray) -> Plane:
    """The plane n . p + d = 0 expressed for points p' = p - t."""
    return Plane(plane.normal, float(plane.offset + plane.normal @ t), plane.inliers)


def shifted_primitive(prim: Primitive, t: np.ndarray) -> Primitive:
    return Primitive(prim.kind, prim.centre - t, prim.axes, prim.dims, prim.rms_m)


def translate(t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def palm_front_from_urdf_text() -> float:
    """The palm box's front x straight from the URDF text (origin x + half size x)."""
    root = ET.parse(MODEL.urdf_path).getroot()
    fronts = []
    for link in root.iter("link"):
        if link.get("name") != "hand_base_link":
            continue
        for col in link.iter("collision"):
            box = col.find("geometry/box")
            if box is not None:
                x0 = float(col.find("origin").get("xyz").split()[0])  # type: ignore[union-attr]
                fronts.append(x0 + float(box.get("size").split()[0]) / 2)  # type: ignore[union-attr]
    return max(fronts)


# --- collision at a moved base --------------------------------------------------------------


@pytest.fixture(scope="module")
def cylinder_scene_parts() -> tuple[np.ndarray, Primitive, Plane]:
    centre = NOMINAL + np.array([0.03, 0.0, 0.0])
    target = cylinder_target(centre)
    return target.points_hand, target.primitive_hand, table_below(centre)


def _pairs_and_distance(scene: CollisionScene, q: np.ndarray, base_T=None):
    report = scene.hand_collides(q, distance=True, base_T=base_T)
    return report.pairs, report.min_distance_m


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-0.06, 0.06), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
)
def test_translating_the_hand_equals_translating_the_scene_back(
    cylinder_scene_parts: tuple[np.ndarray, Primitive, Plane],
    t_list: list[float],
    fraction: list[float],
) -> None:
    points, prim, plane = cylinder_scene_parts
    t = np.array(t_list)
    q = MODEL.lower_act + np.array(fraction) * (MODEL.upper_act - MODEL.lower_act)
    moved = CollisionScene.from_parts(MODEL, points, prim, plane_hand=plane)
    shifted = CollisionScene.from_parts(
        MODEL, points - t, shifted_primitive(prim, t), plane_hand=shifted_plane(plane, t)
    )
    pairs_m, d_m = _pairs_and_distance(moved, q, translate(t))
    pairs_s, d_s = _pairs_and_distance(shifted, q)
    # The same contacts, except a link that just grazes a part, where rounding in the two
    # ways of posing may tip the yes/no: such a link must be within 0.1 mm of the scene.
    for link, _ in set(pairs_m) ^ set(pairs_s):
        graze_m = moved.link_distances(q, [link], base_T=translate(t))[link].distance_m
        graze_s = shifted.link_distances(q, [link])[link].distance_m
        assert min(graze_m, graze_s) <= 1e-4, (link, graze_m, graze_s)
    # FCL's GJK distance to its cylinder is not exact (planning.collision's docstring): the
    # same geometry posed two ways has differed by up to 1.4 mm here, and fresh-clone CI runs
    # drew 4.5 against 3.1 mm and 10.5 against 13.4 mm, so the distances only have to agree to
    # 5 mm; a base pose applied wrongly would move them by up to the 60 mm translation drawn.
    assert d_m == pytest.approx(d_s, abs=5e-3)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
    st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
)
def test_a_rigid_base_pose_equals_the_inverse_pose_applied_to_analytic_parts(
    rotvec: list[float], t_list: list[float]
) -> None:
    """Primitives and planes move exactly under a rotation (BVH leaves would not: the AABB
    of rotated points is not the rotated AABB), so the full rigid case is checked on them."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t_list
    inv = np.linalg.inv(T)
    R = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    prim = Primitive("box", np.array([0.06, 0.0, 0.14]), R, {"size_m": (0.04, 0.05, 0.03)}, 0.0)
    plane = Plane(np.array([0.0, -1.0, 0.0]), 0.05, 100)
    moved = CollisionScene.from_parts(MODEL, primitive=prim, plane_hand=plane)
    inv_prim = Primitive(
        "box", inv[:3, :3] @ prim.centre + inv[:3, 3], inv[:3, :3] @ R, prim.dims, 0.0
    )
    # n . p + d with p = T p': n' = R^T n, d' = d + n . t.
    inv_plane = Plane(T[:3, :3].T @ plane.normal, plane.offset + plane.normal @ T[:3, 3], 100)
    fixed = CollisionScene.from_parts(MODEL, primitive=inv_prim, plane_hand=inv_plane)
    pairs_m, d_m = _pairs_and_distance(moved, OPEN, T)
    pairs_f, d_f = _pairs_and_distance(fixed, OPEN)
    assert pairs_m == pairs_f
    # A capsule against a box goes through FCL's GJK, exact to micrometres (2.3 um apart in a
    # `make test` draw), not to rounding; a pose applied wrongly moves it by centimetres.
    assert d_m == pytest.approx(d_f, abs=1e-5)


def test_the_pose_cache_keys_on_q_and_base(
    cylinder_scene_parts: tuple[np.ndarray, Primitive, Plane],
) -> None:
    points, prim, plane = cylinder_scene_parts
    scene = CollisionScene.from_parts(MODEL, points, prim, plane_hand=plane)
    fresh = CollisionScene.from_parts(MODEL, points, prim, plane_hand=plane)
    into = translate(np.array([0.05, 0.0, 0.0]))  # pushes the open fingers into the cylinder
    assert not scene.hand_collides(OPEN, distance=False).collides
    assert scene.hand_collides(OPEN, distance=False, base_T=into).collides
    assert not scene.hand_collides(OPEN, distance=False).collides  # back to the identity
    assert not scene.hand_collides(OPEN, distance=False, base_T=np.eye(4)).collides
    closed = MODEL.upper_act.copy()
    for base in (into, None, into):
        got = scene.hand_collides(closed, base_T=base)
        want = fresh.hand_collides(closed, base_T=base)
        assert got.pairs == want.pairs and got.min_distance_m == want.min_distance_m
    hit = {link for link, _ in scene.hand_collides(OPEN, distance=False, base_T=into).pairs}
    clearances = scene.link_distances(OPEN, base_T=into)
    assert {link for link, c in clearances.items() if c.collides} == hit


@pytest.mark.parametrize(
    "base",
    [np.eye(3), np.diag([1.0, 1.0, 1.0, 1.0]) * 2.0, np.diag([1.0, 1.0, -1.0, 1.0])],
    ids=["not 4x4", "scaled", "reflection"],
)
def test_a_non_rigid_base_is_refused(base: np.ndarray) -> None:
    scene = CollisionScene.from_parts(MODEL)
    with pytest.raises(ValueError):
        scene.hand_collides(OPEN, base_T=base)


# --- the grasp pose -------------------------------------------------------------------------


def test_the_palm_front_comes_from_the_urdf() -> None:
    assert palm_front_x(MODEL) == pytest.approx(palm_front_from_urdf_text(), abs=1e-12)


def test_the_catalogue_cylinder_at_the_nominal_centre_needs_no_move() -> None:
    goal = grasp_pose(cylinder_target(NOMINAL), table_below(NOMINAL), MODEL, WORKSPACE, WRIST)
    # palm front 15 mm + gap 8 mm + radius 28 mm = 51 mm against the nominal 50 mm.
    expected_x = NOMINAL[0] - (palm_front_from_urdf_text() + WRIST.palm_gap_m + RADIUS_CYL)
    assert abs(expected_x) < 0.003
    assert np.allclose(goal.hand_T_grasp[:3, :3], np.eye(3), atol=1e-12)
    assert np.allclose(goal.offset_m, [expected_x, 0.0, 0.0], atol=1e-9)
    assert goal.yaw_rad == 0.0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.12, 0.12), min_size=3, max_size=3))
def test_a_moved_cylinder_moves_the_grasp_by_the_same_offset(d_list: list[float]) -> None:
    d = np.array(d_list)
    base = grasp_pose(cylinder_target(NOMINAL), None, MODEL, WORKSPACE, WRIST).offset_m
    goal = grasp_pose(cylinder_target(NOMINAL + d), None, MODEL, WORKSPACE, WRIST)
    assert np.allclose(goal.offset_m, d + base, atol=1e-9)
    assert np.allclose(goal.offset_m, d, atol=0.002)
    # The object in the grasp frame: centre on the nominal y, z; near face palm_gap ahead.
    centre_g = np.linalg.inv(goal.hand_T_grasp) @ np.append(NOMINAL + d, 1.0)
    assert centre_g[1:3] == pytest.approx(NOMINAL[1:3], abs=1e-9)
    near_face = centre_g[0] - RADIUS_CYL
    assert near_face == pytest.approx(palm_front_from_urdf_text() + WRIST.palm_gap_m, abs=1e-9)


@pytest.mark.parametrize(
    ("box_yaw_deg", "expected_deg"),
    [(20.0, 20.0), (-35.0, -35.0), (70.0, -20.0), (110.0, 20.0), (0.0, 0.0)],
)
@pytest.mark.parametrize("normal_sign", [1.0, -1.0, None], ids=["+y", "-y", "no plane"])
def test_a_yawed_box_is_faced_squarely(
    box_yaw_deg: float, expected_deg: float, normal_sign: float | None
) -> None:
    half = np.array([0.02, 0.05, 0.03])
    centre = NOMINAL + np.array([0.04, 0.01, -0.02])
    target = box_target(centre, box_yaw_deg, half)
    plane = None if normal_sign is None else Plane(np.array([0.0, normal_sign, 0.0]), 0.2, 50)
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    assert math.degrees(goal.yaw_rad) == pytest.approx(expected_deg, abs=1e-6)
    assert np.allclose(goal.yaw_axis_hand, [0.0, 1.0, 0.0])
    # The grasp frame's x is a face normal of the box, and the near face is palm_gap ahead.
    R = goal.hand_T_grasp[:3, :3]
    face_normals = target.primitive_hand.axes
    alignment = np.abs(R[:, 0] @ face_normals)
    j = int(np.argmax(alignment))
    assert alignment[j] == pytest.approx(1.0, abs=1e-9)
    centre_g = np.linalg.inv(goal.hand_T_grasp) @ np.append(centre, 1.0)
    # The nominal depth, unless the box is so deep its near face would be inside the gap.
    front = palm_front_from_urdf_text() + WRIST.palm_gap_m
    assert centre_g[0] == pytest.approx(max(NOMINAL[0], front + half[j]), abs=1e-9)
    assert centre_g[1:3] == pytest.approx(NOMINAL[1:3], abs=1e-9)


def test_a_tilted_support_normal_is_the_yaw_axis() -> None:
    n = Rotation.from_rotvec([0.15, 0.0, -0.1]).apply([0.0, -1.0, 0.0])
    plane = Plane(n, 0.2, 50)
    target = cylinder_target(NOMINAL + np.array([0.02, 0.0, 0.0]))
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    assert np.allclose(yaw_axis(plane), -n)
    assert np.allclose(goal.hand_T_grasp[:3, :3], np.eye(3))  # round: no yaw at all
    box = box_target(NOMINAL, 20.0, np.array([0.02, 0.05, 0.03]))
    yawed = grasp_pose(box, plane, MODEL, WORKSPACE, WRIST)
    R = yawed.hand_T_grasp[:3, :3]
    assert np.allclose(R @ -n, -n, atol=1e-12)  # the rotation keeps its axis
    assert abs(yawed.yaw_rad) <= math.pi / 4


def test_a_sphere_and_a_shapeless_target() -> None:
    centre = NOMINAL + np.array([0.03, -0.02, 0.01])
    pts = centre + 0.035 * Rotation.random(300, random_state=3).apply([1.0, 0.0, 0.0])
    sphere = object_model(pts, Primitive("sphere", centre, np.eye(3), {"radius_m": 0.035}, 0.0))
    goal = grasp_pose(sphere, None, MODEL, WORKSPACE, WRIST)
    front = palm_front_from_urdf_text() + WRIST.palm_gap_m
    assert goal.offset_m == pytest.approx(centre - [front + 0.035, *NOMINAL[1:]], abs=1e-9)
    none = object_model(pts, Primitive("none", centre, np.eye(3), {}, math.inf))
    half_x = float(AABB.of_points(pts).half_extents[0])
    goal = grasp_pose(none, None, MODEL, WORKSPACE, WRIST)
    assert goal.offset_m[0] == pytest.approx(centre[0] - front - half_x, abs=1e-9)


def test_the_pregrasp_stands_back_along_the_palm_normal() -> None:
    box = box_target(NOMINAL + np.array([0.05, 0.0, 0.0]), 25.0, np.array([0.02, 0.04, 0.03]))
    goal = grasp_pose(box, None, MODEL, WORKSPACE, WRIST)
    g, p = goal.hand_T_grasp, goal.hand_T_pregrasp
    assert np.allclose(p[:3, :3], g[:3, :3])
    assert np.allclose(g[:3, 3] - p[:3, 3], WRIST.approach_clearance_m * g[:3, 0], atol=1e-12)
    assert np.allclose(goal.offset_m, g[:3, 3])


# --- the wrist path ----------------------------------------------------------------------


def _scene(points: np.ndarray, prim: Primitive, plane: Plane, obstacles=()) -> CollisionScene:
    return CollisionScene.from_parts(MODEL, points, prim, obstacles, plane_hand=plane)


def _inverse_moved(T: np.ndarray, prim: Primitive, plane: Plane) -> tuple[Primitive, Plane]:
    """A primitive and a plane given in the current hand frame, expressed in the frame of a
    hand based at T (p' = T^-1 p): exact under any rigid T."""
    R, t = T[:3, :3], T[:3, 3]
    moved = Primitive(prim.kind, R.T @ (prim.centre - t), R.T @ prim.axes, prim.dims, 0.0)
    # n . p + d with p = R p' + t: n' = R^T n, d' = d + n . t.
    return moved, Plane(R.T @ plane.normal, float(plane.offset + plane.normal @ t), 100)


def _assert_path_free(
    poses: np.ndarray, target: ObjectModel, plane: Plane, obstacle: Primitive | None = None
) -> None:
    """Every pose along the path, at most 1 mm of hand-point travel apart (0.25 m bounds the
    hand's reach from its base), is free in scenes rebuilt from the geometry moved by the
    pose's inverse: an independent check of `base_T`. The analytic parts (the cylinder, the
    plane, a box obstacle) move exactly under any pose; the target's points are re-leafed
    only for yaw-free poses, where shifting them is exact too."""
    for a, b in itertools.pairwise(poses):
        ra, rb = Rotation.from_matrix(a[:3, :3]), Rotation.from_matrix(b[:3, :3])
        turn = (ra.inv() * rb).magnitude()
        travel = np.linalg.norm(b[:3, 3] - a[:3, 3]) + 0.25 * turn
        n = max(1, math.ceil(travel / CHECK_STEP_M))
        for s in np.linspace(0.0, 1.0, n + 1):
            T = np.eye(4)
            T[:3, :3] = (ra * Rotation.from_rotvec(s * (ra.inv() * rb).as_rotvec())).as_matrix()
            T[:3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
            prim, moved_plane = _inverse_moved(T, target.primitive_hand, plane)
            scenes = [CollisionScene.from_parts(MODEL, primitive=prim, plane_hand=moved_plane)]
            if obstacle is not None:
                box, _ = _inverse_moved(T, obstacle, plane)
                scenes.append(CollisionScene.from_parts(MODEL, primitive=box))
            if np.allclose(T[:3, :3], np.eye(3), atol=1e-12):
                scenes.append(CollisionScene.from_parts(MODEL, target.points_hand - T[:3, 3]))
            for scene in scenes:
                report = scene.hand_collides(OPEN, distance=False)
                assert not report.collides, (T, report.pairs)


@pytest.fixture(scope="module")
def offset_cylinder() -> tuple[ObjectModel, Plane]:
    centre = NOMINAL + np.array([0.05, 0.03, 0.0])
    return cylinder_target(centre), table_below(centre)


def test_a_path_to_an_offset_cylinder_is_free_start_to_grasp(
    offset_cylinder: tuple[ObjectModel, Plane],
) -> None:
    target, plane = offset_cylinder
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    scene = _scene(target.points_hand, target.primitive_hand, plane)
    result = plan_wrist_path(scene, OPEN, goal, plane, WRIST, RRT, budget_s=0.15)
    assert result.solved, result.reason
    assert result.time_to_first_solution_s is not None
    assert np.array_equal(result.poses[0], np.eye(4))
    assert np.allclose(result.poses[-2], goal.hand_T_pregrasp)
    assert np.allclose(result.poses[-1], goal.hand_T_grasp)
    straight = np.linalg.norm(goal.hand_T_pregrasp[:3, 3])
    assert straight - 1e-9 <= result.rrt_cost <= straight * 1.05
    _assert_path_free(result.poses, target, plane)


def test_the_problem_is_the_one_planned(offset_cylinder: tuple[ObjectModel, Plane]) -> None:
    target, plane = offset_cylinder
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    scene = _scene(target.points_hand, target.primitive_hand, plane)
    problem = wrist_problem(scene, OPEN, goal, plane, WRIST)
    assert np.array_equal(problem.start, np.zeros(4))
    assert np.allclose(problem.goal[:3], goal.hand_T_pregrasp[:3, 3])  # type: ignore[index]
    assert problem.goal[3] == 0.0  # type: ignore[index]
    assert np.allclose(problem.metric_weights, [1, 1, 1, WRIST.yaw_weight_m_per_rad**2])
    span_lo = np.minimum(0.0, goal.hand_T_pregrasp[:3, 3]) - WRIST.search_margin_m
    assert np.allclose(problem.lower[:3], span_lo)
    assert problem.lower[3] == pytest.approx(-0.3) and problem.upper[3] == pytest.approx(0.3)
    assert problem.state_valid(np.array([[0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]])).tolist() == [
        True,
        False,  # 10 cm forward puts the fingers into the cylinder
    ]
    assert problem.edge_valid is not None
    assert problem.edge_valid(np.zeros(4), problem.goal)
    assert not problem.edge_valid(np.zeros(4), np.array([0.1, 0.0, 0.0, 0.0]))


@pytest.mark.slow
def test_an_obstacle_in_the_way_is_avoided() -> None:
    """A plate in front of the palm: the straight push forward would sweep the palm through
    it, so the path must detour (sideways, by about the palm's half width)."""
    scene, goal, target, plane, plate = plate_scene()
    straight = np.linalg.norm(goal.hand_T_pregrasp[:3, 3])
    assert not wrist_problem(
        scene, OPEN, goal, plane, WRIST
    ).edge_valid(  # type: ignore[misc]
        np.zeros(4), np.append(goal.hand_T_pregrasp[:3, 3], 0.0)
    )
    result = plan_wrist_path(scene, OPEN, goal, plane, WRIST, RRT, budget_s=2.0, seed=1)
    assert result.solved, result.reason
    assert result.rrt_cost > straight + 0.02
    _assert_path_free(result.poses, target, plane, plate)


def test_a_start_in_collision_is_refused() -> None:
    centre = NOMINAL + np.array([0.05, 0.0, 0.0])
    target, plane = cylinder_target(centre), table_below(centre)
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    # A block through the palm at the current pose.
    block = np.array(
        [[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01) for z in (0.05, 0.07)]
    )
    scene = _scene(target.points_hand, target.primitive_hand, plane, [block])
    result = plan_wrist_path(scene, OPEN, goal, plane, WRIST, RRT, budget_s=0.1)
    assert not result.solved
    assert "already collides" in result.reason and "obstacle_0" in result.reason
    assert result.poses.shape == (0, 4, 4) and result.rrt_cost == math.inf


def test_a_grasp_the_pre_shape_cannot_reach_is_refused(
    offset_cylinder: tuple[ObjectModel, Plane],
) -> None:
    target, plane = offset_cylinder
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    scene = _scene(target.points_hand, target.primitive_hand, plane)
    curled = OPEN.copy()
    index = MODEL.actuated_joint_names.index("index_mcp_pitch")
    curled[index] = 0.5  # free here, but it curls into where the object will be
    assert not scene.hand_collides(curled, distance=False).collides
    result = plan_wrist_path(scene, curled, goal, plane, WRIST, RRT, budget_s=0.1)
    assert not result.solved
    assert "grasp pose" in result.reason or "approach" in result.reason


def plate_scene() -> tuple[CollisionScene, WristGoal, ObjectModel, Plane, Primitive]:
    """A plate in front of the palm, between the hand and a cylinder 10 cm ahead."""
    centre = NOMINAL + np.array([0.10, 0.0, 0.0])
    target, plane = cylinder_target(centre), table_below(centre)
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    lo, hi = np.array([0.018, 0.005, 0.05]), np.array([0.03, 0.015, 0.09])
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    plate = Primitive("box", (lo + hi) / 2, np.eye(3), {"size_m": tuple(hi - lo)}, 0.0)
    scene = _scene(target.points_hand, target.primitive_hand, plane, [corners])
    return scene, goal, target, plane, plate


def test_a_free_straight_approach_needs_no_search(
    offset_cylinder: tuple[ObjectModel, Plane],
) -> None:
    target, plane = offset_cylinder
    goal = grasp_pose(target, plane, MODEL, WORKSPACE, WRIST)
    scene = _scene(target.points_hand, target.primitive_hand, plane)
    result = plan_wrist_path(scene, OPEN, goal, plane, WRIST, RRT, budget_s=0.0)
    assert result.solved and result.reason == "direct"
    assert len(result.poses) == 3
    assert result.rrt_cost == pytest.approx(np.linalg.norm(goal.hand_T_pregrasp[:3, 3]))
    _assert_path_free(result.poses, target, plane)


def test_no_budget_for_a_blocked_approach_is_an_unsolved_plan_with_its_reason() -> None:
    scene, goal, _, plane, _ = plate_scene()
    result = plan_wrist_path(scene, OPEN, goal, plane, WRIST, RRT, budget_s=0.0)
    assert not result.solved and "more time" in result.reason
    assert result.time_to_first_solution_s is None


def test_a_goal_for_another_plane_is_refused(offset_cylinder: tuple[ObjectModel, Plane]) -> None:
    target, plane = offset_cylinder
    box = box_target(NOMINAL, 20.0, np.array([0.02, 0.05, 0.03]))
    goal = grasp_pose(box, plane, MODEL, WORKSPACE, WRIST)
    tilted = Plane(np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0), 0.1, 10)
    scene = _scene(target.points_hand, target.primitive_hand, plane)
    with pytest.raises(ValueError, match="yaw"):
        wrist_problem(scene, OPEN, goal, tilted, WRIST)
    assert isinstance(goal, WristGoal)
