"""The FCL collision model: analytic distances, the hand against boxes and planes, pybullet's
closest points for the same URDF, self-collision and swept-sphere edge checks."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import fcl
import numpy as np
import pinocchio as pin
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from config import load_settings, urdf_path
from config.urdf_read import read_collisions, read_joints
from perception.bvh import BVH
from perception.types import AABB, Cluster, ObjectModel, Plane, Primitive, SceneModel
from planning.collision import (
    PALM,
    SUPPORT_PLANE,
    TARGET,
    TARGET_PRIMITIVE,
    CollisionScene,
    plane_to_hand,
)
from planning.hand_model import HandModel

MODEL = HandModel.from_urdf(urdf_path("left"))
SHAPES = read_collisions(MODEL.urdf_path)
DISTAL = {f: c.links[-1] for f, c in MODEL.fingers.items()}
FINGER_OF = {link: f for f, c in MODEL.fingers.items() for link in c.links}
CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


def box_points(centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The 8 corners of a box: a BVH over them has one leaf, the box itself."""
    return np.asarray(centre) + CORNERS * np.asarray(half)


def point_box_distance(p: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.maximum(np.abs(np.atleast_2d(p) - centre) - half, 0.0), axis=1)


def random_q(rng: np.random.Generator) -> np.ndarray:
    return MODEL.lower_act + rng.uniform(size=7) * (MODEL.upper_act - MODEL.lower_act)


def tip(q: np.ndarray, finger: str) -> np.ndarray:
    return MODEL.frame_position(q, f"{finger}_tip").copy()


@pytest.fixture(scope="module")
def empty() -> CollisionScene:
    return CollisionScene.from_parts(MODEL)


# --- simple shapes against analytic values --------------------------------------------------


def test_sphere_box_distance_is_analytic() -> None:
    centre, half = np.array([0.05, -0.01, 0.12]), np.array([0.01, 0.02, 0.015])
    scene = CollisionScene.from_parts(MODEL, obstacles_points=[box_points(centre, half)])
    rng = np.random.default_rng(1)
    # Around the box: face, edge and corner regions all occur.
    points = centre + rng.uniform(-0.05, 0.05, size=(200, 3))
    expected = point_box_distance(points, centre, half)
    assert np.allclose(scene.point_clearance(points), expected, atol=1e-12)
    rho = 0.006
    for p, e in zip(points, expected, strict=True):
        c = scene.segment_distance(p, p, rho)
        assert c.collides == (e <= rho)
        assert c.distance_m == pytest.approx(max(e - rho, 0.0), abs=1e-7)
        if not c.collides:
            assert c.part == "obstacle_0"


def test_capsule_plane_distance_is_analytic() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        plane = Plane(n * 3.0, 0.3, 0)  # an unnormalised normal is normalised, offset with it
        scene = CollisionScene.from_parts(MODEL, plane_hand=plane)
        p0, p1 = rng.uniform(-0.2, 0.2, size=(2, 3))
        rho = rng.uniform(0.0, 0.02)
        signed = min(p0 @ n, p1 @ n) + 0.1 - rho
        c = scene.segment_distance(p0, p1, rho)
        assert c.collides == (signed <= 0)
        assert c.distance_m == pytest.approx(max(signed, 0.0), abs=1e-12)
        assert scene.segment_collides(p0, p1, rho) == c.collides


