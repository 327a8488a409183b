"""Curl-arc planning of the 1-DoF fingers: the touch on a synthetic cylinder (checked against
the analytic surface), the closest approach to an object beyond reach (against a dense scan),
the stop short of a link collision, and input validation."""

from __future__ import annotations

import numpy as np
import pytest

from config import load_settings, urdf_path
from perception.bvh import BVH
from planning.collision import CollisionScene
from planning.curl_finger import CURL_FINGERS, FingerCandidate, curl_candidates
from planning.hand_model import HandModel

SETTINGS = load_settings()
CENTRE = np.array(SETTINGS.workspace.nominal_grasp_centre_m)
RADIUS_CYL = 0.028
HALF_LENGTH = 0.06  # along hand y: wide enough to span all four fingers
TIP_R = SETTINGS.hand.fingertip_radius_m
CAMERA = np.array([0.0, 0.0, 0.3])  # above the fingers; only the occlusion term reads it


@pytest.fixture(scope="module")
def model() -> HandModel:
    return HandModel.from_urdf(urdf_path("left"))


def cylinder(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """~2000 points on a cylinder (axis along hand y) with outward normals: 96 around (1.8 mm
    apart, so the cloud's d_min is within ~0.05 mm of the surface's) by 21 along."""
    a, y = np.meshgrid(np.linspace(0, 2 * np.pi, 96, endpoint=False), np.linspace(-1, 1, 21))
    a, y = a.ravel(), y.ravel() * HALF_LENGTH
    normals = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=1)
    points = centre + RADIUS_CYL * normals + np.outer(y, [0.0, 1.0, 0.0])
    return points, normals


def surface_distance(p: np.ndarray, centre: np.ndarray) -> float:
    """Analytic distance from p to the (infinite) cylinder's surface."""
    radial = np.hypot(p[0] - centre[0], p[2] - centre[2])
    return abs(radial - RADIUS_CYL)


