"""Preprocessing and region growing on synthetic data with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings
from drivers.types import CameraIntrinsics
from perception import preprocess as pre
from perception import segment
from perception.hand_mask import HandShape, near_hand

K = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)


def test_deprojection_inverts_projection() -> None:
    depth = np.zeros((48, 64), np.float32)
    depth[10:20, 30:40] = 0.5
    pts, pix = pre.deproject(depth[5:25, 20:50], K, 5, 20)
    assert len(pts) == 100
    u = K.fx * pts[:, 0] / pts[:, 2] + K.cx
    v = K.fy * pts[:, 1] / pts[:, 2] + K.cy
    assert np.allclose(v * K.width + u, pix)


def test_workspace_roi_contains_every_projected_point_of_the_box() -> None:
    ws = load_settings(env={}).workspace
    cam_T_hand = np.eye(4)
    cam_T_hand[:3, 3] = [0.0, 0.0, 0.5]
    k = CameraIntrinsics(640, 480, 400.0, 400.0, 319.5, 239.5)
    roi = pre.workspace_roi(k, cam_T_hand, ws)
    assert roi is not None
    v0, v1, u0, u1 = roi
    rng = np.random.default_rng(0)
    p = rng.uniform(ws.crop_min_m, ws.crop_max_m, (2000, 3)) + [0, 0, 0.5]
    u, v = k.fx * p[:, 0] / p[:, 2] + k.cx, k.fy * p[:, 1] / p[:, 2] + k.cy
    inside = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    assert np.all((u[inside] >= u0) & (u[inside] < u1) & (v[inside] >= v0) & (v[inside] < v1))
    # The workspace entirely behind the camera: nothing to see.
    away = np.eye(4)
    away[:3, 3] = [0.0, 0.0, -1.0]
    assert pre.workspace_roi(k, away, ws) is None


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 400), st.floats(0.001, 0.02))
def test_voxelize_keeps_every_pixel_once_and_averages(n: int, voxel: float) -> None:
    rng = np.random.default_rng(n)
    pts = rng.uniform(-0.05, 0.05, (n, 3))
    pix = rng.permutation(10_000)[:n]
    grid = pre.VoxelGrid.over(np.full(3, -0.05), np.full(3, 0.05), voxel)
    vox = pre.voxelize(pts, pts + 1.0, rng.uniform(0, 1, (n, 3)), pix, grid)
    assert sorted(vox.pixels.tolist()) == sorted(pix.tolist())
    keys = np.clip(np.floor((pts + 0.05) / voxel).astype(int), 0, np.asarray(grid.dims) - 1)
    assert len(vox) == len({tuple(k) for k in keys})
    for i in range(len(vox)):
        members = np.isin(pix, vox.pixels[vox.offsets[i] : vox.offsets[i + 1]])
        assert np.allclose(vox.hand[i], pts[members].mean(axis=0))
        assert np.allclose(vox.cam[i], pts[members].mean(axis=0) + 1.0)
        assert np.all(keys[members] == vox.keys[i])
    keep = rng.uniform(size=len(vox)) < 0.5
    sub = vox.subset(keep)
    assert len(sub) == keep.sum()
    expected = [vox.pixels[vox.offsets[i] : vox.offsets[i + 1]] for i in np.flatnonzero(keep)]
    assert sorted(sub.pixels.tolist()) == sorted(
        np.concatenate([np.zeros(0, int), *expected]).tolist()
    )


def test_outlier_removal_drops_isolated_voxels() -> None:
    # A 40 x 40 voxel sheet (a surface) and three stray voxels far from it.
    sheet = np.array([[x, y, 10] for x in range(40) for y in range(40)])
    stray = np.array([[5, 5, 30], [35, 2, 0], [20, 38, 25]])
    keys = np.vstack([sheet, stray])
    grid = pre.VoxelGrid((np.zeros(3)), 0.003, (41, 41, 41))
    flat = grid.flat(keys)
    vox = pre.VoxelCloud(
        keys * 0.003,
        keys * 0.003,
        np.zeros((len(keys), 3)),
        keys,
        flat,
        np.arange(len(keys)),
        np.arange(len(keys) + 1),
    )
    keep = pre.outlier_mask(vox, 8, 2.0, 2)
    assert not keep[-3:].any()
    assert keep[:-3].mean() > 0.95  # the sheet's edges may go, never much of it


def test_region_growing_separates_gaps_and_colours_not_shading() -> None:
    a = np.array([[x, y, 0] for x in range(10) for y in range(10)])
    b = a + [0, 0, 5]  # a plane 5 cells above, beyond radius 1: another spatial cluster
    c = a + [10, 0, 0]  # touching a, another colour: same cluster, not grown into
    d = a + [0, 10, 0]  # touching a, the same hue, darker: grown into
    keys = np.vstack([a, b, c, d])
    orange = np.array([0.85, 0.35, 0.2])
    colour = np.vstack(
        [
            np.tile(orange, (100, 1)),
            np.tile(orange, (100, 1)),
            np.tile([0.2, 0.45, 0.85], (100, 1)),
            np.tile(orange * 0.5, (100, 1)),
        ]
    )
    clusters = segment.components(keys, 1)
    assert clusters[0] == clusters[200] == clusters[300] != clusters[100]
    region = segment.seeded_region_grow(keys, colour, 0, 1, 0.06, clusters == clusters[0])
    assert region[:100].all() and region[300:].all()
    assert not region[100:300].any()


def test_region_growth_compares_with_the_region_mean_not_the_neighbour() -> None:
    # A row of voxels whose colour drifts about 0.025 per step from orange toward blue: every
    # neighbour pair is within the threshold (0.06), the far end is far from the region's mean.
    n = 25
    keys = np.array([[x, 0, 0] for x in range(n)])
    start, end = np.array([0.85, 0.35, 0.2]), np.array([0.2, 0.45, 0.85])
    colour = np.array([start + (end - start) * k / (n - 1) for k in range(n)])
    steps = np.linalg.norm(np.diff(segment.chromaticity(colour), axis=0), axis=1)
    assert steps.max() < 0.06
    region = segment.seeded_region_grow(keys, colour, 0, 1, 0.06, np.ones(n, bool))
    assert region[:2].all() and not region[-1]


def test_small_fragments_join_the_one_region_they_border() -> None:
    keys = np.array([[x, y, 0] for x in range(10) for y in range(10)])
    labels = np.zeros(100, dtype=np.int64)
    labels[44] = 1  # a one-voxel highlight inside region 0
    out = segment.absorb_fragments(labels, keys, 1, 5)
    assert np.all(out == 0)


def test_near_hand_matches_capsule_and_box_distances() -> None:
    shape = HandShape(
        np.array([[0.0, 0.0, 0.0]]),
        np.array([[0.0, 0.0, 0.1]]),
        np.array([0.01]),
        np.eye(4)[None],
        np.array([[0.02, 0.02, 0.005]]),
    )
    pts = np.array(
        [
            [0.0, 0.012, 0.05],
            [0.0, 0.02, 0.05],
            [0.0, 0.0, 0.112],
            [0.018, 0.018, -0.004],
            [0.03, 0.0, 0.0],
        ]
    )
    assert near_hand(pts, shape, 0.003).tolist() == [True, False, True, True, False]


def _capsule_distance_by_fcl(q: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> float:
    """A point's distance to a capsule's surface (negative inside), from FCL: the capsule is
    FCL's, centred and along its local z, posed between a and b."""
    import fcl

    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    capsule = fcl.CollisionObject(fcl.Capsule(r, length), fcl.Transform(rot, (a + b) / 2))
    point = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(q))
    # A point inside comes back as 0 or less: below the margin either way.
    return float(fcl.distance(capsule, point, fcl.DistanceRequest(), fcl.DistanceResult()))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_near_hand_agrees_with_fcl_on_random_capsules(seed: int) -> None:
    """Several capsules at once (the O7 has 35), against FCL's point-to-capsule distance;
    points within 0.1 mm of the margin are left out (FCL's own tolerance)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 8))
    a = rng.uniform(-0.05, 0.05, (n, 3))
    b = a + rng.uniform(0.005, 0.04, (n, 1)) * _unit_rows(rng.normal(size=(n, 3)))
    radii = rng.uniform(0.003, 0.012, n)
    shape = HandShape(a, b, radii, np.zeros((0, 4, 4)), np.zeros((0, 3)))
    margin = 0.003
    pts = rng.uniform(-0.08, 0.08, (300, 3))
    got = near_hand(pts, shape, margin)
    for q, hit in zip(pts, got, strict=True):
        d = min(_capsule_distance_by_fcl(q, a[i], b[i], radii[i]) for i in range(n))
        if abs(d - margin) > 1e-4:
            assert hit == (d <= margin), (q, d)


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4))
def test_deprojecting_into_the_box_keeps_exactly_the_points_inside_it(
    seed: int, stride: int
) -> None:
    """Against the plain deprojection moved into the hand frame by the matrix and cut by
    the box there."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 0.9, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
    lo, hi = np.array([-0.2, -0.25, -0.3]), np.array([0.3, 0.2, 0.25])
    crop = depth[5:40, 3:60]
    cam, hand, pix = pre.deproject_in_box(crop[::stride, ::stride], K, 5, 3, stride, T, lo, hi)
    ref_cam, ref_pix = pre.deproject(crop, K, 5, 3, stride)
    ref_hand = ref_cam @ T[:3, :3].T + T[:3, 3]
    # Points within a rounding error of a face may fall either way.
    margin = np.minimum(np.abs(ref_hand - lo), np.abs(ref_hand - hi)).min(axis=1) > 1e-12
    inside = np.all((ref_hand >= lo) & (ref_hand <= hi), axis=1)
    got = np.isin(ref_pix, pix)
    assert np.array_equal(got[margin], inside[margin])
    keep = np.searchsorted(ref_pix, pix)  # pixels come out in the same (row-major) order
    assert np.allclose(cam, ref_cam[keep], atol=1e-12)
    assert np.allclose(hand, ref_hand[keep], atol=1e-12)


