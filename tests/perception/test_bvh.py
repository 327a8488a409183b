"""The BVH of AABBs (perception/bvh.py): its point queries against a numpy brute force (the
same arithmetic, so distances agree bit for bit) and scipy's cKDTree (an independent
reference), its structure (leaves partition the points, tight boxes, median splits), the slab
test (eq. 20) in its corner cases, the box overlap test and inflation (eq. 21)."""

from __future__ import annotations

import inspect
import warnings
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from perception import bvh as bvh_module
from perception.bvh import BVH, aabb_overlap_batch, ray_aabb, ray_aabb_batch
from perception.types import AABB

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = ("random", "equal", "collinear", "coplanar", "duplicates", "grid", "clusters")
SCALES = (1e-6, 1e-3, 1.0, 1e3, 1e6)


def make_cloud(kind: str, n: int, scale: float, seed: int) -> np.ndarray:
    """Clouds that break naive trees: all points equal, on a line, on a plane, repeated,
    on an integer grid (many exact distance ties), in tight far-apart clusters."""
    rng = np.random.default_rng(seed)
    offset = rng.normal(0, 3, 3) * scale
    if kind == "random":
        p = rng.normal(0, 1, (n, 3))
    elif kind == "equal":
        p = np.repeat(rng.normal(0, 1, (1, 3)), n, axis=0)
    elif kind == "collinear":
        p = rng.normal(0, 1, (n, 1)) * rng.normal(0, 1, (1, 3))
    elif kind == "coplanar":
        basis = rng.normal(0, 1, (2, 3))
        p = rng.normal(0, 1, (n, 2)) @ basis
    elif kind == "duplicates":
        base = rng.normal(0, 1, (max(1, n // 4), 3))
        p = base[rng.integers(0, len(base), n)]
    elif kind == "grid":
        p = rng.integers(-3, 4, (n, 3)).astype(float)
    else:  # clusters
        centres = rng.normal(0, 50, (3, 3))
        p = centres[rng.integers(0, 3, n)] + rng.normal(0, 0.01, (n, 3))
    return p * scale + offset


def make_queries(points: np.ndarray, m: int, seed: int) -> np.ndarray:
    """Queries near the cloud, exactly on points, and far away."""
    rng = np.random.default_rng(seed + 1)
    span = float(np.ptp(points, axis=0).max()) or float(np.abs(points).max()) or 1.0
    near = points[rng.integers(0, len(points), m)] + rng.normal(0, 0.1 * span, (m, 3))
    on = points[rng.integers(0, len(points), max(1, m // 4))]
    far = points.mean(axis=0) + rng.normal(0, 10 * span, (max(1, m // 8), 3))
    return np.concatenate([near, on, far])


def brute_d2(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(M, N) squared distances, (p - q) per axis squared and summed x, y, z: the definition."""
    d = points[None, :, :] - queries[:, None, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


CLOUDS = st.tuples(
    st.sampled_from(KINDS),
    st.integers(1, 300),
    st.sampled_from(SCALES),
    st.integers(0, 2**31 - 1),
    st.integers(1, 20),
)


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    # "IEEE-safe, no warnings": any RuntimeWarning (division by zero, invalid, overflow)
    # from the code under test fails the test.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# ----------------------------------------------------------------------------------------------
# Point queries.


@FAST
@given(CLOUDS)
def test_nearest_matches_brute_force_and_ckdtree(cloud: tuple) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    q = make_queries(p, 40, seed)
    tree = BVH.build(p, leaf_size)
    idx, dist = tree.nearest_batch(q)
    d2 = brute_d2(p, q)
    best = np.sqrt(d2.min(axis=1))
    # Eq. 18 exactly: the same distance as the brute force, and it is the returned point's.
    np.testing.assert_array_equal(dist, best)
    np.testing.assert_array_equal(np.sqrt(d2[np.arange(len(q)), idx]), dist)
    ref, _ = cKDTree(p).query(q)
    np.testing.assert_allclose(dist, ref, rtol=1e-12, atol=0)
    i0, d0 = tree.nearest(q[0])
    assert isinstance(i0, int) and isinstance(d0, float)
    assert d0 == dist[0]


@FAST
@given(CLOUDS, st.integers(1, 40))
def test_knn_matches_brute_force_and_ckdtree(cloud: tuple, k: int) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    q = make_queries(p, 24, seed)
    tree = BVH.build(p, leaf_size)
    idx, dist = tree.knn_batch(q, k)
    kk = min(k, n)  # k > N truncates to all the points
    assert idx.shape == dist.shape == (len(q), kk)
    d2 = brute_d2(p, q)
    want = np.sqrt(np.sort(d2, axis=1)[:, :kk])
    np.testing.assert_array_equal(dist, want)
    assert np.all(np.diff(dist, axis=1) >= 0)
    np.testing.assert_array_equal(np.sqrt(np.take_along_axis(d2, idx, axis=1)), dist)
    assert all(len(set(row)) == kk for row in idx.tolist())  # no point twice
    ref, _ = cKDTree(p).query(q, kk)
    np.testing.assert_allclose(dist, np.asarray(ref).reshape(len(q), kk), rtol=1e-12, atol=0)
    i0, d0 = tree.knn(q[0], k)
    np.testing.assert_array_equal(d0, dist[0])
    assert i0.shape == (kk,)


@FAST
@given(CLOUDS, st.floats(0.0, 3.0))
def test_within_radius_matches_brute_force(cloud: tuple, frac: float) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    q = make_queries(p, 24, seed)
    tree = BVH.build(p, leaf_size)
    span = float(np.ptp(p, axis=0).max()) or scale
    r = frac * span / 2
    got = tree.within_radius_batch(q, r)
    want = [np.flatnonzero(row) for row in np.sqrt(brute_d2(p, q)) <= r]
    assert len(got) == len(q)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)  # sorted, closed ball, the distance itself
    idx, offsets = tree.within_radius_csr(q, r)
    assert offsets[0] == 0 and offsets[-1] == len(idx)
    np.testing.assert_array_equal(tree.within_radius(q[0], r), want[0])
    if kind in ("random", "clusters"):  # no exact boundary ties: cKDTree agrees too
        ref = cKDTree(p).query_ball_point(q, r)
        for g, w in zip(got, ref, strict=True):
            np.testing.assert_array_equal(g, np.sort(w))


def test_deep_tree_on_an_object_sized_cloud() -> None:
    # A cloud as perception makes them (a cylinder's side, metres) and a deep tree, with
    # fingertip-like queries near the surface: all three queries agree with cKDTree.
    rng = np.random.default_rng(7)
    theta, z = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0, 0.1, 6000)
    p = np.stack([0.03 * np.cos(theta), 0.03 * np.sin(theta), z], 1)
    q = p[rng.integers(0, 6000, 500)] + rng.normal(0, 0.01, (500, 3))
    tree, ref = BVH.build(p), cKDTree(p)
    assert tree.depth >= 8
    _, dist = tree.nearest_batch(q)
    np.testing.assert_allclose(dist, ref.query(q)[0], rtol=1e-12, atol=0)
    _, dk = tree.knn_batch(q, 12)
    np.testing.assert_allclose(dk, ref.query(q, 12)[0], rtol=1e-12, atol=0)
    balls = tree.within_radius_batch(q, 0.008)
    for got, want in zip(balls, ref.query_ball_point(q, 0.008), strict=True):
        np.testing.assert_array_equal(got, np.sort(want))


def test_grid_points_exactly_on_the_radius_are_inside() -> None:
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3], [1, 1, 1]])
    tree = BVH.build(p, 1)
    np.testing.assert_array_equal(tree.within_radius(np.zeros(3), 1.0), [0, 1])
    np.testing.assert_array_equal(tree.within_radius(np.zeros(3), 0.0), [0])
    np.testing.assert_array_equal(tree.within_radius(np.zeros(3), 3.0), [0, 1, 2, 3, 4])


def test_single_point_and_identical_points() -> None:
    one = BVH.build(np.array([[1.0, 2.0, 3.0]]))
    assert one.n_leaves == 1 and one.depth == 0
    assert one.nearest(np.array([1.0, 2.0, 4.0])) == (0, 1.0)
    idx, dist = one.knn(np.zeros(3), 5)
    np.testing.assert_array_equal(idx, [0])
    assert dist[0] == pytest.approx(np.sqrt(14.0))
    np.testing.assert_array_equal(one.within_radius(np.zeros(3), 10.0), [0])
    same = BVH.build(np.ones((100, 3)), 4)
    assert same.n_leaves >= 25
    assert np.all(same.leaf_min == 1.0) and np.all(same.leaf_max == 1.0)
    idx, dist = same.knn(np.zeros(3), 7)
    assert len(set(idx.tolist())) == 7 and np.all(dist == np.sqrt(3.0))
    np.testing.assert_array_equal(same.within_radius(np.ones(3), 0.0), np.arange(100))


def test_empty_query_batches() -> None:
    tree = BVH.build(np.random.default_rng(0).normal(size=(50, 3)))
    idx, dist = tree.nearest_batch(np.empty((0, 3)))
    assert idx.shape == dist.shape == (0,)
    idx, dist = tree.knn_batch(np.empty((0, 3)), 3)
    assert idx.shape == dist.shape == (0, 3)
    assert tree.within_radius_batch(np.empty((0, 3)), 1.0) == []


def test_bad_input_is_refused() -> None:
    p = np.random.default_rng(0).normal(size=(20, 3))
    with pytest.raises(ValueError, match="at least one point"):
        BVH.build(np.empty((0, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        BVH.build(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        BVH.build(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="leaf_size"):
        BVH.build(p, 0)
    with pytest.raises(TypeError, match="leaf_size"):
        BVH.build(p, 2.5)  # type: ignore[arg-type]
    tree = BVH.build(p)
    with pytest.raises(ValueError, match="k must be >= 1"):
        tree.knn_batch(p, 0)
    with pytest.raises(TypeError, match="k must be an int"):
        tree.knn(p[0], 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="radius_m"):
        tree.within_radius(p[0], -1.0)
    with pytest.raises(ValueError, match="finite"):
        tree.nearest(np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"\(3,\)"):
        tree.nearest(np.zeros(2))


def test_own_tree_not_a_wrapper() -> None:
    # The BVH is graspd's own (the brief): no scipy or open3d spatial index behind it.
    src = inspect.getsource(bvh_module)
    assert "scipy" not in src and "open3d" not in src and "KDTree" not in src


# ----------------------------------------------------------------------------------------------
# Structure.


@FAST
@given(CLOUDS)
def test_leaves_partition_the_points_with_tight_boxes(cloud: tuple) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    tree = BVH.build(p, leaf_size)
    np.testing.assert_array_equal(np.sort(tree.leaf_indices), np.arange(n))  # exactly once
    sizes = np.diff(tree.leaf_offsets)
    assert tree.leaf_offsets[0] == 0 and tree.leaf_offsets[-1] == n
    assert np.all(sizes >= 1) and np.all(sizes <= leaf_size)
    for i in range(tree.n_leaves):
        pts = p[tree.leaf(i)]
        # Tight: exactly the extrema of its points (eqs. 2-4), so it contains them.
        np.testing.assert_array_equal(tree.leaf_min[i], pts.min(axis=0))
        np.testing.assert_array_equal(tree.leaf_max[i], pts.max(axis=0))
        assert np.all(tree.leaf_aabb(i).contains(pts))
        node = tree.leaf_node[i]
        assert tree.node_leaf[node] == i
        assert tuple(tree.node_range[node]) == (tree.leaf_offsets[i], tree.leaf_offsets[i + 1])
    np.testing.assert_array_equal(tree.aabb.min, p.min(axis=0))
    np.testing.assert_array_equal(tree.aabb.max, p.max(axis=0))


@FAST
@given(CLOUDS)
def test_inner_nodes_are_median_splits_along_the_longest_axis(cloud: tuple) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    tree = BVH.build(p, leaf_size)
    assert tree.node_range[0].tolist() == [0, n]
    for node in range(tree.n_nodes):
        s, e = tree.node_range[node]
        pts = p[tree.leaf_indices[s:e]]
        np.testing.assert_array_equal(tree.node_min[node], pts.min(axis=0))
        np.testing.assert_array_equal(tree.node_max[node], pts.max(axis=0))
        left, right = tree.node_children[node]
        if left < 0:
            assert right < 0 and tree.node_leaf[node] >= 0 and e - s <= leaf_size
            continue
        assert e - s > leaf_size and tree.node_leaf[node] == -1
        (ls, le), (rs, re) = tree.node_range[left], tree.node_range[right]
        assert (ls, le, re) == (s, rs, e)  # the children split the parent's slice
        assert abs((le - ls) - (re - rs)) <= 1  # at the median
        axis = int(np.argmax(tree.node_max[node] - tree.node_min[node]))
        assert tree.node_max[left, axis] <= tree.node_min[right, axis]  # along the longest axis
    assert tree.depth <= int(np.ceil(np.log2(max(n / leaf_size, 1)))) + 1


def test_arrays_are_read_only() -> None:
    tree = BVH.build(np.random.default_rng(1).normal(size=(64, 3)))
    with pytest.raises(ValueError):
        tree.leaf_min[0, 0] = 5.0
    with pytest.raises(ValueError):
        tree.points[0, 0] = 5.0


@FAST
@given(CLOUDS, st.floats(0.0, 0.05))
def test_leaf_boxes_inflate_every_half_extent_by_r(cloud: tuple, r: float) -> None:
    kind, n, scale, seed, leaf_size = cloud
    tree = BVH.build(make_cloud(kind, n, scale, seed), leaf_size)
    lo, hi = tree.leaf_boxes(r)
    np.testing.assert_array_equal(lo, tree.leaf_min - r)
    np.testing.assert_array_equal(hi, tree.leaf_max + r)
    h = (tree.leaf_max - tree.leaf_min) / 2
    # Eq. 21, h' = h + r 1, with the centres unchanged (up to rounding at the cloud's scale).
    tol = 8 * np.finfo(float).eps * (np.abs(tree.leaf_min).max() + np.abs(tree.leaf_max).max())
    np.testing.assert_allclose((hi - lo) / 2, h + r, rtol=0, atol=tol + 1e-15)
    np.testing.assert_allclose((hi + lo) / 2, (tree.leaf_max + tree.leaf_min) / 2, atol=tol)
    box = tree.leaf_aabb(0).inflated(r)
    np.testing.assert_array_equal(box.min, lo[0])
    np.testing.assert_array_equal(box.max, hi[0])
    np.testing.assert_array_equal(tree.leaf_boxes()[0], tree.leaf_min)
    with pytest.raises(ValueError):
        tree.leaf_boxes(-0.01)


# ----------------------------------------------------------------------------------------------
# The slab test (eq. 20).

BOX = (np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0]))


@pytest.mark.parametrize(
    ("origin", "direction", "hit", "t_enter", "t_exit"),
    [
        # Axis-aligned rays through the box, and from the far side.
        ([-1, 1, 1], [1, 0, 0], True, 1.0, 2.0),
        ([2, 1, 1], [-1, 0, 0], True, 1.0, 2.0),
        ([0.5, 1, -2], [0, 0, 2], True, 1.0, 2.5),
        # Starting inside: t_enter < 0 <= t_exit.
        ([0.5, 1, 1], [1, 0, 0], True, -0.5, 0.5),
        # Pointing away: the whole interval is behind the origin, t_exit < 0.
        ([-1, 1, 1], [-1, 0, 0], False, -2.0, -1.0),
        ([0.5, 1, 5], [0, 0, 1], False, -5.0, -2.0),
        # Parallel to the x slab, origin outside it: miss whatever the other axes say.
        ([1.5, -1, 1], [0, 1, 0], False, np.inf, -np.inf),
        ([-0.1, -1, -1], [0, 1, 1], False, np.inf, -np.inf),
        # Parallel, origin inside the slab (and on its bounds: the box is closed).
        ([0.5, -1, 1], [0, 1, 0], True, 1.0, 3.0),
        ([1.0, -1, 1], [0, 1, 0], True, 1.0, 3.0),
        ([0.0, -1, 3.0], [0, 1, 0], True, 1.0, 3.0),
        # -0.0 components are parallel too.
        ([0.5, -1, 1], [-0.0, 1, -0.0], True, 1.0, 3.0),
        ([1.5, -1, 1], [-0.0, 1, 0.0], False, np.inf, -np.inf),
        # Grazing an edge and a corner: t_enter == t_exit still hits.
        ([0, 1, -1], [1, 0, 1], True, 1.0, 1.0),
        ([0, 3, 2], [1, -1, 1], True, 1.0, 1.0),
        # Diagonal miss.
        ([-1, 3, 0.5], [1, 0, 0.25], False, 1.0, -1.0),
        # Origin on a face, pointing out: touches at t = 0.
        ([1.0, 1, 1], [1, 0, 0], True, -1.0, 0.0),
    ],
)
def test_ray_aabb_cases(
    origin: list, direction: list, hit: bool, t_enter: float, t_exit: float
) -> None:
    got = ray_aabb(np.array(origin, float), np.array(direction, float), *BOX)
    assert got[0] is hit
    if hit or np.isinf(t_enter):
        assert got[1:] == (t_enter, t_exit)
    else:
        assert got[1] > got[2] or got[2] < 0


def test_ray_aabb_tiny_direction_overflows_quietly() -> None:
    # 1e-320 / ... would overflow in a naive 1/d; it must be a clean +-inf limit.
    hit, t0, t1 = ray_aabb(np.array([0.5, 1, -1.0]), np.array([1e-320, 0, 1.0]), *BOX)
    assert hit and (t0, t1) == (1.0, 4.0)
    hit, _, _ = ray_aabb(np.array([0.5, 1, -1.0]), np.array([1e-320, 0, 1e-320]), *BOX)
    assert hit  # moves by 5e-321 per unit t along x: inside x for an astronomically long time


def test_ray_aabb_refuses_zero_direction_and_inverted_box() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        ray_aabb(np.zeros(3), np.array([0.0, -0.0, 0.0]), *BOX)
    with pytest.raises(ValueError, match="min > max"):
        ray_aabb(np.zeros(3), np.ones(3), np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="non-zero"):
        ray_aabb_batch(
            np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 0, 0]]), *[b[None] for b in BOX]
        )
    # In a batch an inverted (empty) box is simply never hit.
    hit, _, _ = ray_aabb_batch(np.zeros((1, 3)), np.ones((1, 3)), np.ones((1, 3)), np.zeros((1, 3)))
    assert not hit[0, 0]


def exact_slab(o, d, lo, hi) -> tuple[bool, Fraction | float, Fraction | float]:
    """The slab test in exact rational arithmetic, as the reference."""
    t_enter: Fraction | float = -np.inf
    t_exit: Fraction | float = np.inf
    for a in range(3):
        if d[a] == 0:
            if not lo[a] <= o[a] <= hi[a]:
                return False, np.inf, -np.inf
            continue
        t1 = (Fraction(lo[a]) - Fraction(o[a])) / Fraction(d[a])
        t2 = (Fraction(hi[a]) - Fraction(o[a])) / Fraction(d[a])
        t_enter = max(t_enter, min(t1, t2))
        t_exit = min(t_exit, max(t1, t2))
    return bool(t_enter <= t_exit and t_exit >= 0), t_enter, t_exit


# Power-of-two direction components make every division exact, so the float slab test must
# agree with the exact one bit for bit, touching cases included.
COMPONENT = st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 0.25, -4.0])
COORD = st.integers(-6, 6).map(float)
VEC = st.tuples(COORD, COORD, COORD)


@settings(max_examples=300, deadline=None)
@given(VEC, st.tuples(COMPONENT, COMPONENT, COMPONENT), VEC, VEC)
def test_ray_aabb_matches_exact_arithmetic(o, d, c1, c2) -> None:
    if not any(x != 0 for x in d):
        return
    lo, hi = np.minimum(c1, c2), np.maximum(c1, c2)
    hit, t0, t1 = ray_aabb(np.array(o), np.array(d), lo, hi)
    want_hit, w0, w1 = exact_slab(o, d, lo, hi)
    assert hit == want_hit
    if want_hit:
        assert (t0, t1) == (float(w0), float(w1))


@FAST
@given(st.integers(0, 2**31 - 1))
def test_ray_aabb_batch_equals_single_and_tree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = make_cloud("random", 200, 1.0, seed)
    tree = BVH.build(p, 8)
    origins = rng.normal(0, 4, (12, 3))
    directions = rng.normal(0, 1, (12, 3))
    directions[::3, rng.integers(0, 3)] = 0.0  # some parallel components
    directions[1::4, rng.integers(0, 3)] = -0.0
    origins[::5] = p[rng.integers(0, 200, len(origins[::5]))]  # some start inside a leaf
    hit, t0, t1 = ray_aabb_batch(origins, directions, tree.leaf_min, tree.leaf_max)
    for i in range(len(origins)):
        for b in (0, tree.n_leaves - 1):
            single = ray_aabb(origins[i], directions[i], tree.leaf_min[b], tree.leaf_max[b])
            assert single[0] == hit[i, b]
            if single[0]:
                assert single[1:] == (t0[i, b], t1[i, b])
        got = tree.ray_hits(origins[i], directions[i])
        want = np.flatnonzero(hit[i])
        np.testing.assert_array_equal(np.sort(got), want)
        assert np.all(np.diff(t0[i, got]) >= 0)  # nearest entry first
        seg = tree.ray_hits(origins[i], directions[i], t_max=1.0)
        np.testing.assert_array_equal(
            np.sort(seg), np.flatnonzero(hit[i] & (np.maximum(t0[i], 0.0) <= 1.0))
        )


# ----------------------------------------------------------------------------------------------
# AABB-AABB overlap.


@FAST
@given(st.integers(0, 2**31 - 1), st.sampled_from([1e-3, 1.0, 1e3]))
def test_aabb_overlap_batch_matches_pairwise(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    # Integer-ish corners make touching boxes (|c_A - c_B| == h_A + h_B) common.
    a = rng.integers(-4, 5, (15, 2, 3)).astype(float) * scale
    b = rng.integers(-4, 5, (11, 2, 3)).astype(float) * scale
    a_lo, a_hi = a.min(axis=1), a.max(axis=1)
    b_lo, b_hi = b.min(axis=1), b.max(axis=1)
    got = aabb_overlap_batch(a_lo, a_hi, b_lo, b_hi)
    assert got.shape == (15, 11)
    for i in range(15):
        for j in range(11):
            box_a, box_b = AABB(a_lo[i], a_hi[i]), AABB(b_lo[j], b_hi[j])
            assert got[i, j] == box_a.overlaps(box_b)
            interval = bool(np.all((a_lo[i] <= b_hi[j]) & (b_lo[j] <= a_hi[i])))
            assert got[i, j] == interval  # exact here: the corners are representable


@FAST
@given(CLOUDS, st.floats(0.0, 0.2), st.integers(0, 2**31 - 1))
def test_overlapping_leaves_matches_brute_force(cloud: tuple, r: float, box_seed: int) -> None:
    kind, n, scale, seed, leaf_size = cloud
    p = make_cloud(kind, n, scale, seed)
    tree = BVH.build(p, leaf_size)
    rng = np.random.default_rng(box_seed)
    centre = p[rng.integers(0, n)] + rng.normal(0, 0.2 * scale, 3)
    half = np.abs(rng.normal(0, 0.3 * scale, 3))
    box = AABB(centre - half, centre + half)
    lo, hi = tree.leaf_boxes(r * scale)
    want = np.flatnonzero(aabb_overlap_batch(lo, hi, box.min[None], box.max[None])[:, 0])
    np.testing.assert_array_equal(tree.overlapping_leaves(box, r * scale), want)
    # A leaf's own box always overlaps itself.
    assert 0 in tree.overlapping_leaves(tree.leaf_aabb(0))
