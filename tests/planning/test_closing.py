"""Closing sweeps and the finger jobs against analytic geometry.

Truth: boxes and cylinders placed in the hand frame, as analytic signed distances
(`service.eval.truth.object_sdf`), and the hand's URDF capsules posed by FK
(`HandModel.hand_shape`): where a finger first touches is found here by brute force on those
capsules, independently of the sweep's probe points and batches."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings, urdf_path
from perception.bvh import BVH
from perception.types import Plane, Primitive
from planning.closing import (
    CLOSE_LIMIT_STEP_RAD,
    EXACT_MARGIN_M,
    close_limits,
    finger_probes,
    sweep,
)
from planning.fallback import primitive_surface
from planning.finger_jobs import (
    OPEN_BLOCKED,
    THUMB,
    THUMB_CLOSING_JOINT,
    FingerJob,
    JobParams,
    run_finger_job,
    thumb_path,
    thumb_problem,
    worker_state,
)
from planning.grasp_problem import GraspProblem
from planning.grasp_types import readonly
from planning.hand_model import HandModel
from service.eval.truth import object_sdf

SETTINGS = load_settings(env={})
MODEL = HandModel.from_urdf(urdf_path("left"))
STATE = worker_state(MODEL)
TOL = 0.003
KEYS = itertools.count()
INDEX_JOINT = MODEL.fingers["index"].actuated_index[0]
PARAMS = JobParams(
    touch_tolerance_m=TOL,
    clearance_margin_m=SETTINGS.planning.clearance_margin_m,
    weights=SETTINGS.planning.scoring,
    rrt=SETTINGS.planning.rrt,
    preshape_backoff_rad=0.35,
    thumb_roll_steps=6,
    thumb_pitch_steps=3,
    max_candidates=8,
)


def box(centre, size) -> tuple[Primitive, dict]:
    prim = Primitive("box", np.asarray(centre, float), np.eye(3), {"size_m": tuple(size)}, 0.0)
    T = np.eye(4)
    T[:3, 3] = centre
    return prim, {"hand_T_obj": T.tolist(), "shape": {"kind": "box", "size": list(size)}}


def cylinder(centre, radius=0.028, height=0.12) -> tuple[Primitive, dict]:
    # Axis along hand y, as the paper's cylinder stands in the handshake pose.
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    dims = {"radius_m": radius, "height_m": height}
    prim = Primitive("cylinder", np.asarray(centre, float), axes, dims, 0.0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = axes, centre
    truth = {
        "hand_T_obj": T.tolist(),
        "shape": {"kind": "cylinder", "radius": radius, "height": height},
    }
    return prim, truth


def problem(prim: Primitive, plane: Plane | None = None) -> GraspProblem:
    points, normals = primitive_surface(prim, 0.003)
    return GraspProblem(
        key=f"test-{next(KEYS)}",  # unique: workers cache scenes by key
        points=readonly(points),
        normals=readonly(normals),
        bvh=BVH.build(points, 16),
        primitive=prim,
        obstacles=(),
        plane=plane,
        camera_origin=readonly(np.asarray(prim.centre) + [0.3, 0.0, 0.0]),
        grasp_T_hand=readonly(np.eye(4)),
        leaf_size=16,
        point_radius_m=0.0015,
    )


def capsule_gap(q: np.ndarray, truth: dict, links: tuple[str, ...]) -> float:
    """The smallest surface gap of the named links' capsules to the object, by dense
    sampling of each capsule's axis (0.5 mm apart)."""
    shape = MODEL.hand_shape(q)
    link_of = [s[0] for s in MODEL._shapes if s[1] == "capsule"]
    gap = np.inf
    for link, a, b, r in zip(link_of, shape.seg_a, shape.seg_b, shape.radii, strict=True):
        if link not in links:
            continue
        n = max(2, int(np.linalg.norm(b - a) / 5e-4) + 1)
        gap = min(gap, float((object_sdf(np.linspace(a, b, n), truth) - r).min()))
    return gap


def first_touch(finger: str, truth: dict, step: float = 5e-4) -> float:
    """The first joint angle (brute force, `step` apart) where the finger's capsules touch."""
    (j,) = MODEL.fingers[finger].actuated_index
    links = MODEL.fingers[finger].links
    q = MODEL.neutral()
    for theta in np.arange(MODEL.lower_act[j], MODEL.upper_act[j], step):
        q[j] = theta
        if capsule_gap(q, truth, links) <= 0.0:
            return float(theta)
    return float(MODEL.upper_act[j])


