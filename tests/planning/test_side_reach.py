"""Which fingers reach below an object's top (`planning.side_reach`), against pybullet's own
collision geometry of the hand over the simulator's table, and the planner's answer for an
object too short for the side grasp, against the mesh's true top."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import open3d as o3d
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings
from perception.types import Plane
from planning.grasp_types import NoFeasibleGrasp
from planning.hand_model import HandModel
from planning.side_reach import (
    CURL_FINGERS,
    SWEEP_SAMPLES,
    finger_floors_m,
    fingers_below_top,
    object_top_m,
    sweep_floors_m,
)
from sim.transforms import palm_down
from sim.world import SimWorld
from tests.planning.test_planner import make_planner, perceive_shot

SETTINGS = load_settings(env={})
MODEL = HandModel.from_urdf(SETTINGS.hand.urdf, SETTINGS.hand.side)


@pytest.fixture(scope="module")
def world():
    w = SimWorld(SETTINGS, renderer="tiny")
    try:
        yield w
    finally:
        w.close()


def _table_in_hand(world_T_hand: np.ndarray, table_z: float = 0.0) -> Plane:
    """The table top (world z = table_z, normal up) in the hand frame."""
    R, t = world_T_hand[:3, :3], world_T_hand[:3, 3]
    n = R.T @ np.array([0.0, 0.0, 1.0])
    return Plane(n, float(t[2] - table_z), 0)


def _pybullet_floor(world: SimWorld, finger: str) -> float:
    """The finger's lowest point above the table by pybullet's closest points of its links'
    collision shapes (the URDF's cylinders and spheres) to the table's box."""
    c = world._c
    best = np.inf
    for link in MODEL.fingers[finger].links:
        idx = world._link_index[link]
        for p in pb.getClosestPoints(world.hand, world.table, 0.5, linkIndexA=idx, **c):
            best = min(best, p[8])
    return float(best)


def _pose_hand(world: SimWorld, q_act: np.ndarray) -> None:
    by_name = dict(zip(MODEL.joint_names, MODEL.full_q(q_act), strict=True))
    for name, j in world._joint_index.items():
        pb.resetJointState(world.hand, j, by_name[name], **world._c)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
def test_finger_floors_agree_with_pybullets_geometry(world: SimWorld, u: list[float]) -> None:
    q = MODEL.lower_act + np.asarray(u) * (MODEL.upper_act - MODEL.lower_act)
    _pose_hand(world, q)
    floors = finger_floors_m(MODEL, q, _table_in_hand(world.world_T_hand_nominal))
    for finger in CURL_FINGERS:
        # The same URDF shapes; pybullet's collision margin leaves up to a millimetre.
        expected = _pybullet_floor(world, finger)
        assert floors[finger] == pytest.approx(expected, abs=1.5e-3), finger


def test_the_handshake_hands_fingers_stand_index_highest(world: SimWorld) -> None:
    q = MODEL.neutral()
    _pose_hand(world, q)
    floors = finger_floors_m(MODEL, q, _table_in_hand(world.world_T_hand_nominal))
    assert [floors[f] for f in CURL_FINGERS] == sorted(
        (floors[f] for f in CURL_FINGERS), reverse=True
    )
    # They curl across the table: closing keeps each at the height it stands at.
    sweep = sweep_floors_m(MODEL, q, _table_in_hand(world.world_T_hand_nominal))
    for finger in CURL_FINGERS:
        assert sweep[finger] == pytest.approx(floors[finger], abs=1e-3), finger
    # An object whose top stands between the middle's and the ring's lowest points faces the
    # ring and the pinky only, a rim's depth below its top or more.
    top = 0.5 * (floors["middle"] + floors["ring"]) + 0.006
    assert fingers_below_top(floors, top, 0.006) == ("ring", "pinky")
    points = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    plane = Plane(np.array([1.0, 0.0, 0.0]), 0.02, 0)
    assert object_top_m(points, plane) == pytest.approx(0.12)


def test_a_mesh_shorter_than_the_hand_is_answered_too_low_for_the_side() -> None:
    """random_urdfs/882 (as the extended set scales it) at the nominal layout: no plan, and
    the answer says why moving the hand will not help. The statement is checked against the
    truth: the mesh's own top by the simulator's pose stands below the middle finger and
    above the ring's lowest point."""
    obj_spec = "random_urdfs/882/882.obj@0.00876"
    scene, truth = perceive_shot(SETTINGS, objects=(obj_spec,))
    planner = make_planner(SETTINGS, roomy=True)
    q0 = planner.model.neutral()
    result = planner.plan(scene, q0)
    assert isinstance(result, NoFeasibleGrasp), result
    assert "too low for this hand's grasp from the side" in result.reason, result.reason
    assert "only ring and pinky reach below its top" in result.reason, result.reason

    obj = truth["objects"][0]
    mesh = o3d.io.read_triangle_mesh(obj["shape"]["path"])
    mesh.scale(0.00876, center=np.zeros(3))
    mesh.transform(np.asarray(truth["world_T_hand"]) @ np.asarray(obj["hand_T_obj"]))
    true_top = float(np.asarray(mesh.vertices)[:, 2].max()) - truth["table_top_z_world"]
    table = _table_in_hand(np.asarray(truth["world_T_hand"]), truth["table_top_z_world"])
    floors = finger_floors_m(MODEL, q0, table)
    assert floors["ring"] < true_top - 0.006 < floors["middle"], (true_top, floors)
    # The perceived top the answer quotes is the true one within the depth noise and voxels.
    quoted = float(re.search(r"\(its top (\d+) mm above", result.reason).group(1)) / 1e3
    assert quoted == pytest.approx(true_top, abs=0.01)


def test_a_tall_object_or_a_planned_wrist_keeps_the_ordinary_advice(world: SimWorld) -> None:
    planner = make_planner(SETTINGS)
    q0 = planner.model.neutral()
    scene, _ = perceive_shot(SETTINGS, objects=("cylinder",))
    plane = _table_in_hand(world.world_T_hand_nominal)
    assert planner._too_low_for_the_side(scene.target, plane, q0, "fixed") is None
    short, _ = perceive_shot(SETTINGS, objects=("random_urdfs/882/882.obj@0.00876",))
    assert planner._too_low_for_the_side(short.target, plane, q0, "fixed") is not None
    # A planned wrist chooses the hand's height itself: no claim about "this height".
    assert planner._too_low_for_the_side(short.target, plane, q0, "planned") is None
    assert planner._too_low_for_the_side(short.target, None, q0, "fixed") is None


def _box_points(world_T_hand: np.ndarray, centre_xy: np.ndarray, height: float) -> np.ndarray:
    """A 40 mm square box `height` tall standing on the table (world z = 0) at `centre_xy`,
    as points on its surface in the hand frame."""
    g = np.linspace(-0.02, 0.02, 9)
    z = np.linspace(0.0, height, 12)
    pts = [(x, y, h) for x in g for y in g for h in (0.0, height)]
    pts += [(x, s, h) for x in g for s in (-0.02, 0.02) for h in z]
    pts += [(s, y, h) for y in g for s in (-0.02, 0.02) for h in z]
    world = np.array(pts) + np.array([centre_xy[0], centre_xy[1], 0.0])
    hand_T_world = np.linalg.inv(world_T_hand)
    return world @ hand_T_world[:3, :3].T + hand_T_world[:3, 3]


def test_a_hand_turned_palm_down_reaches_lower_as_it_closes(world: SimWorld) -> None:
    """Palm down, the fingers' heights as they stand say nothing of their reach: closing,
    they come down. Against pybullet's geometry along the same closing; and the planner's
    too-low answer, given for a 55 mm box in front of the handshake pose, is not given for
    the same box under the palm-down hand."""
    q0 = MODEL.neutral()
    pose = np.eye(4)
    pose[:3, :3] = palm_down(world.world_T_hand_nominal[:3, :3], SETTINGS.hand.side)
    pose[:3, 3] = [0.0, 0.0, 0.2]
    world.place_hand(pose)
    try:
        plane = _table_in_hand(pose)
        here = finger_floors_m(MODEL, q0, plane)
        sweep = sweep_floors_m(MODEL, q0, plane)
        for finger in CURL_FINGERS:
            (j,) = MODEL.fingers[finger].actuated_index
            expected = np.inf
            for value in np.linspace(q0[j], MODEL.upper_act[j], SWEEP_SAMPLES):
                q = q0.copy()
                q[j] = value
                _pose_hand(world, q)
                expected = min(expected, _pybullet_floor(world, finger))
            assert sweep[finger] == pytest.approx(expected, abs=1.5e-3), finger
            assert sweep[finger] < here[finger] - 0.05, finger
    finally:
        _pose_hand(world, q0)
        world.place_hand(world.world_T_hand_nominal)

    planner = make_planner(SETTINGS)
    nominal = world.world_T_hand_nominal
    centre = (nominal @ np.append(SETTINGS.workspace.nominal_grasp_centre_m, 1.0))[:2]
    box = SimpleNamespace(points_hand=_box_points(nominal, centre, 0.055))
    low = planner._too_low_for_the_side(box, _table_in_hand(nominal), q0, "fixed")
    assert low is not None and "only ring and pinky reach" in low
    # The same box under the palm-down hand, its open fingers 35 mm over the box's top.
    gc = np.asarray(SETTINGS.workspace.nominal_grasp_centre_m)
    pose[:3, 3] = np.append(centre, 0.0) - pose[:3, :3] @ gc
    pose[2, 3] += 0.09 - min(finger_floors_m(MODEL, q0, _table_in_hand(pose)).values())
    above = SimpleNamespace(points_hand=_box_points(pose, centre, 0.055))
    assert planner._too_low_for_the_side(above, _table_in_hand(pose), q0, "fixed") is None