def test_primitive_covers_the_unseen_back() -> None:
    axis = Rotation.from_euler("xz", [0.3, 0.5]).as_matrix()
    centre = np.array([0.08, -0.01, 0.12])
    prim = Primitive("cylinder", centre, axis, {"radius_m": 0.03, "height_m": 0.1}, 0.0)
    # Only the front (hand-facing) half was seen.
    rng = np.random.default_rng(3)
    th = rng.uniform(np.pi / 2, 3 * np.pi / 2, 800)
    z = rng.uniform(-0.05, 0.05, 800)
    local = np.stack([0.03 * np.cos(th), 0.03 * np.sin(th), z], axis=1)
    seen = centre + local @ axis.T
    scene = CollisionScene.from_parts(MODEL, seen, prim)
    assert scene.part_names == (TARGET, TARGET_PRIMITIVE)
    back = centre + axis @ np.array([0.03, 0.0, 0.0])  # on the unseen side
    assert scene.segment_distance(back, back, 0.002).part == TARGET_PRIMITIVE
    assert scene.segment_collides(back, back, 0.002)
    no_back = CollisionScene.from_parts(MODEL, seen)
    assert not no_back.segment_collides(back, back, 0.002)
    # Point clearance to the solid cylinder, in its own frame.
    pts = centre + rng.uniform(-0.08, 0.08, size=(300, 3))
    loc = (pts - centre) @ axis
    radial = np.maximum(np.hypot(loc[:, 0], loc[:, 1]) - 0.03, 0.0)
    axial = np.maximum(np.abs(loc[:, 2]) - 0.05, 0.0)
    solid = CollisionScene.from_parts(MODEL, primitive=prim)
    assert np.allclose(solid.point_clearance(pts), np.hypot(radial, axial), atol=1e-12)


# --- the hand against boxes -----------------------------------------------------------------


def test_open_hand_in_an_empty_scene(empty: CollisionScene) -> None:
    q = MODEL.neutral()
    report = empty.hand_collides(q)
    assert not report.collides and report.pairs == ()
    assert report.min_distance_m == np.inf
    assert empty.self_collision(q) == ()
    assert all(c.distance_m == np.inf and c.part == "" for c in empty.link_distances(q).values())
    assert np.all(empty.point_clearance(np.zeros((4, 3))) == np.inf)
    assert not empty.segment_collides(np.zeros(3), np.ones(3), 0.01)


@pytest.mark.parametrize("curl", [0.0, 0.6])
@pytest.mark.parametrize("finger", list(MODEL.fingers))
def test_box_at_a_fingertip_names_that_finger(finger: str, curl: float) -> None:
    # Only this finger curls: a curled thumb would reach across to the others' tips.
    q = MODEL.neutral()
    joints = list(MODEL.fingers[finger].actuated_index)
    q[joints] += curl * (MODEL.upper_act[joints] - MODEL.lower_act[joints])
    scene = CollisionScene.from_parts(
        MODEL, obstacles_points=[box_points(tip(q, finger), np.full(3, 0.004))]
    )
    report = scene.hand_collides(q)
    assert report.collides and report.min_distance_m == 0.0
    assert (DISTAL[finger], "obstacle_0") in report.pairs
    assert {FINGER_OF.get(link) for link, _ in report.pairs} == {finger}
    clear = scene.link_distances(q, [DISTAL[finger]])[DISTAL[finger]]
    assert clear.collides and clear.distance_m == 0.0 and clear.part == "obstacle_0"
    # Moved 3 cm out of the palm face (+x) it clears the hand; the reported clearance is the
    # smallest link clearance.
    away = CollisionScene.from_parts(
        MODEL, obstacles_points=[box_points(tip(q, finger) + [0.03, 0, 0], np.full(3, 0.004))]
    )
    far = away.hand_collides(q)
    assert not far.collides and far.min_distance_m is not None and far.min_distance_m > 0
    links = away.link_distances(q)
    assert far.min_distance_m == pytest.approx(min(c.distance_m for c in links.values()))
    assert away.hand_collides(q, distance=False).min_distance_m is None


def test_poses_are_cached_per_configuration() -> None:
    rng = np.random.default_rng(4)
    scene = CollisionScene.from_parts(
        MODEL, obstacles_points=[box_points([0.05, -0.01, 0.13], [0.02, 0.03, 0.02])]
    )
    qs = [random_q(rng) for _ in range(4)]
    first = [scene.link_distances(q) for q in qs]
    again = [scene.link_distances(q) for q in reversed(qs)]
    assert first == list(reversed(again))