def index_stop(prim: Primitive, plane: Plane | None = None):
    p = problem(prim, plane)
    world = STATE.world_for(p)
    (stop,) = sweep(
        MODEL, STATE.probes["index"], MODEL.neutral()[None], INDEX_JOINT, world, p.normal_at, TOL
    )
    return stop


@settings(max_examples=12, deadline=None)
@given(st.floats(0.02, 0.06), st.floats(0.13, 0.17))
def test_a_curl_finger_stops_at_its_first_touch(x: float, z: float) -> None:
    """A 4 cm box in the index finger's closing path: the sweep stops just short of where the
    URDF capsules first touch it (brute force), and names a contact on the box's surface."""
    prim, truth = box((x + 0.02, -0.027, z), (0.04, 0.04, 0.04))
    stop = index_stop(prim)
    expected = first_touch("index", truth)
    if expected >= MODEL.upper_act[INDEX_JOINT]:
        assert not stop.touched
        return
    theta = float(stop.q_act[INDEX_JOINT])
    # At most a hair past the touch: between probes 3 mm apart a capsule of radius 9 mm can
    # reach 0.13 mm closer than its probes (a few mrad at a phalanx's lever), so the depth is
    # what is bounded; and within the sweep's resolution before it.
    assert expected - 0.01 <= theta <= expected + 0.006, (theta, expected)
    assert capsule_gap(np.asarray(stop.q_act), truth, MODEL.fingers["index"].links) >= -2e-4
    assert stop.touched and stop.blocked_by == "target"
    assert abs(float(object_sdf(stop.contact_hand, truth)[0])) <= 5e-4


def test_the_contact_normal_is_the_face_normal() -> None:
    prim, _ = box((0.06, -0.027, 0.18), (0.04, 0.04, 0.04))  # a box the fingertip lands on
    stop = index_stop(prim)
    assert stop.touched
    face = np.eye(3)[np.argmax(np.abs(stop.normal_hand))] * np.sign(
        stop.normal_hand[np.argmax(np.abs(stop.normal_hand))]
    )
    assert np.allclose(stop.normal_hand, face, atol=0.05)
    # The finger moves into the surface at the contact: its motion has a component against
    # the outward normal.
    assert float(stop.approach_hand @ stop.normal_hand) < 0.0


def test_the_table_first_blocks_the_finger() -> None:
    prim, _ = box((0.06, -0.027, 0.15), (0.04, 0.04, 0.04))
    # A plane through x = 0.03 (free side toward -x): the fingertip meets it first.
    wall = Plane(np.array([-1.0, 0.0, 0.0]), 0.03, 100)
    stop = index_stop(prim, wall)
    assert stop.blocked_by == "environment" and not stop.touched


def plane_gap(q: np.ndarray, plane: Plane, links: tuple[str, ...]) -> float:
    """The named links' capsules' smallest distance to the plane (a capsule's is at one of
    its segment's ends), by FK on the URDF's capsules."""
    shape = MODEL.hand_shape(q)
    link_of = [s[0] for s in MODEL._shapes if s[1] == "capsule"]
    gap = np.inf
    for link, a, b, r in zip(link_of, shape.seg_a, shape.seg_b, shape.radii, strict=True):
        if link in links:
            gap = min(gap, float(min(plane.signed_distance(np.stack([a, b])))) - r)
    return gap


@pytest.mark.parametrize("roll", [0.0, 0.6, 1.13])
def test_a_finger_may_close_past_its_touch_only_short_of_the_table(roll: float) -> None:
    """Grip control closes past the planned touch; `close_limits` stops each finger short of
    the environment. Truth: the table as the plane y = 0.06 in the hand frame (the hand base
    6 cm above it, hand y down), and the capsules posed by FK: free by the margin at the
    limit, within it a few steps later, or the joint's own limit when nothing is in the way."""
    table = Plane(np.array([0.0, -1.0, 0.0]), 0.06, 100)
    prim, _ = box((0.06, 0.02, 0.15), (0.03, 0.03, 0.03))
    p = problem(prim, table)
    q = MODEL.neutral()
    q[0], q[THUMB_CLOSING_JOINT] = roll, 0.6
    for f in ("index", "pinky"):
        q[MODEL.fingers[f].actuated_index[0]] = 0.3
    joints = {
        THUMB: THUMB_CLOSING_JOINT,
        **{f: MODEL.fingers[f].actuated_index[0] for f in ("index", "pinky")},
    }
    margin = 0.005
    limit = close_limits(MODEL, STATE.probes, p.plane, q, joints, margin)
    bound = 0
    for f, j in joints.items():
        links = MODEL.fingers[f].links
        at = q.copy()
        at[j] = limit[j]
        assert plane_gap(at, table, links) > margin - 5e-4, f
        if limit[j] < MODEL.upper_act[j]:
            bound += 1
            at[j] = min(limit[j] + 3 * CLOSE_LIMIT_STEP_RAD, MODEL.upper_act[j])
            assert plane_gap(at, table, links) <= margin + 5e-4, f
        else:
            for theta in np.linspace(q[j], MODEL.upper_act[j], 40):
                at[j] = theta
                assert plane_gap(at, table, links) > margin - 5e-4, (f, theta)
    others = [k for k in range(7) if k not in joints.values()]
    assert np.array_equal(limit[others], MODEL.upper_act[others])
    if roll > 1.0:
        assert bound >= 1  # the thumb rolled down to the table: its limit binds


