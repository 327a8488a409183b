"""Thumb planning: touch candidates on a synthetic cylinder (checked against the analytic
surface), the opposition filter, the link-collision filter, an RRT* path to the best candidate
checked state by state, an unreachable object, and input validation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from config import load_settings, urdf_path
from perception.bvh import BVH
from planning.collision import CollisionScene
from planning.curl_finger import FingerCandidate
from planning.hand_model import HandModel
from planning.thumb import (
    DISTAL,
    GOAL_CONTACT_ZONE_RAD,
    TOUCH_TOL_M,
    ThumbPlan,
    plan_thumb_path,
    thumb_candidates,
)

SETTINGS = load_settings()
CENTRE = np.array(SETTINGS.workspace.nominal_grasp_centre_m)
RADIUS_CYL = 0.028
HALF_LENGTH = 0.06
TIP_R = SETTINGS.hand.fingertip_radius_m
CAMERA = np.array([0.0, 0.0, 0.3])
SAMPLES = 1500


@pytest.fixture(scope="module")
def model() -> HandModel:
    return HandModel.from_urdf(urdf_path("left"))


def cylinder(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2016 points (96 around, 21 along hand y) with outward normals, as the curl tests."""
    a, y = np.meshgrid(np.linspace(0, 2 * np.pi, 96, endpoint=False), np.linspace(-1, 1, 21))
    a, y = a.ravel(), y.ravel() * HALF_LENGTH
    normals = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=1)
    points = centre + RADIUS_CYL * normals + np.outer(y, [0.0, 1.0, 0.0])
    return points, normals


def surface_distance(p: np.ndarray, centre: np.ndarray) -> float:
    """Analytic distance from p to the sampled surface: the open tube of radius RADIUS_CYL
    and half-length HALF_LENGTH (the thumb can touch its rim beyond the ends)."""
    radial = float(np.hypot(p[0] - centre[0], p[2] - centre[2])) - RADIUS_CYL
    beyond = max(abs(float(p[1] - centre[1])) - HALF_LENGTH, 0.0)
    return float(np.hypot(radial, beyond))


def candidates(
    model: HandModel, centre: np.ndarray = CENTRE, **kw
) -> tuple[list[FingerCandidate], np.ndarray]:
    points, normals = cylinder(centre)
    kw.setdefault("samples", SAMPLES)
    cands = thumb_candidates(
        model,
        model.neutral(),
        points,
        normals,
        BVH.build(points, 16),
        CAMERA,
        SETTINGS.planning.scoring,
        SETTINGS.planning.clearance_margin_m,
        TIP_R,
        **kw,
    )
    return cands, points


def check_common(model: HandModel, cands: list[FingerCandidate], centre: np.ndarray) -> None:
    assert cands
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    chain = model.fingers["thumb"]
    for c in cands:
        assert c.finger == "thumb"
        assert model.within_limits(c.q_act)
        np.testing.assert_array_equal(c.q_act[3:], model.neutral()[3:])
        tip = model.frame_position(c.q_act, chain.tip_frame)
        np.testing.assert_allclose(c.tip_hand, tip, atol=1e-12)
        # Touching: the tip sphere within 1 mm of the cloud, and so of the analytic surface up
        # to the cloud's sampling error: points are 1.8 mm apart around and 6 mm along y, so
        # at 8 mm the cloud's d_min exceeds the surface's by at most
        # sqrt(8^2 + 3^2 + 0.9^2) - 8 = 0.59 mm (never less: the points lie on the surface).
        assert abs(c.d_min_m - TIP_R) <= TOUCH_TOL_M
        analytic = surface_distance(c.tip_hand, centre)
        assert analytic <= c.d_min_m + 1e-9
        assert abs(analytic - TIP_R) <= TOUCH_TOL_M + 6e-4
        assert surface_distance(c.contact_hand, centre) < 1e-9
        assert np.linalg.norm(c.approach_hand) == pytest.approx(1.0)
    for i, a in enumerate(cands):
        for b in cands[i + 1 :]:
            assert np.linalg.norm(a.contact_hand - b.contact_hand) >= 5e-3


def test_candidates_touch_cylinder(model: HandModel) -> None:
    cands, _ = candidates(model)
    check_common(model, cands, CENTRE)
    assert len(cands) <= 8
    # Deterministic for a seed.
    again, _ = candidates(model)
    assert [c.score for c in again] == [c.score for c in cands]


def test_opposition_filter(model: HandModel) -> None:
    # Premise: unfiltered, most touches face +z (60 of 69 at seed 0), so the filter bites.
    free, _ = candidates(model, max_candidates=100)
    assert any(c.normal_hand[2] > 0.0 for c in free)
    cands, _ = candidates(model, opposition_hand=np.array([0.0, 0.0, 1.0]))
    check_common(model, cands, CENTRE)
    # Premise: this cylinder has touches with normal.z <= 0, so the filter must hold.
    for c in cands:
        assert c.normal_hand[2] <= 0.0
    assert free  # the unfiltered set exists as well