@pytest.fixture(scope="module")
def bullet() -> Iterator[tuple[int, int, dict[str, int], dict[str, int]]]:
    cid = pb.connect(pb.DIRECT)
    # Implicit cylinders (not tessellated hulls) and no collision margins: otherwise pybullet
    # itself is off by about 1 mm (rounded box edges, the 1 mm URDF hull margin). With them it
    # stays within 0.5 mm of a dense sampling of the shapes, where FCL is within 0.02 mm.
    hand = pb.loadURDF(
        str(MODEL.urdf_path),
        useFixedBase=True,
        flags=pb.URDF_USE_IMPLICIT_CYLINDER,
        physicsClientId=cid,
    )
    joints, links = {}, {PALM: -1}
    for j in range(pb.getNumJoints(hand, physicsClientId=cid)):
        info = pb.getJointInfo(hand, j, physicsClientId=cid)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    for link in links.values():
        pb.changeDynamics(hand, link, collisionMargin=0.0, physicsClientId=cid)
    yield cid, hand, joints, links
    pb.disconnect(cid)


def test_link_distances_agree_with_pybullet(
    bullet: tuple[int, int, dict[str, int], dict[str, int]],
) -> None:
    cid, hand, joints, links = bullet
    rng = np.random.default_rng(5)
    compared = 0
    for _ in range(6):
        q = random_q(rng)
        for name, value in MODEL.full_q_by_name(q).items():
            pb.resetJointState(hand, joints[name], value, physicsClientId=cid)
        centre = rng.uniform([0.03, -0.04, 0.08], [0.07, 0.04, 0.16])
        half = rng.uniform(0.01, 0.03, size=3)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=cid)
        box = pb.createMultiBody(0, shape, basePosition=centre.tolist(), physicsClientId=cid)
        pb.changeDynamics(box, -1, collisionMargin=0.0, physicsClientId=cid)
        scene = CollisionScene.from_parts(MODEL, obstacles_points=[box_points(centre, half)])
        for link, ours in scene.link_distances(q).items():
            closest = pb.getClosestPoints(
                hand, box, 0.5, linkIndexA=links[link], physicsClientId=cid
            )
            theirs = min(c[8] for c in closest)
            if ours.collides:
                assert theirs < 1e-3, link
            else:
                assert theirs > -1e-3, link
                assert ours.distance_m == pytest.approx(theirs, abs=1e-3), link
                compared += 1
        pb.removeBody(box, physicsClientId=cid)
    assert compared > 50


def test_distance_survives_fcl_stopping_early() -> None:
    """A case where FCL's GJK, asked (box, cylinder), stops at 75.96 mm; (cylinder, box) and
    a dense sampling of both shapes give 71.48 mm. The scene must report the latter."""
    q = np.array(
        [0.25775647567995369, 1.7182756266117665, 0.44883178784532274, 0.025196378083855768]
        + [0.96268921847569722, 0.0016324094565977416, 0.68492734792887122]
    )
    centre = np.array([0.04746668208702611, -0.02373977311083482, 0.10599541156604848])
    half = np.array([0.02612430662054087, 0.0163290417480898, 0.01298077167067112])
    scene = CollisionScene.from_parts(MODEL, obstacles_points=[box_points(centre, half)])
    link = DISTAL["index"]
    assert scene.link_distances(q, [link])[link].distance_m == pytest.approx(0.071484, abs=5e-5)