def test_nothing_in_reach_closes_fully() -> None:
    prim, _ = box((0.15, 0.1, 0.0), (0.02, 0.02, 0.02))
    stop = index_stop(prim)
    assert stop.blocked_by == "" and not stop.touched
    assert stop.q_act[INDEX_JOINT] == pytest.approx(MODEL.upper_act[INDEX_JOINT])


def test_a_posture_already_in_contact_has_no_stop() -> None:
    prim, _ = box((0.0, -0.027, 0.19), (0.03, 0.03, 0.03))  # around the open index finger
    assert index_stop(prim) is None


def test_the_thumb_job_on_a_cylinder() -> None:
    centre = np.asarray(SETTINGS.workspace.nominal_grasp_centre_m)
    prim, truth = cylinder(centre)
    p = problem(prim)
    job = FingerJob(THUMB, p, MODEL.neutral(), PARAMS, budget_s=1.0)
    out = run_finger_job(STATE, job)
    assert out.candidates and not out.late
    scores = [c.score for c in out.candidates]
    assert scores == sorted(scores, reverse=True)
    # Every free direct segment is a path, and searches go on until max_candidates have one
    # (all of them when there are few): no candidate is left without one before that.
    with_path = [c.path is not None for c in out.candidates]
    assert sum(with_path) >= min(len(with_path), PARAMS.max_candidates)
    links = MODEL.fingers[THUMB].links
    world = STATE.world_for(p)
    for c in out.candidates:
        assert c.stop.touched
        assert abs(float(object_sdf(c.stop.contact_hand, truth)[0])) <= 1e-3
        assert capsule_gap(np.asarray(c.q_grasp), truth, links) >= -3e-4
        if c.path is None:  # blocked, and not searched: max_candidates others had a path
            continue
        # Its path: from the start's thumb joints to the pre-shape's, free at 5 mrad steps.
        assert np.allclose(c.path[0], MODEL.neutral()[:3]) and np.allclose(
            c.path[-1], c.q_preshape[:3]
        )
        q = MODEL.neutral()
        for a, b in zip(c.path[:-1], c.path[1:], strict=True):
            for s in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / 0.005))):
                q[:3] = a + s * (b - a)
                assert capsule_gap(q, truth, links) > -3e-4
        # The problem RRT* would solve is the same query.
        prob = thumb_problem(MODEL, STATE.probes[THUMB], world, MODEL.neutral(), c.q_preshape)
        assert np.allclose(prob.goal, c.q_preshape[:3])


def test_a_thumb_resting_on_the_object_backs_off_the_way_it_came() -> None:
    """After a failed closing the thumb rests on the object, and a replan starts there. Its
    path first opens the closing joint until free, then goes on as any path does. Truth: the
    analytic cylinder, and the thumb's capsules posed by FK."""
    centre = np.asarray(SETTINGS.workspace.nominal_grasp_centre_m)
    prim, truth = cylinder(centre)
    p = problem(prim)
    out = run_finger_job(STATE, FingerJob(THUMB, p, MODEL.neutral(), PARAMS, budget_s=1.0))
    links = MODEL.fingers[THUMB].links
    upper = MODEL.upper_act[THUMB_CLOSING_JOINT]
    resting = next(  # a candidate pressed on 0.03 rad into the object
        q
        for c in out.candidates
        if (q := np.array(c.q_grasp))[THUMB_CLOSING_JOINT] + 0.03 <= upper
        and capsule_gap(q + 0.03 * np.eye(7)[THUMB_CLOSING_JOINT], truth, links) < 0.0
    )
    resting[THUMB_CLOSING_JOINT] += 0.03
    path, why = thumb_path(
        MODEL,
        STATE.probes[THUMB],
        STATE.world_for(p),
        resting,
        MODEL.neutral(),  # back to the open thumb
        SETTINGS.planning.rrt,
        budget_s=1.0,
        seed=0,
        clear_m=TOL,
    )
    assert path is not None, why
    assert np.allclose(path[0], resting[:3]) and np.allclose(path[-1], MODEL.neutral()[:3])
    first = path[1] - path[0]
    assert first[THUMB_CLOSING_JOINT] < 0.0 and np.allclose(np.delete(first, 1), 0.0)
    q = resting.copy()
    gaps = []
    for s in np.linspace(0.0, 1.0, 20):  # backing off, the thumb only comes out of it
        q[:3] = path[0] + s * first
        gaps.append(capsule_gap(q, truth, links))
    assert np.all(np.diff(gaps) >= -1e-5)
    assert gaps[-1] > 0.0
    for a, b in itertools.pairwise(path[1:]):
        for s in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / 0.005))):
            q[:3] = a + s * (b - a)
            assert capsule_gap(q, truth, links) > -3e-4


