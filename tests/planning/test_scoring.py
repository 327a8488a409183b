"""Endpoint scoring (eqs. 17-21): each term on hand-computed cases, the full score, the choice,
vectorised against a per-candidate loop, and input validation."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest

from config import load_settings
from config.schema import ScoringWeights
from perception.bvh import BVH, ray_aabb
from planning.scoring import ScoreTerms, best, clearance_term, score_candidates

MARGIN = 0.005
W = ScoringWeights(alpha=100.0, beta=0.5, gamma=1.0, w_theta=1e-4)
CAMERA = np.array([0.0, 0.0, 1.0])


def flat_object(half: float = 0.05, step: float = 0.01) -> tuple[BVH, np.ndarray]:
    """Points on a grid in the plane z = 0 (the origin among them), normals +z."""
    g = np.arange(-half, half + step / 2, step)
    g[np.abs(g) < step / 4] = 0.0  # the origin exactly, not a rounding residue
    pts = np.array([(x, y, 0.0) for x, y in itertools.product(g, g)])
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return BVH.build(pts, 8), normals


BVH_FLAT, N_FLAT = flat_object()


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]):
    return (np.array([lo], dtype=float), np.array([hi], dtype=float))


def score(
    candidates,
    approach,
    occluders=(),
    clearance=None,
    weights: ScoringWeights = W,
    camera=CAMERA,
    bvh: BVH = BVH_FLAT,
    normals: np.ndarray = N_FLAT,
    margin: float = MARGIN,
) -> ScoreTerms:
    c = np.atleast_2d(np.asarray(candidates, dtype=float))
    a = np.atleast_2d(np.asarray(approach, dtype=float))
    return score_candidates(c, a, bvh, normals, camera, occluders, clearance, weights, margin)


def test_d_min_is_exact_distance_and_index_of_nearest_point() -> None:
    terms = score([0.0, 0.0, 0.01], [0.0, 0.0, -1.0])
    assert terms.d_min_m[0] == 0.01
    np.testing.assert_array_equal(BVH_FLAT.points[terms.nearest_index[0]], [0.0, 0.0, 0.0])
    # Off the grid: nearest grid point (0.01, 0.02, 0) at distance sqrt(0.001^2+0.002^2+0.003^2).
    terms = score([0.011, 0.018, 0.003], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(BVH_FLAT.points[terms.nearest_index[0]], [0.01, 0.02, 0.0])
    assert terms.d_min_m[0] == pytest.approx(math.sqrt(1e-6 + 4e-6 + 9e-6), rel=1e-12)


@pytest.mark.parametrize(
    ("approach", "expected"),
    [
        ([0.0, 0.0, -1.0], 1.0),  # straight into the surface
        ([0.0, 0.0, 3.0], 1.0),  # away from it: |n . a| counts it aligned; length is ignored
        ([1.0, 0.0, 0.0], 0.0),  # tangential
        ([1.0, 0.0, -1.0], math.cos(math.pi / 4)),  # 45 degrees, not unit on input
        ([0.0, 0.0, 0.0], 0.0),  # degenerate: no approach direction
        ([1e-300, 0.0, -1e-300], math.cos(math.pi / 4)),  # tiny but non-zero still has one
    ],
)
def test_phi_is_abs_cos_between_normal_and_approach(approach, expected) -> None:
    terms = score([0.0, 0.0, 0.01], approach)
    assert terms.phi[0] == pytest.approx(expected, abs=1e-15)


def test_occlusion_camera_above_sees_top_contact() -> None:
    assert score([0.0, 0.0, 0.01], [0, 0, -1]).occlusion[0] == 0.0


def test_occlusion_box_between_camera_and_contact_blocks() -> None:
    blocker = box((-0.02, -0.02, 0.4), (0.02, 0.02, 0.5))
    assert score([0.0, 0.0, 0.01], [0, 0, -1], (blocker,)).occlusion[0] == 1.0


def test_occlusion_box_beside_the_ray_does_not_block() -> None:
    beside = box((0.05, -0.02, 0.4), (0.1, 0.02, 0.5))
    behind = box((-0.02, -0.02, 1.1), (0.02, 0.02, 1.2))  # above the camera: t_exit < 0
    under = box((-0.02, -0.02, -0.2), (0.02, 0.02, -0.1))  # beyond the contact
    assert score([0.0, 0.0, 0.01], [0, 0, -1], (beside, behind, under)).occlusion[0] == 0.0


def test_occlusion_ray_parallel_to_box_faces_no_division_warning() -> None:
    # The ray x = y = 0 has d_x = d_y = 0: parallel to the x and y faces (division by zero in a
    # naive slab test). A box whose face lies on the ray blocks (closed boxes); one off it not.
    on_face = box((0.0, -0.02, 0.4), (0.1, 0.02, 0.5))
    off_face = box((1e-9, -0.02, 0.4), (0.1, 0.02, 0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert score([0.0, 0.0, 0.01], [0, 0, -1], (on_face,)).occlusion[0] == 1.0
        assert score([0.0, 0.0, 0.01], [0, 0, -1], (off_face,)).occlusion[0] == 0.0


def test_occlusion_epsilon_zone_at_the_contact() -> None:
    # Contact (0,0,0) at 1 m from the camera; epsilon 2 mm: a box entered at 0.999 m (1 mm
    # above the contact) does not block, one entered at 0.997 m (3 mm above) does.
    thin = box((-0.01, -0.01, -0.01), (0.01, 0.01, 0.001))
    thick = box((-0.01, -0.01, -0.01), (0.01, 0.01, 0.003))
    assert score([0.0, 0.0, 0.01], [0, 0, -1], (thin,)).occlusion[0] == 0.0
    assert score([0.0, 0.0, 0.01], [0, 0, -1], (thick,)).occlusion[0] == 1.0


def test_occlusion_by_the_targets_own_geometry() -> None:
    # The flat grid plus a roof of target points at z = 0.5 over the contact: the contact on
    # the lower sheet is hidden by the target itself; the roof's own top is seen.
    bvh, _ = flat_object()
    roof = bvh.points[np.abs(bvh.points).max(axis=1) <= 0.02] + [0.0, 0.0, 0.5]
    pts = np.concatenate([bvh.points, roof])
    target = BVH.build(pts, 8)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    lower = score([0.0, 0.0, -0.01], [0, 0, 1], bvh=target, normals=normals)
    upper = score([0.0, 0.0, 0.51], [0, 0, -1], bvh=target, normals=normals)
    assert lower.occlusion[0] == 1.0
    assert upper.occlusion[0] == 0.0


def test_occlusion_oblique_camera_and_own_leaf_not_blocking() -> None:
    # A camera off to the side sees every grid point of the flat sheet (nothing above it).
    cam = np.array([0.3, -0.2, 0.4])
    cand = BVH_FLAT.points + [0.0, 0.0, 0.004]
    terms = score(cand, np.tile([0, 0, -1], (len(cand), 1)), camera=cam)
    np.testing.assert_array_equal(terms.occlusion, 0.0)


@pytest.mark.parametrize(
    ("c", "expected"),
    [
        (MARGIN, 0.0),
        (2 * MARGIN, 0.0),
        (np.inf, 0.0),
        (MARGIN / 2, 0.5),
        (MARGIN / 4, 0.75),
        (0.0, 1.0),
        (-0.001, 1.0),
        (-np.inf, 1.0),
    ],
)
def test_clearance_term(c, expected) -> None:
    terms = score([0.0, 0.0, 0.01], [0, 0, -1], clearance=np.array([c]))
    assert terms.clearance[0] == pytest.approx(expected, abs=1e-15)
    assert terms.kappa[0] == terms.occlusion[0] + terms.clearance[0]


def test_clearance_term_zero_margin_is_step() -> None:
    np.testing.assert_array_equal(clearance_term(np.array([-1e-3, 0.0, 1e-9]), 0.0), [1, 1, 0])


def test_kappa_sums_occlusion_and_clearance() -> None:
    blocker = box((-0.02, -0.02, 0.4), (0.02, 0.02, 0.5))
    terms = score([0.0, 0.0, 0.01], [0, 0, -1], (blocker,), clearance=np.array([MARGIN / 2]))
    assert (terms.occlusion[0], terms.clearance[0], terms.kappa[0]) == (1.0, 0.5, 1.5)
    assert score([0.0, 0.0, 0.01], [0, 0, -1]).clearance[0] == 0.0  # None: no penalty


# Three candidates over the flat sheet, terms by hand:
#   0: (0, 0, 0.01), straight down, seen, c = 1 cm:   d 0.01,  phi 1,      kappa 0
#   1: (0.03, 0, 0.002), 45 deg, seen, c = 2.5 mm:     d 0.002, phi cos45,  kappa 0.5
#   2: (-0.03, 0, 0.001), tangential, hidden, c = 0:   d 0.001, phi 0,      kappa 2
CANDS = np.array([[0.0, 0.0, 0.01], [0.03, 0.0, 0.002], [-0.03, 0.0, 0.001]])
APPR = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CLEAR = np.array([0.01, 0.0025, 0.0])
HIDE_2 = box((-0.04, -0.01, 0.3), (-0.02, 0.01, 0.31))  # only over candidate 2's contact
D = np.array([0.01, 0.002, 0.001])
PHI = np.array([1.0, math.sqrt(0.5), 0.0])
KAPPA = np.array([0.0, 0.5, 2.0])


@pytest.mark.parametrize(
    ("weights", "winner"),
    [
        # alpha 100, beta 0.5, gamma 1: s = (-1 + 0.5, -0.2 + 0.3536 - 0.5, -0.1 - 2)
        #                                = (-0.5, -0.3464, -2.1): the 45-degree one wins.
        (ScoringWeights(alpha=100.0, beta=0.5, gamma=1.0, w_theta=0.0), 1),
        # alpha 10, beta 5, gamma 2: s = (-0.1 + 5, -0.02 + 3.5355 - 1, -0.01 - 4)
        #                              = (4.9, 2.5155, -4.01): alignment wins.
        (ScoringWeights(alpha=10.0, beta=5.0, gamma=2.0, w_theta=0.0), 0),
        # alpha 1000, beta 0.1, gamma 0: s = (-10 + 0.1, -2 + 0.0707, -1)
        #                                = (-9.9, -1.9293, -1): distance alone wins.
        (ScoringWeights(alpha=1000.0, beta=0.1, gamma=0.0, w_theta=0.0), 2),
    ],
)
def test_full_score_matches_hand_computation(weights: ScoringWeights, winner: int) -> None:
    terms = score(CANDS, APPR, (HIDE_2,), CLEAR, weights=weights)
    np.testing.assert_allclose(terms.d_min_m, D, rtol=1e-12)
    np.testing.assert_allclose(terms.phi, PHI, atol=1e-15)
    np.testing.assert_array_equal(terms.occlusion, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(terms.kappa, KAPPA, atol=1e-15)
    by_hand = -weights.alpha * D + weights.beta * PHI - weights.gamma * KAPPA
    np.testing.assert_allclose(terms.score, by_hand, rtol=1e-12, atol=1e-12)
    assert best(terms) == winner


def test_default_config_weights_score() -> None:
    settings = load_settings().planning
    w = settings.scoring
    margin = settings.clearance_margin_m
    terms = score(CANDS, APPR, (HIDE_2,), CLEAR, weights=w, margin=margin)
    clear = np.clip((margin - CLEAR) / margin, 0.0, 1.0)
    kappa = np.array([0.0, 0.0, 1.0]) + clear
    np.testing.assert_allclose(terms.score, -w.alpha * D + w.beta * PHI - w.gamma * kappa)


def _terms(score_: list[float], d: list[float]) -> ScoreTerms:
    z = np.zeros(len(score_))
    return ScoreTerms(np.array(d), z.astype(int), z, z, z, z, np.array(score_))


def test_best_tie_breaks_on_d_min_then_index() -> None:
    assert best(_terms([0.1, 0.3, 0.2], [0.0, 0.0, 0.0])) == 1
    assert best(_terms([0.3, 0.3, 0.3], [0.02, 0.01, 0.01])) == 1
    assert best(_terms([0.3, 0.3], [0.01, 0.01])) == 0
    with pytest.raises(ValueError):
        best(_terms([], []))


def test_vectorised_equals_per_candidate_loop() -> None:
    rng = np.random.default_rng(7)
    # A bumpy sheet with random normals-ish, obstacles scattered above it.
    xy = rng.uniform(-0.05, 0.05, (400, 2))
    pts = np.column_stack([xy, 0.01 * np.sin(60 * xy[:, 0]) * np.cos(40 * xy[:, 1])])
    normals = rng.normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    target = BVH.build(pts, 8)
    obstacles = []
    for _ in range(3):
        cloud = rng.uniform(-0.05, 0.05, (50, 3)) * [1.0, 1.0, 0.2] + [0.0, 0.0, 0.2]
        cloud = cloud + [*rng.uniform(-0.05, 0.05, 2), 0.0]
        obstacles.append(BVH.build(cloud, 6).leaf_boxes(0.0))
    cam = np.array([0.02, -0.03, 0.5])
    m = 60
    cands = np.column_stack([rng.uniform(-0.06, 0.06, (m, 2)), rng.uniform(-0.02, 0.03, m)])
    appr = rng.normal(size=(m, 3))
    appr[5] = 0.0
    clear = rng.uniform(-0.002, 0.01, m)
    args = (target, normals, cam, tuple(obstacles))
    vec = score_candidates(cands, appr, *args, clear, W, MARGIN)
    assert 0 < vec.occlusion.sum() < m  # the case exercises both outcomes
    for i in range(m):
        one = score_candidates(
            cands[i : i + 1], appr[i : i + 1], *args, clear[i : i + 1], W, MARGIN
        )
        for name in ("d_min_m", "nearest_index", "phi", "occlusion", "clearance", "kappa", "score"):
            assert getattr(one, name)[0] == getattr(vec, name)[i], (name, i)
    # Occlusion against a brute-force scalar slab test over every box but the contact's leaf.
    lo = np.concatenate([b[0] for b in obstacles] + [target.leaf_min])
    hi = np.concatenate([b[1] for b in obstacles] + [target.leaf_max])
    own_leaf = {
        int(p): leaf
        for leaf in range(len(target.leaf_min))
        for p in target.leaf_indices[target.leaf_offsets[leaf] : target.leaf_offsets[leaf + 1]]
    }
    n_obs = sum(len(b[0]) for b in obstacles)
    for i in range(m):
        p = pts[vec.nearest_index[i]]
        seg = p - cam
        length = np.linalg.norm(seg)
        blocked = False
        for j in range(len(lo)):
            if j == n_obs + own_leaf[int(vec.nearest_index[i])]:
                continue
            hit, t0, _ = ray_aabb(cam, seg / length, lo[j], hi[j])
            blocked |= hit and max(t0, 0.0) < length - 0.002
        assert vec.occlusion[i] == float(blocked), i


def test_empty_candidates() -> None:
    terms = score(np.empty((0, 3)), np.empty((0, 3)), clearance=np.empty(0))
    assert terms.score.shape == (0,)


def test_terms_are_read_only() -> None:
    terms = score([0.0, 0.0, 0.01], [0, 0, -1])
    with pytest.raises(ValueError):
        terms.score[0] = 1.0


@pytest.mark.parametrize(
    "where", ["candidates", "approach", "camera", "clearance", "normals", "box"]
)
def test_nan_input_raises(where: str) -> None:
    cand = np.array([[0.0, 0.0, 0.01]])
    appr = np.array([[0.0, 0.0, -1.0]])
    cam = CAMERA.copy()
    clear = np.array([0.01])
    normals = N_FLAT.copy()
    blocker = box((-0.02, -0.02, 0.4), (0.02, 0.02, 0.5))
    {
        "candidates": cand,
        "approach": appr,
        "camera": cam,
        "clearance": clear,
        "normals": normals,
        "box": blocker[0],
    }[where].flat[0] = np.nan
    with pytest.raises(ValueError):
        score_candidates(cand, appr, BVH_FLAT, normals, cam, (blocker,), clear, W, MARGIN)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"clearance_margin_m": -0.001},
        {"clearance_margin_m": np.nan},
        {"contact_epsilon_m": -1.0},
        {"contact_epsilon_m": np.inf},
    ],
)
def test_bad_scalars_raise(kwargs) -> None:
    call = {"clearance_margin_m": MARGIN, **kwargs}
    with pytest.raises(ValueError):
        score_candidates(
            np.array([[0.0, 0.0, 0.01]]),
            np.array([[0.0, 0.0, -1.0]]),
            BVH_FLAT,
            N_FLAT,
            CAMERA,
            (),
            None,
            W,
            **call,
        )


def test_shape_mismatch_raises() -> None:
    with pytest.raises(ValueError):
        score(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        score([0.0, 0.0, 0.01], [0, 0, -1], clearance=np.zeros(2))
    with pytest.raises(ValueError):
        score([0.0, 0.0, 0.01], [0, 0, -1], normals=N_FLAT[:-1])


def test_curved_target_not_hidden_by_its_own_leaf() -> None:
    # A dome (upper hemisphere, r = 3 cm) seen from above. A contact at 45 degrees lies inside
    # its leaf's box, whose top is several mm above it: that leaf must not count as a blocker.
    polar, azim = np.meshgrid(np.linspace(0, np.pi / 2, 16), np.linspace(0, 2 * np.pi, 48))
    dirs = np.column_stack(
        [
            (np.sin(polar) * np.cos(azim)).ravel(),
            (np.sin(polar) * np.sin(azim)).ravel(),
            np.cos(polar).ravel(),
        ]
    )
    target = BVH.build(0.03 * dirs, 64)
    cand = 0.035 * np.array([[math.sqrt(0.5), 0.0, math.sqrt(0.5)]])
    terms = score(cand, -cand, bvh=target, normals=dirs)
    contact = target.points[terms.nearest_index[0]]
    leaf = next(
        i
        for i in range(len(target.leaf_min))
        if terms.nearest_index[0]
        in target.leaf_indices[target.leaf_offsets[i] : target.leaf_offsets[i + 1]]
    )
    # Counted as an occluder, the own box would block: the segment enters it > 2 mm early.
    seg = contact - CAMERA
    length = float(np.linalg.norm(seg))
    hit, t_enter, _ = ray_aabb(CAMERA, seg / length, target.leaf_min[leaf], target.leaf_max[leaf])
    assert hit
    assert t_enter < length - 0.002
    assert terms.occlusion[0] == 0.0