def test_pruned_search_matches_brute_force_over_every_leaf() -> None:
    """The broad phases and lower bounds never skip the nearest leaf: every link's clearance
    equals FCL's minimum over all leaf boxes (both argument orders, as the scene asks)."""
    rng = np.random.default_rng(9)
    th = rng.uniform(np.pi / 2, 3 * np.pi / 2, 1500)
    z = rng.uniform(0.07, 0.17, 1500)
    cloud = np.stack([0.1 + 0.03 * np.cos(th), 0.03 * np.sin(th) - 0.01, z], axis=1)
    r = 0.004
    scene = CollisionScene.from_parts(MODEL, cloud, inflate_m=r)
    lo, hi = BVH.build(cloud, 16).leaf_boxes(r)
    boxes = [
        fcl.CollisionObject(fcl.Box(*(b - a)), fcl.Transform(np.eye(3), (a + b) / 2))
        for a, b in zip(lo, hi, strict=True)
    ]
    creq, dreq = fcl.CollisionRequest(), fcl.DistanceRequest()
    for _ in range(4):
        q = random_q(rng)
        by_link: dict[str, float] = {}
        for link, o in _fcl_hand(q):
            for box in boxes:
                if fcl.collide(o, box, creq, fcl.CollisionResult()):
                    d = 0.0
                else:
                    d = min(
                        fcl.distance(o, box, dreq, fcl.DistanceResult()),
                        fcl.distance(box, o, dreq, fcl.DistanceResult()),
                    )
                by_link[link] = min(by_link.get(link, np.inf), d)
        ours = scene.link_distances(q)
        assert {k: c.distance_m for k, c in ours.items()} == pytest.approx(by_link, abs=1e-9)
        assert {k for k, c in ours.items() if c.collides} == {
            k for k, d in by_link.items() if d == 0.0
        }
        report = scene.hand_collides(q)
        assert {link for link, _ in report.pairs} == {k for k, d in by_link.items() if d == 0}
        # Swept spheres between random points, the same way.
        for a, b in rng.uniform([0.0, -0.05, 0.06], [0.12, 0.04, 0.18], size=(3, 2, 3)):
            seg = scene.segment_distance(a, b, 0.003)
            caps = _capsule_object(a, b, 0.003)
            ref = min(
                0.0
                if fcl.collide(caps, box, creq, fcl.CollisionResult())
                else min(
                    fcl.distance(caps, box, dreq, fcl.DistanceResult()),
                    fcl.distance(box, caps, dreq, fcl.DistanceResult()),
                )
                for box in boxes
            )
            assert seg.distance_m == pytest.approx(ref, abs=1e-9)


def _capsule_object(a: np.ndarray, b: np.ndarray, radius: float) -> fcl.CollisionObject:
    z = (b - a) / np.linalg.norm(b - a)
    R = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])[0].as_matrix()
    return fcl.CollisionObject(
        fcl.Capsule(radius, float(np.linalg.norm(b - a))), fcl.Transform(R, (a + b) / 2)
    )


# --- the support plane ----------------------------------------------------------------------


def test_fingertips_beyond_the_plane_collide() -> None:
    q = MODEL.neutral()
    tips = {f: tip(q, f) for f in MODEL.fingers}
    top = max(p[2] for p in tips.values()) + 0.008  # the tip knuckle spheres reach highest
    # A support beyond the fingertips, facing the palm (free side: z < z0).
    clear = CollisionScene.from_parts(
        MODEL, plane_hand=Plane(np.array([0, 0, -1.0]), top + 0.01, 0)
    )
    report = clear.hand_collides(q)
    assert not report.collides
    assert report.min_distance_m == pytest.approx(0.01, abs=1e-9)
    # Moved down between the middle fingertip and the others' tips: the middle finger (the
    # longest) pokes through.
    z0 = tips["middle"][2] - 0.004
    cut = CollisionScene.from_parts(MODEL, plane_hand=Plane(np.array([0, 0, -1.0]), z0, 0))
    report = cut.hand_collides(q)
    assert report.collides and (DISTAL["middle"], SUPPORT_PLANE) in report.pairs
    assert all(part == SUPPORT_PLANE for _, part in report.pairs)
    beyond = {f for f, p in tips.items() if p[2] + 0.008 >= z0}
    assert {FINGER_OF[link] for link, _ in report.pairs} == beyond
    # A hand wholly on the solid side still collides (a half-space, not a two-sided plane).
    under = CollisionScene.from_parts(MODEL, plane_hand=Plane(np.array([0, 0, -1.0]), -1.0, 0))
    assert len(under.hand_collides(q).pairs) == len(under.link_distances(q))


def _fcl_hand(q: np.ndarray) -> list[tuple[str, fcl.CollisionObject]]:
    """The URDF's shapes posed by FK, built here independently of planning.collision."""
    poses = MODEL.frame_poses(q)
    out = []
    for s in SHAPES:
        T = poses[s.link]
        R = T[:3, :3] @ pin.rpy.rpyToMatrix(*s.rpy)
        t = T[:3, :3] @ np.asarray(s.xyz) + T[:3, 3]
        if s.kind == "box":
            geom = fcl.Box(*s.size)
        elif s.kind == "cylinder":
            geom = fcl.Cylinder(s.radius, s.length)
        else:
            geom = fcl.Sphere(s.radius)
        out.append((s.link, fcl.CollisionObject(geom, fcl.Transform(R, t))))
    return out