def plan(
    model: HandModel, finger: str, centre: np.ndarray, **kw
) -> tuple[list[FingerCandidate], np.ndarray]:
    points, normals = cylinder(centre)
    cands = curl_candidates(
        model,
        finger,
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


def check_common(model: HandModel, finger: str, cands: list[FingerCandidate]) -> None:
    """What holds for every result: sorted by score, within limits, one joint moved, unit
    approach, the tip and score consistent with q."""
    assert cands
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    (j,) = model.fingers[finger].actuated_index
    others = np.delete(np.arange(7), j)
    for c in cands:
        assert c.finger == finger
        assert model.within_limits(c.q_act)
        assert np.all(c.q_act[others] == model.neutral()[others])
        assert np.linalg.norm(c.approach_hand) == pytest.approx(1.0)
        tip = model.frame_position(c.q_act, model.fingers[finger].tip_frame)
        np.testing.assert_allclose(c.tip_hand, tip, atol=1e-12)
        assert c.terms["score"] == c.score and c.terms["d_min_m"] == c.d_min_m
        assert not c.q_act.flags.writeable


@pytest.mark.parametrize("finger", CURL_FINGERS)
def test_touch_on_cylinder(model: HandModel, finger: str) -> None:
    cands, _ = plan(model, finger, CENTRE)
    check_common(model, finger, cands)
    b = cands[0]
    # The refined touch: d_min to the cloud within 0.1 mm of the radius, and the tip sphere on
    # the true surface within 0.5 mm (the cloud's spacing adds its own ~0.05 mm).
    assert abs(b.d_min_m - TIP_R) <= 1e-4 + 1e-12
    assert surface_distance(b.tip_hand, CENTRE) == pytest.approx(TIP_R, abs=5e-4)
    assert surface_distance(b.contact_hand, CENTRE) < 1e-12
    assert np.linalg.norm(b.tip_hand - b.contact_hand) == pytest.approx(b.d_min_m)
    assert b.q_act[model.fingers[finger].actuated_index[0]] > 0.0  # it curled to get there


@pytest.mark.parametrize("finger", CURL_FINGERS)
def test_beyond_reach_gives_closest_approach(model: HandModel, finger: str) -> None:
    centre = CENTRE + [0.15, 0.0, 0.0]
    cands, points = plan(model, finger, centre)
    check_common(model, finger, cands)
    assert all(c.d_min_m > TIP_R for c in cands)  # no touch anywhere on the arc
    assert cands[0].d_min_m == min(c.d_min_m for c in cands)
    # A dense scan of the whole arc: the best is its closest approach, to the sampling's
    # second-order error (0.2 mm is generous for a 1.4 mm step).
    chain = model.fingers[finger]
    (j,) = chain.actuated_index
    bvh = BVH.build(points, 16)
    q = model.neutral()
    tips = []
    for theta in np.linspace(chain.lower_rad[0], chain.upper_rad[0], 4000):
        q[j] = theta
        tips.append(model.frame_position(q, chain.tip_frame).copy())
    dense = bvh.nearest_batch(np.array(tips))[1].min()
    assert dense - 1e-9 <= cands[0].d_min_m <= dense + 2e-4


@pytest.mark.parametrize("finger", CURL_FINGERS)
def test_link_collision_stops_short(model: HandModel, finger: str) -> None:
    # At the nominal centre the proximal and middle phalanges meet the cylinder before the
    # tip does (found by a scan of the index finger: links hit at ~0.45 rad, the tip at 0.69),
    # so the collision-aware plan must stop where the links first touch, short of the tip's
    # touch, and nothing it returns may have a non-distal link in collision.
    free, points = plan(model, finger, CENTRE)
    scene = CollisionScene.from_parts(model, target_points_hand=points)
    cands, _ = plan(model, finger, CENTRE, collision=scene)
    check_common(model, finger, cands)
    chain = model.fingers[finger]
    (j,) = chain.actuated_index
    non_tip = set(chain.links[:-1])

    def blocked(theta: float) -> bool:
        q = model.neutral()
        q[j] = theta
        pairs = scene.hand_collides(q, distance=False).pairs
        return any(link in non_tip for link, _ in pairs)

    touch_free = free[0].q_act[j]
    assert blocked(touch_free), "premise: the links collide at the geometric touch"
    for c in cands:
        assert not blocked(c.q_act[j])
        assert c.q_act[j] < touch_free
        assert c.d_min_m > TIP_R
    # The stop is at the collision boundary (to the search's 1e-3 rad), not somewhere early.
    stop = max(c.q_act[j] for c in cands)
    assert blocked(stop + 2e-3)
    # The clearance term saw the links near the object there.
    best_stop = next(c for c in cands if c.q_act[j] == stop)
    assert best_stop.terms["clearance"] > 0.5


def test_nan_inputs_raise(model: HandModel) -> None:
    points, normals = cylinder(CENTRE)
    bvh = BVH.build(points, 16)
    good = dict(
        q_start_act=model.neutral(),
        target_points_hand=points,
        target_normals_hand=normals,
        camera_origin_hand=CAMERA,
    )
    for name, value in good.items():
        bad = np.array(value, dtype=float)
        bad.flat[0] = np.nan
        kw = {**good, name: bad}
        with pytest.raises(ValueError):
            curl_candidates(
                model,
                "index",
                kw["q_start_act"],
                kw["target_points_hand"],
                kw["target_normals_hand"],
                bvh,
                kw["camera_origin_hand"],
                SETTINGS.planning.scoring,
                SETTINGS.planning.clearance_margin_m,
                TIP_R,
            )
    with pytest.raises(ValueError):  # NaN radius
        curl_candidates(
            model, "index", model.neutral(), points, normals, bvh, CAMERA,
            SETTINGS.planning.scoring, SETTINGS.planning.clearance_margin_m, float("nan"),
        )  # fmt: skip


def test_rejects_thumb_and_out_of_limit_start(model: HandModel) -> None:
    points, normals = cylinder(CENTRE)
    bvh = BVH.build(points, 16)
    args = (SETTINGS.planning.scoring, SETTINGS.planning.clearance_margin_m, TIP_R)
    with pytest.raises(ValueError):  # the thumb has 3 DoF: not a curl arc
        curl_candidates(model, "thumb", model.neutral(), points, normals, bvh, CAMERA, *args)
    q = model.neutral()
    q[model.fingers["index"].actuated_index[0]] = -0.1
    with pytest.raises(ValueError):
        curl_candidates(model, "index", q, points, normals, bvh, CAMERA, *args)