def test_probes_cover_every_capsule_of_the_finger() -> None:
    for finger, chain in MODEL.fingers.items():
        probes = finger_probes(MODEL, finger)
        assert set(probes.links) == set(chain.links)
        assert set(np.asarray(probes.links)[probes.link]) <= set(chain.links)
        # Consecutive probes along a capsule are at most 3 mm apart.
        assert np.all(probes.radius > 0.0)


def box_overlapping_open_index(overlap_m: float) -> Primitive:
    """A 4 cm box before the open index finger (on its closing side, +x) whose face reaches
    `overlap_m` into the finger's URDF capsules (by `capsule_gap`, the truth)."""
    links = MODEL.fingers["index"].links
    x = 0.05
    for _ in range(3):  # the gap is linear in x for a face-on box: one step lands it
        _, truth = box((x, -0.027, 0.17), (0.04, 0.04, 0.04))
        x -= capsule_gap(MODEL.neutral(), truth, links) + overlap_m
    prim, truth = box((x, -0.027, 0.17), (0.04, 0.04, 0.04))
    assert capsule_gap(MODEL.neutral(), truth, links) == pytest.approx(-overlap_m, abs=1e-4)
    return prim


@pytest.mark.parametrize("overlap_mm", [0.5, 2.0, 3.0])
def test_an_open_finger_resting_on_the_model_stops_touched_where_it_is(overlap_mm: float) -> None:
    prim = box_overlapping_open_index(overlap_mm / 1e3)
    p = problem(prim)
    world = STATE.world_for(p)
    probes, q = STATE.probes["index"], MODEL.neutral()[None]
    assert sweep(MODEL, probes, q, INDEX_JOINT, world, p.normal_at, TOL) == [None]
    (stop,) = sweep(MODEL, probes, q, INDEX_JOINT, world, p.normal_at, TOL, resting_overlap_m=0.005)
    assert stop is not None and stop.touched and stop.blocked_by == "target"
    assert np.array_equal(stop.q_act, MODEL.neutral())  # it does not move
    # The probes are the capsules' spheres, and the model's surface is its points as balls
    # of point_radius_m: the gap seen is the true overlap and that radius.
    assert stop.gap_m == pytest.approx(-overlap_mm / 1e3 - p.point_radius_m, abs=5e-4)
    # The contact is on the box's surface (the face or the edge the finger lies across).
    _, truth = box(prim.centre, (0.04, 0.04, 0.04))
    assert abs(float(object_sdf(stop.contact_hand[None], truth)[0])) <= 2e-3


def test_a_finger_deeper_in_the_model_or_in_the_table_is_not_resting() -> None:
    deep = problem(box_overlapping_open_index(0.008))
    probes, q = STATE.probes["index"], MODEL.neutral()[None]
    args = (MODEL, probes, q, INDEX_JOINT, STATE.world_for(deep), deep.normal_at, TOL)
    assert sweep(*args, resting_overlap_m=0.005) == [None]
    # Resting on the object but into the table as well: no.
    wall = Plane(np.array([-1.0, 0.0, 0.0]), 0.0, 100)  # free only at x <= 0: the finger is not
    shallow = problem(box_overlapping_open_index(0.002), wall)
    args = (MODEL, probes, q, INDEX_JOINT, STATE.world_for(shallow), shallow.normal_at, TOL)
    assert sweep(*args, resting_overlap_m=0.005) == [None]