def _touching_halfspace(
    hand: list[tuple[str, fcl.CollisionObject]], n: np.ndarray, offset: float, shift: float
) -> set[str]:
    """Links touching FCL's half-space n . p <= -offset + shift (solid side; ours is
    n . p + offset < 0, shifted toward the free side by `shift`)."""
    half = fcl.CollisionObject(fcl.Halfspace(n, -offset + shift), fcl.Transform())
    req = fcl.CollisionRequest()
    return {link for link, o in hand if fcl.collide(o, half, req, fcl.CollisionResult())}


def _touching_halfspace(
    hand: list[tuple[str, fcl.CollisionObject]], n: np.ndarray, offset: float, shift: float
) -> set[str]:
    """Links touching FCL's half-space n . p <= -offset + shift (its solid side; ours is
    n . p + offset < 0, here moved toward the free side by `shift`)."""
    half = fcl.CollisionObject(fcl.Halfspace(n, -offset + shift), fcl.Transform())
    req = fcl.CollisionRequest()
    return {link for link, o in hand if fcl.collide(o, half, req, fcl.CollisionResult())}


def test_analytic_plane_matches_fcl_halfspace() -> None:
    """The plane's closed form against FCL's half-space collide (FCL's half-space distance
    crashes, so the distance is checked as the shift that starts a collision)."""
    rng = np.random.default_rng(6)
    for _ in range(10):
        q = random_q(rng)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        offset = -float(n @ rng.uniform([-0.02, -0.05, 0.05], [0.06, 0.03, 0.2]))
        scene = CollisionScene.from_parts(MODEL, plane_hand=Plane(n, offset, 0))
        hand = _fcl_hand(q)
        dist = scene.link_distances(q)

        ours = {link for link, _ in scene.hand_collides(q).pairs}
        assert ours == _touching_halfspace(hand, n, offset, 0.0)
        for link, c in dist.items():
            if not c.collides:
                assert link not in _touching_halfspace(hand, n, offset, c.distance_m - 1e-7)
                assert link in _touching_halfspace(hand, n, offset, c.distance_m + 1e-7)


# --- self-collision -------------------------------------------------------------------------


def test_self_collision_pairs_skip_neighbours(empty: CollisionScene) -> None:
    parent = {j.child: j.parent for j in read_joints(MODEL.urdf_path).values()}
    pairs = empty.self_collision_pairs
    assert pairs
    for a, b in pairs:
        assert parent.get(a) != b and parent.get(b) != a
        assert a == PALM or FINGER_OF[a] != FINGER_OF[b]
    # Fingers that can curl into the palm are checked against it; proximal phalanges are not.
    assert (PALM, "index_distal") in pairs and (PALM, "index_proximal") not in pairs


def test_no_self_collision_at_the_open_pose(empty: CollisionScene) -> None:
    assert empty.self_collision(MODEL.neutral()) == ()


def _capsules(q: np.ndarray, links: tuple[str, ...]) -> list[tuple[np.ndarray, float]]:
    """Each shape of `links` as sampled segment points and a radius (a cylinder as the
    capsule around it: an over-approximation, only used to find a deep overlap)."""
    poses = MODEL.frame_poses(q)
    t = np.linspace(0.0, 1.0, 16)[:, None]
    out = []
    for s in SHAPES:
        if s.link not in links:
            continue
        T = poses[s.link]
        R = pin.rpy.rpyToMatrix(*s.rpy)
        half = R @ np.array([0.0, 0.0, s.length / 2])
        a = T[:3, :3] @ (np.asarray(s.xyz) - half) + T[:3, 3]
        b = T[:3, :3] @ (np.asarray(s.xyz) + half) + T[:3, 3]
        out.append((a + t * (b - a), s.radius))
    return out