def non_distal_hit(scene: CollisionScene, q: np.ndarray, model: HandModel) -> bool:
    links = set(model.fingers["thumb"].links[:-1])
    return any(link in links for link, _ in scene.hand_collides(q, distance=False).pairs)


@pytest.fixture(scope="module")
def scene_and_cands(model: HandModel) -> tuple[CollisionScene, list[FingerCandidate]]:
    points, _ = cylinder(CENTRE)
    scene = CollisionScene.from_parts(model, target_points_hand=points)
    cands, _ = candidates(model, collision=scene)
    return scene, cands


def test_collision_filter(model: HandModel, scene_and_cands) -> None:
    scene, cands = scene_and_cands
    check_common(model, cands, CENTRE)
    # Premise: without the scene most touches (67 of 69) have a non-distal link in collision.
    free, _ = candidates(model, max_candidates=100)
    assert any(non_distal_hit(scene, c.q_act, model) for c in free)
    for c in cands:
        assert not non_distal_hit(scene, c.q_act, model)
        assert 0.0 <= c.terms["clearance"] <= 1.0


def test_path_to_best(model: HandModel, scene_and_cands) -> None:
    scene, cands = scene_and_cands
    best = cands[0]
    start = model.neutral()
    # A fake clock (1 ms per reading) makes the budget a fixed number of iterations, so the
    # outcome does not depend on how loaded the machine is.
    ticks = itertools.count()
    result = plan_thumb_path(
        model,
        start,
        best,
        scene,
        SETTINGS.planning.rrt,
        budget_s=1.5,
        seed=0,
        clock=lambda: next(ticks) * 1e-3,
    )
    assert isinstance(result, ThumbPlan)
    assert result.solved, result.reason
    path = result.path_q
    np.testing.assert_allclose(path[0], start[:3], atol=1e-12)
    np.testing.assert_allclose(path[-1], best.q_act[:3], atol=1e-12)
    # Every state, and the edges at 0.02 rad, pass the documented rule, checked here directly.
    states = [path[0]]
    for a, b in itertools.pairwise(path):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / 0.02)))
        states.extend(a + (b - a) * t for t in np.linspace(0, 1, n + 1)[1:])
    links = set(model.fingers["thumb"].links[:-1])
    for x in states:
        q = start.copy()
        q[:3] = x
        assert model.within_limits(q)
        hit = {link for link, _ in scene.hand_collides(q, distance=False).pairs}
        assert not hit & links
        if DISTAL in hit:
            assert np.linalg.norm(x - best.q_act[:3]) <= GOAL_CONTACT_ZONE_RAD


def test_path_budget_never_hangs(model: HandModel, scene_and_cands) -> None:
    scene, cands = scene_and_cands
    t = iter(np.arange(0.0, 1e6, 1.0))
    result = plan_thumb_path(
        model,
        model.neutral(),
        cands[0],
        scene,
        SETTINGS.planning.rrt,
        budget_s=3.0,
        clock=lambda: float(next(t)),
    )
    assert result.path_q.shape[1] == 3
    if not result.solved:
        assert result.path_q.shape == (0, 3)


def test_unreachable_is_empty(model: HandModel) -> None:
    cands, _ = candidates(model, centre=CENTRE + [0.3, 0.0, 0.0], samples=500)
    assert cands == []


def test_nan_inputs_raise(model: HandModel) -> None:
    points, normals = cylinder(CENTRE)
    bvh = BVH.build(points, 16)
    args = [
        model,
        model.neutral(),
        points,
        normals,
        bvh,
        CAMERA,
        SETTINGS.planning.scoring,
        SETTINGS.planning.clearance_margin_m,
        TIP_R,
    ]
    for k, bad in ((1, np.full(7, np.nan)), (5, np.array([np.nan, 0.0, 0.0]))):
        a = list(args)
        a[k] = bad
        with pytest.raises(ValueError):
            thumb_candidates(*a, samples=10)
    bad_pts = points.copy()
    bad_pts[0, 0] = np.nan
    a = list(args)
    a[2] = bad_pts
    with pytest.raises(ValueError):
        thumb_candidates(*a, samples=10)
    with pytest.raises(ValueError):
        thumb_candidates(*args, samples=10, opposition_hand=np.array([np.nan, 0.0, 1.0]))
    with pytest.raises(ValueError):
        thumb_candidates(*args[:8], np.nan, samples=10)
    cands, _ = candidates(model)
    scene = CollisionScene.from_parts(model, target_points_hand=points)
    with pytest.raises(ValueError):
        plan_thumb_path(
            model, np.full(7, np.nan), cands[0], scene, SETTINGS.planning.rrt, budget_s=0.1
        )
    with pytest.raises(ValueError):
        plan_thumb_path(
            model, model.neutral(), cands[0], scene, SETTINGS.planning.rrt, budget_s=np.nan
        )