@pytest.mark.parametrize("stride", [1, 2, 3, 4])
def test_the_bilateral_filter_smooths_a_noisy_plane_and_keeps_a_step(stride: int) -> None:
    """Against the truth the image was drawn from: a tilted plane with 2 mm of noise and a
    5 cm step, sampled every stride-th pixel as the pipeline samples it. The noise drops
    and the step stays a step (no pixel ends up between its two sides)."""
    params = load_settings(env={}).for_perception().params
    rng = np.random.default_rng(stride)
    v, u = np.mgrid[0:240, 0:320]
    truth = 0.4 + 0.0004 * u + 0.0002 * v + np.where(u >= 160, 0.05, 0.0)
    noisy = (truth + rng.normal(0.0, 0.002, truth.shape)).astype(np.float32)
    noisy[rng.random(truth.shape) < 0.05] = 0.0  # dropouts stay dropouts
    sampled, true_s = noisy[::stride, ::stride], truth[::stride, ::stride]
    out = pre.bilateral(sampled, params, stride)
    assert np.array_equal(out > 0, sampled > 0)
    valid = sampled > 0
    before = np.std((sampled - true_s)[valid])
    after = np.std((out - true_s)[valid])
    assert after < 0.8 * before, (before, after)
    err = np.abs(out - true_s)[valid]
    assert err.max() < 0.02  # a pixel pulled halfway across the step would be 25 mm off