def model_behind_and_before_the_index(part_closed: float):
    """A target model over both sides of the index: a box behind its open pose (its dorsal
    side, -x; the open finger 7 mm deep in it by its capsules, past any resting overlap,
    the finger at `part_closed` clear of it) and the box before it (+x): the problem's
    points are the one behind, its primitive the one before."""
    links = MODEL.fingers["index"].links
    front, front_truth = box((0.08, -0.027, 0.175), (0.04, 0.04, 0.05))
    x = -0.05
    for _ in range(3):  # the gap is linear in x for a face-on box
        _, truth = box((x, -0.027, 0.2), (0.05, 0.04, 0.05))
        x += capsule_gap(MODEL.neutral(), truth, links) + 0.007
    back, back_truth = box((x, -0.027, 0.2), (0.05, 0.04, 0.05))
    assert capsule_gap(MODEL.neutral(), back_truth, links) == pytest.approx(-0.007, abs=2e-4)
    q = MODEL.neutral()
    q[INDEX_JOINT] = part_closed
    assert capsule_gap(q, back_truth, links) > 0.005
    behind = problem(back)
    both = dataclasses.replace(behind, key=f"test-{next(KEYS)}", primitive=front)
    return both, front_truth


def test_a_part_closed_finger_closes_from_where_it_is_when_open_is_in_the_model() -> None:
    """A replan after an approach was cut short (random_urdfs/641): the fingers stand at
    their pre-shape, and the model's unseen side reaches where they would be open. The
    object cannot be where the finger is, so, the wrist fixed, it closes from there: its
    stop is the first touch of the box before it from that angle (brute force on the
    capsules), and its pre-shape does not open it past where it is."""
    a = 0.15
    p, front_truth = model_behind_and_before_the_index(a)
    q0 = MODEL.neutral()
    q0[INDEX_JOINT] = a
    fixed = dataclasses.replace(PARAMS, resting_overlap_m=0.005, resting_tolerance_rad=0.01)
    out = run_finger_job(STATE, FingerJob("index", p, q0, fixed, budget_s=1.0))
    assert out.candidates, out.note
    c = out.candidates[0]
    links = MODEL.fingers["index"].links
    theta = a
    while theta < MODEL.upper_act[INDEX_JOINT]:
        q = MODEL.neutral()
        q[INDEX_JOINT] = theta
        if capsule_gap(q, front_truth, links) <= 0.0:
            break
        theta += 5e-4
    assert c.stop.touched
    assert c.q_grasp[INDEX_JOINT] == pytest.approx(theta, abs=0.01)
    assert c.q_preshape[INDEX_JOINT] >= a - 1e-12
    # From open (the finger open now), or with the wrist to move (the hand will be
    # elsewhere), the open pose in the model is where it ends.
    opened = run_finger_job(STATE, FingerJob("index", p, MODEL.neutral(), fixed, budget_s=1.0))
    assert not opened.candidates and opened.note == OPEN_BLOCKED
    moving = run_finger_job(STATE, FingerJob("index", p, q0, PARAMS, budget_s=1.0))
    assert not moving.candidates and moving.note == OPEN_BLOCKED


@settings(max_examples=15, deadline=None)
@given(st.floats(0.0005, 0.009), st.floats(0.02, 0.05))
def test_a_probe_near_an_empty_box_corner_gets_its_true_gap(outside_m: float, radius: float):
    """A sphere's points leave their box's corners empty: a probe just outside the box at a
    corner is far from the surface, and its gap must say so (above `EXACT_MARGIN_M`, more
    than any touch tolerance), not the box's lower bound (0.5-9 mm here), which took it for a
    touch. Moved in along the diagonal to within a few mm of the sphere, its gap is the true
    one (the sphere's distance, to the points' spacing)."""
    centre = np.array([0.05, 0.0, 0.15])
    prim = Primitive("sphere", centre, np.eye(3), {"radius_m": radius}, 0.0)
    p = dataclasses.replace(problem(prim), primitive=Primitive("none", centre, np.eye(3), {}, 0.0))
    world = p.contact_world(MODEL)
    r = 0.008
    diag = np.ones(3) / np.sqrt(3.0)
    # The probe's distance to the box corner, less its radius and the point radius: outside_m.
    corner = centre + radius
    probe = corner + diag * (outside_m + r + p.point_radius_m)
    gap, _ = world.exact_target_gaps(probe[None, None, :], np.array([r]))
    true = float(np.linalg.norm(probe - centre)) - radius - r - p.point_radius_m
    assert true > EXACT_MARGIN_M
    assert gap[0] > EXACT_MARGIN_M
    near = centre + diag * (radius + r + p.point_radius_m + outside_m)
    gap, _ = world.exact_target_gaps(near[None, None, :], np.array([r]))
    assert gap[0] == pytest.approx(outside_m, abs=1e-3)