def test_thumb_into_the_curled_index_finger(empty: CollisionScene) -> None:
    thumb = ("thumb_proximal", "thumb_distal")
    index = MODEL.fingers["index"].links
    best, best_q = np.inf, None
    for f in itertools.product(np.linspace(0.0, 1.0, 7), repeat=3):
        q = MODEL.neutral()
        q[3] = MODEL.upper_act[3]  # index fully curled
        q[:3] = MODEL.lower_act[:3] + np.asarray(f) * (MODEL.upper_act[:3] - MODEL.lower_act[:3])
        gap = min(
            float(np.linalg.norm(pa[:, None] - pb_[None], axis=2).min()) - ra - rb
            for (pa, ra), (pb_, rb) in itertools.product(_capsules(q, thumb), _capsules(q, index))
        )
        if gap < best:
            best, best_q = gap, q
    assert best < -0.005 and best_q is not None  # a deep overlap, not a graze
    found = empty.self_collision(best_q)
    assert any(a.startswith("thumb") and b in index for a, b in found), found
    assert set(found) <= set(empty.self_collision_pairs)


# --- swept spheres --------------------------------------------------------------------------


def test_segment_collides_analytic_cases() -> None:
    centre, half = np.zeros(3) + [0.05, 0.0, 0.1], np.full(3, 0.01)
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0, 0)  # z >= 0 free
    scene = CollisionScene.from_parts(
        MODEL, obstacles_points=[box_points(centre, half)], plane_hand=plane
    )
    c = centre
    # Through the box, both ends outside it: only a swept check catches this.
    a, b = c + [-0.05, 0, 0], c + [0.05, 0, 0]
    assert scene.point_clearance(np.array([a, b])).min() > 0.03
    assert scene.segment_collides(a, b, 0.0)
    # Alongside a face at 15 mm: collides with a radius above 5 mm only.
    a, b = c + [-0.05, 0.025, 0], c + [0.05, 0.025, 0]
    # (A capsule against a box goes through FCL's GJK: micrometres, not rounding error.)
    assert scene.segment_distance(a, b, 0.004).distance_m == pytest.approx(0.011, abs=1e-5)
    assert not scene.segment_collides(a, b, 0.0149)
    assert scene.segment_collides(a, b, 0.0151)
    # Past an edge, diagonally: the gap to the edge is sqrt(2) * 5 mm.
    a, b = c + [0.015, 0.015, -0.05], c + [0.015, 0.015, 0.05]
    edge = np.sqrt(2) * 0.005
    assert scene.segment_distance(a, b).distance_m == pytest.approx(edge, abs=1e-5)
    assert scene.segment_collides(a, b, edge + 1e-5)
    assert not scene.segment_collides(a, b, edge - 1e-5)
    # A point-sized segment is a sphere.
    p = c + [0.0, 0.0, 0.02]
    assert scene.segment_distance(p, p, 0.003).distance_m == pytest.approx(0.007, abs=1e-7)
    # Dipping under the support plane.
    a, b = np.array([0.2, 0.2, 0.05]), np.array([0.25, 0.2, -0.001])
    hit = scene.segment_distance(a, b, 0.0)
    assert hit.collides and hit.part == SUPPORT_PLANE
    assert not scene.segment_collides(a + [0, 0, 0.01], b + [0, 0, 0.01], 0.0089)
    with pytest.raises(ValueError):
        scene.segment_collides(a, b, -0.001)


def test_inflation_grows_every_threshold_by_r() -> None:
    r = load_settings().hand.fingertip_radius_m
    centre, half = np.array([0.06, -0.0082, 0.215]), np.array([0.01, 0.03, 0.02])
    pts = [box_points(centre, half)]
    plane = Plane(np.array([0.0, 0.0, -1.0]), 0.3, 0)
    plain = CollisionScene.from_parts(MODEL, obstacles_points=pts, plane_hand=plane)
    grown = CollisionScene.from_parts(MODEL, obstacles_points=pts, plane_hand=plane, inflate_m=r)
    # Points in front of the box's -x face and under the plane: clearances shrink by exactly r.
    rng = np.random.default_rng(7)
    face = centre + np.column_stack(
        [rng.uniform(-0.06, -0.03, 50), rng.uniform(-0.02, 0.02, 50), rng.uniform(-0.01, 0.01, 50)]
    )
    d0, d1 = plain.point_clearance(face), grown.point_clearance(face)
    assert np.all(d0 > r) and np.allclose(d0 - d1, r, atol=1e-12)
    low = np.array([[0.3, 0.3, 0.25], [0.3, 0.3, 0.28]])
    assert np.allclose(plain.point_clearance(low) - grown.point_clearance(low), r, atol=1e-12)
    # A sphere at distance d from the face touches the grown box iff d <= rho + r.
    rho, d = 0.002, 0.0125
    p = centre - [half[0] + d, 0, 0]
    assert not plain.segment_collides(p, p, rho)
    assert grown.segment_collides(p, p, d - r + 1e-6)
    assert not grown.segment_collides(p, p, d - r - 1e-6)
    # The open hand's middle fingertip faces the box's -x face: its clearance drops by r.
    q = MODEL.neutral()
    link = DISTAL["middle"]
    a, b = plain.link_distances(q, [link])[link], grown.link_distances(q, [link])[link]
    assert a.distance_m > r and a.distance_m - b.distance_m == pytest.approx(r, abs=1e-6)
    assert CollisionScene.from_parts(MODEL, inflate_m=0.0).inflate_m == 0.0
    with pytest.raises(ValueError):
        CollisionScene.from_parts(MODEL, obstacles_points=pts, inflate_m=-0.001)