def _unit_normal(rng: np.random.Generator) -> np.ndarray:
    n = rng.normal(size=3)
    return n / np.linalg.norm(n)


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.5, 0.95), st.integers(500, 8000))
def test_the_support_plane_is_found_through_objects_and_noise(
    seed: int, share: float, n: int
) -> None:
    """Against the plane the points were drawn from: a 40 cm table with 1 mm of noise,
    `share` of the cloud (the pipeline's clouds hold 2500-9000 voxels, mostly table), the rest
    object points 1-10 cm above it. The normal is found within
    1 deg (oriented toward the camera at the origin), the offset within 1 mm, and the inlier
    mask holds the table's points and no object point."""
    params = load_settings(env={}).for_perception().params
    rng = np.random.default_rng(seed)
    normal = _unit_normal(rng)
    if normal[2] > 0:  # the camera (origin) on the free side: the table lies ahead of it
        normal = -normal
    centre = -0.6 * normal  # the table's nearest point, 60 cm from the camera
    a, b = _basis(normal)
    k = max(50, int(share * n))
    s, t = rng.uniform(-0.2, 0.2, (2, k))
    table = centre + np.outer(s, a) + np.outer(t, b) + np.outer(rng.normal(0, 0.001, k), normal)
    s, t = rng.uniform(-0.05, 0.05, (2, n - k))
    above = rng.uniform(0.01, 0.10, n - k)  # toward the camera
    objects = centre + np.outer(s, a) + np.outer(t, b) + np.outer(above, normal)
    order = rng.permutation(n)
    pts = np.concatenate([table, objects])[order]
    is_table = order < len(table)
    plane, mask = pre.support_plane(pts, params)
    assert plane is not None
    assert np.degrees(np.arccos(min(1.0, float(plane.normal @ normal)))) < 1.0
    assert abs(plane.offset - float(-normal @ centre)) < 0.001
    assert plane.inliers == int(mask.sum())
    assert not np.any(mask & ~is_table)
    # 1 mm noise against the 4 mm band: all but the rare 4-sigma point are inliers.
    assert mask[is_table].mean() > 0.99