# --- from perception's scene ----------------------------------------------------------------


def _cluster(points_hand: np.ndarray, hand_T_cam: np.ndarray) -> Cluster:
    cam_T_hand = np.linalg.inv(hand_T_cam)
    points_cam = points_hand @ cam_T_hand[:3, :3].T + cam_T_hand[:3, 3]
    return Cluster(
        points_cam,
        points_hand,
        np.arange(len(points_hand)),
        AABB.of_points(points_cam),
        AABB.of_points(points_hand),
        BVH.build(points_hand, 16),
    )


def test_from_scene_uses_the_settings_and_moves_the_plane() -> None:
    hand_T_cam = np.eye(4)
    hand_T_cam[:3, :3] = Rotation.from_euler("zyx", [0.4, -0.3, 0.2]).as_matrix()
    hand_T_cam[:3, 3] = [0.1, -0.05, 0.02]
    rng = np.random.default_rng(8)
    target_pts = rng.uniform([0.05, -0.02, 0.1], [0.08, 0.02, 0.14], size=(300, 3))
    obstacle_pts = rng.uniform([0.05, 0.05, 0.1], [0.08, 0.08, 0.14], size=(100, 3))
    cluster = _cluster(target_pts, hand_T_cam)
    prim = Primitive("sphere", np.array([0.065, 0.0, 0.12]), np.eye(3), {"radius_m": 0.02}, 0.0)
    target = ObjectModel(
        cluster,
        np.zeros_like(target_pts),
        np.zeros_like(target_pts),
        0.0,
        0.0,
        np.zeros(3),
        prim.centre,
        np.eye(3),
        np.eye(3),
        prim,
    )
    # The plane z_hand = 0.02 (free toward -z), given in the camera frame.
    n_hand, d_hand = np.array([0.0, 0.0, -1.0]), 0.02
    n_cam = hand_T_cam[:3, :3].T @ n_hand
    plane_cam = Plane(n_cam, d_hand + float(n_hand @ hand_T_cam[:3, 3]), 100)
    scene_model = SceneModel(
        target, plane_cam, (_cluster(obstacle_pts, hand_T_cam),), hand_T_cam, stamp_ns=0
    )
    moved = plane_to_hand(plane_cam, hand_T_cam)
    assert np.allclose(moved.normal, n_hand) and moved.offset == pytest.approx(d_hand)

    settings = load_settings().for_planning()
    scene = CollisionScene.from_scene(MODEL, scene_model, settings)
    r = settings.hand.fingertip_radius_m
    assert scene.inflate_m == r
    assert scene.part_names == (TARGET, TARGET_PRIMITIVE, "obstacle_0", SUPPORT_PLANE)
    p = np.array([[0.3, 0.3, 0.0]])  # 2 cm from the plane, far from the rest
    assert scene.point_clearance(p)[0] == pytest.approx(0.02 - r)
    exact = CollisionScene.from_scene(MODEL, scene_model, inflate_m=0.0, use_primitive=False)
    assert exact.part_names == (TARGET, "obstacle_0", SUPPORT_PLANE)
    inside = target_pts[:1]
    assert exact.point_clearance(inside)[0] == 0.0