def test_the_support_plane_is_the_same_under_concurrent_load() -> None:
    """The same cloud gives the same plane and mask, bit for bit, however many copies run at
    once. A guard against a threaded RANSAC coming back: open3d's `segment_plane` failed this
    test, and a seeded trial could then end differently."""
    from concurrent.futures import ThreadPoolExecutor

    params = load_settings(env={}).for_perception().params
    rng = np.random.default_rng(7)
    n = 4000
    table = np.c_[rng.uniform(-0.2, 0.2, (n, 2)), 0.5 + rng.normal(0, 0.002, n)]
    box = np.c_[rng.uniform(-0.03, 0.03, (800, 2)), rng.uniform(0.4, 0.49, 800)]
    pts = np.concatenate([table, box])
    first, mask = pre.support_plane(pts, params)
    assert first is not None
    with ThreadPoolExecutor(4) as pool:
        runs = list(pool.map(lambda _: pre.support_plane(pts, params), range(16)))
    for plane, m in runs:
        assert plane is not None
        assert np.array_equal(plane.normal, first.normal) and plane.offset == first.offset
        assert np.array_equal(m, mask)


def test_no_support_plane_in_too_few_collinear_or_small_clouds() -> None:
    params = load_settings(env={}).for_perception().params
    rng = np.random.default_rng(3)
    none_of = [
        rng.uniform(-0.2, 0.2, (49, 3)),  # too few points
        np.outer(np.linspace(0, 0.3, 500), [1.0, 2.0, 3.0]) + [0, 0, 0.5],  # a line
        # a plane, but an object's face: 10 cm across, below plane_min_extent_m
        np.c_[rng.uniform(-0.05, 0.05, (500, 2)), np.full(500, 0.5)],
        # scattered points: no plane holds 50 of them within plane_distance_m
        rng.uniform(-0.5, 0.5, (300, 3)),
    ]
    for pts in none_of:
        plane, mask = pre.support_plane(pts, params)
        assert plane is None
        assert mask.shape == (len(pts),) and not mask.any()
