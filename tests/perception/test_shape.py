"""perception.shape against answers that geometry gives without the code: volumes of solids,
the AABB formulas (eqs. 2-10), the axes of anisotropic Gaussians, the normals of planes and
spheres, and primitives fitted to synthetic ONE-SIDED views.

A one-sided view keeps only the surface a point camera can see: for a convex solid, the
points whose outward normal n satisfies n . (camera - p) > 0 (back faces are culled, nothing
else occludes). Objects stand on a table at z = 0 (their bottom is hidden) unless a test turns
them freely in space. Sizes are grasp-sized: radius 15-45 mm, height 40-150 mm, box sides
30-120 mm. Noise, where a test adds it, is 1 mm isotropic Gaussian on every coordinate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from perception.shape import (
    FitError,
    estimate_normals,
    eta_empty,
    fit_best,
    fit_box,
    fit_cylinder,
    fit_sphere,
    hull_volume,
    principal_axes,
)
from perception.types import AABB

UP = np.array([0.0, 0.0, 1.0])
MM = 1e-3
NOISE_M = 1e-3
SURFACE_SAMPLES = 5000  # over the whole surface; a one-sided view keeps about half

SEEDS = st.integers(0, 2**32 - 1)
RADII = st.floats(0.015, 0.045)
HEIGHTS = st.floats(0.04, 0.15)
SIDES = st.tuples(*[st.floats(0.03, 0.12)] * 3)
ANGLES = st.floats(0.0, 2.0 * math.pi)
ELEVATIONS_DEG = st.floats(-10.0, 70.0)
DISTANCES = st.floats(0.2, 0.5)

FIT = settings(max_examples=25, deadline=None, database=None)
HINT_DEG = 1e-6  # a hinted axis is kept: off by rounding only
# What a fit must recover: on clean views the centre to 1 mm and sizes to 2 mm; with 1 mm
# noise the centre to 4 mm and sizes to 8 mm (an end seen only as an edge or rim is the
# extreme point, some 2-4 noise sigmas long, and a size may have two such ends; a short,
# wide can seen steeply from close by shows little side). Typical errors are far smaller:
# the worst cases over many poses are what these bound.
CLEAN_CENTRE, CLEAN_SIZE = 1 * MM, 2 * MM
NOISY_CENTRE, NOISY_SIZE = 4 * MM, 8 * MM
NOISY_RADIUS = 2.5 * MM


# --------------------------------------------------------------------------------------------
# Synthetic one-sided views


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def camera(target: np.ndarray, azimuth: float, elevation_deg: float, distance: float):
    el = math.radians(elevation_deg)
    return target + distance * np.array(
        [math.cos(el) * math.cos(azimuth), math.cos(el) * math.sin(azimuth), math.sin(el)]
    )


def sphere_view(c: np.ndarray, r: float, view: np.ndarray, rng: np.random.Generator):
    d = unit(rng.normal(size=(SURFACE_SAMPLES, 3)))
    p = c + r * d
    return p[np.einsum("ij,ij->i", d, view - p) > 0]


def cylinder_view(
    base: np.ndarray,
    axis: np.ndarray,
    r: float,
    h: float,
    view: np.ndarray,
    rng: np.random.Generator,
    bottom: bool = False,
    samples: int = SURFACE_SAMPLES,
) -> np.ndarray:
    """Side and top cap (and the bottom cap if `bottom`) sampled uniformly by area, culled."""
    e = np.zeros(3)
    e[np.argmin(np.abs(axis))] = 1.0
    u = unit(np.cross(axis, e))
    w = np.cross(axis, u)
    caps = [(h, axis)] + ([(0.0, -axis)] if bottom else [])
    area_side, area_cap = 2 * math.pi * r * h, math.pi * r * r
    total = area_side + len(caps) * area_cap
    ns, nc = int(samples * area_side / total), int(samples * area_cap / total)
    th, z = rng.uniform(0, 2 * math.pi, ns), rng.uniform(0, h, ns)
    radial = np.cos(th)[:, None] * u + np.sin(th)[:, None] * w
    side = base + r * radial + z[:, None] * axis
    out = [side[np.einsum("ij,ij->i", radial, view - side) > 0]]
    for height, normal in caps:
        rr, tt = r * np.sqrt(rng.uniform(0, 1, nc)), rng.uniform(0, 2 * math.pi, nc)
        cap = base + height * axis + (rr * np.cos(tt))[:, None] * u + (rr * np.sin(tt))[:, None] * w
        out.append(cap[(view - cap) @ normal > 0])
    return np.concatenate(out)


def box_view(
    c: np.ndarray,
    rot: np.ndarray,
    size: np.ndarray,
    view: np.ndarray,
    rng: np.random.Generator,
    bottom: bool = False,
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Points on the faces that face the camera, and those faces as (axis, side)."""
    half = np.asarray(size) / 2
    faces = [(k, s) for k in range(3) for s in (-1, 1) if bottom or (k, s) != (2, -1)]
    areas = np.array([np.prod(np.delete(size, k)) for k, _ in faces])
    counts = (SURFACE_SAMPLES * areas / areas.sum()).astype(int)
    out, seen = [], []
    for (k, s), m in zip(faces, counts, strict=True):
        normal = s * rot[:, k]
        centre = c + normal * half[k]
        if (view - centre) @ normal <= 0:
            continue
        i, j = (a for a in range(3) if a != k)
        uv = rng.uniform(-1, 1, (m, 2)) * half[[i, j]]
        out.append(centre + uv[:, :1] * rot[:, i] + uv[:, 1:] * rot[:, j])
        seen.append((k, s))
    return np.concatenate(out), seen


def noisy(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return p + NOISE_M * rng.normal(size=p.shape)


def axis_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


# --------------------------------------------------------------------------------------------
# Hull volume and empty-space ratio (eq. 11)


def test_unit_cube_has_unit_hull_and_no_empty_space() -> None:
    rng = np.random.default_rng(0)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    points = np.concatenate([corners, rng.uniform(0, 1, (500, 3))])
    aabb = AABB.of_points(points)
    assert hull_volume(points) == pytest.approx(1.0, abs=1e-12)
    assert aabb.volume == pytest.approx(1.0)
    assert eta_empty(points, aabb) == pytest.approx(0.0, abs=1e-12)


def test_dense_sphere_hull_aabb_and_eta() -> None:
    r, n = 0.04, 4000
    # A Fibonacci lattice: evenly spread, so the hull's deficit is the polyhedral one only.
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + math.sqrt(5)) * k
    points = r * np.column_stack(
        [np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z]
    )
    aabb = AABB.of_points(points)
    v_sphere = 4 / 3 * math.pi * r**3
    assert hull_volume(points) == pytest.approx(v_sphere, rel=0.01)
    assert hull_volume(points) < v_sphere  # inscribed: never more
    assert aabb.volume == pytest.approx((2 * r) ** 3, rel=0.002)
    assert eta_empty(points, aabb) == pytest.approx(1 - math.pi / 6, abs=0.01)


@pytest.mark.parametrize("seed", range(5))
def test_tetrahedron_volume_is_a_sixth_of_its_determinant(seed: int) -> None:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(4, 3))
    expected = abs(np.linalg.det(v[1:] - v[0])) / 6
    # Points inside (convex combinations) do not change the hull.
    inside = rng.dirichlet(np.ones(4), 200) @ v
    assert hull_volume(np.concatenate([v, inside])) == pytest.approx(expected, rel=1e-9)


def test_unit_corner_tetrahedron() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    assert hull_volume(v) == pytest.approx(1 / 6)


def test_degenerate_sets_have_no_volume() -> None:
    rng = np.random.default_rng(1)
    rot = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    plane = np.column_stack([rng.uniform(-1, 1, (100, 2)), np.zeros(100)]) @ rot.T
    line = np.outer(rng.uniform(-1, 1, 50), [1.0, 2.0, -0.5])
    few = rng.normal(size=(3, 3))
    for points in (np.empty((0, 3)), np.ones((1, 3)), few, plane, line, np.ones((10, 3))):
        assert hull_volume(points) == 0.0
    # A tilted plane has a box around it but no hull: all empty space.
    assert eta_empty(plane, AABB.of_points(plane)) == 1.0
    # An axis-aligned plane has no box volume either: defined as 1.0.
    flat = np.column_stack([rng.uniform(0, 1, (50, 2)), np.zeros(50)])
    assert eta_empty(flat, AABB.of_points(flat)) == 1.0


def test_decimated_hull_is_close_and_never_larger() -> None:
    rng = np.random.default_rng(2)
    points = sphere_view(np.zeros(3), 0.04, np.array([0.3, 0.0, 0.1]), rng)
    full = hull_volume(points)
    fast = hull_volume(points, max_points=500)
    assert fast <= full + 1e-15
    assert fast == pytest.approx(full, rel=0.03)


def test_eta_takes_a_known_hull_volume() -> None:
    points = np.array([[x, y, z] for x in (0, 2) for y in (0, 1) for z in (0, 1)], float)
    aabb = AABB.of_points(points)
    assert eta_empty(points, aabb, hull_volume_m3=0.5) == pytest.approx(0.75)


def test_bad_input_shapes_raise() -> None:
    with pytest.raises(ValueError):
        hull_volume(np.zeros((5, 2)))
    with pytest.raises(ValueError):
        principal_axes(np.array([[0.0, 0.0, np.nan]]))


# --------------------------------------------------------------------------------------------
# The AABB formulas, eqs. 2-10, on random boxes


@settings(max_examples=60, deadline=None, database=None)
@given(
    lo=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    extents=st.tuples(*[st.floats(1e-3, 1.0)] * 3),
    seed=SEEDS,
)
def test_aabb_of_a_random_box(lo: tuple, extents: tuple, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lo_, ext = np.array(lo), np.array(extents)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    points = lo_ + np.concatenate([corners, rng.uniform(0, 1, (50, 3))]) * ext
    box = AABB.of_points(points)
    np.testing.assert_allclose(box.min, points.min(axis=0))  # eqs. 2-4
    np.testing.assert_allclose(box.max, points.max(axis=0))
    np.testing.assert_allclose(box.extents, ext, rtol=1e-9, atol=1e-12)  # eq. 8
    np.testing.assert_allclose(box.centre, lo_ + ext / 2, atol=1e-12)  # eq. 6
    np.testing.assert_allclose(box.half_extents, ext / 2, rtol=1e-9, atol=1e-12)
    a, b, c = ext
    assert box.volume == pytest.approx(a * b * c, rel=1e-9)  # eq. 9
    assert box.surface_area == pytest.approx(2 * (a * b + b * c + c * a), rel=1e-9)  # eq. 10
    assert box.contains(points).all()  # eqs. 5 and 7
    # A hull never exceeds its box: eta in [0, 1], 0 for the full box.
    assert eta_empty(points, box) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------------------------
# Principal axes


@settings(max_examples=30, deadline=None, database=None)
@given(rotvec=st.tuples(*[st.floats(-math.pi, math.pi)] * 3), seed=SEEDS)
def test_principal_axes_of_an_anisotropic_gaussian(rotvec: tuple, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    sigmas = np.array([0.05, 0.02, 0.005])
    centre = rng.uniform(-1, 1, 3)
    points = centre + (rng.normal(size=(20000, 3)) * sigmas) @ rot.T
    c, axes, variances = principal_axes(points)
    np.testing.assert_allclose(c, points.mean(axis=0))
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-12)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    assert np.all(np.diff(variances) <= 0)
    np.testing.assert_allclose(variances, sigmas**2, rtol=0.05)
    for i in range(3):
        assert abs(axes[:, i] @ rot[:, i]) > 0.995
    # The sign convention: columns 0 and 1 have their largest component positive.
    for i in (0, 1):
        assert axes[np.argmax(np.abs(axes[:, i])), i] > 0


def test_principal_axes_are_deterministic() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(500, 3)) * [3.0, 2.0, 1.0]
    first, second = principal_axes(points), principal_axes(points.copy())
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------------
# Normals


def test_normals_of_a_tilted_plane_face_the_camera() -> None:
    rng = np.random.default_rng(4)
    rot = Rotation.from_rotvec([0.4, 0.2, -0.3]).as_matrix()
    normal = rot[:, 2]
    points = np.column_stack([rng.uniform(-0.05, 0.05, (2000, 2)), np.zeros(2000)]) @ rot.T
    for view in (0.3 * normal, -0.3 * normal):
        n = estimate_normals(points, 12, view)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
        assert np.all(np.abs(n @ normal) > 1 - 1e-9)
        assert np.all(np.einsum("ij,ij->i", n, view - points) > 0)


@pytest.mark.parametrize("radius_m", [None, 0.006])
def test_normals_of_a_sphere_view_are_radial_and_outward(radius_m: float | None) -> None:
    rng = np.random.default_rng(5)
    c, r = np.array([0.1, -0.05, 0.4]), 0.04
    view = np.zeros(3)  # a camera at the origin looking at the sphere
    points = sphere_view(c, r, view, rng)
    n = estimate_normals(points, 20, view, radius_m=radius_m)
    radial = unit(points - c)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, radial), -1, 1)))
    # The plane through k = 20 random points of a 40 mm sphere has the radial normal of their
    # centroid, which lies about a point spacing (~2.6 mm) off the point: a degree or two;
    # at the rim of the view the neighbourhood is one-sided, off by several mm.
    assert np.median(tilt) < 2.0
    # Facing the camera decides the sign, which a surface seen edge-on (its normal almost
    # across the line of sight) cannot: there a few-degree tilt may flip it. Elsewhere the
    # normal is never the inward one.
    facing = np.einsum("ij,ij->i", radial, unit(view - points)) > math.sin(math.radians(10))
    assert facing.mean() > 0.75  # a sphere shows much of its area near the rim
    assert tilt[facing].max() < 8.0


def test_normals_match_a_per_point_eigh() -> None:
    """The vectorised closed form against the textbook: eigh of each neighbourhood."""
    rng = np.random.default_rng(6)
    points = noisy(cylinder_view(np.zeros(3), UP, 0.03, 0.1, np.array([0.3, 0, 0.2]), rng), rng)
    k, view = 15, np.array([0.3, 0.0, 0.2])
    n = estimate_normals(points, k, view)
    _, idx = cKDTree(points).query(points, k=k)
    for i in range(0, len(points), 7):
        q = points[idx[i]] - points[idx[i]].mean(axis=0)
        ref = np.linalg.eigh(q.T @ q)[1][:, 0]
        assert abs(ref @ n[i]) > 1 - 1e-9


def test_normals_of_a_line_are_finite_and_unit() -> None:
    line = np.outer(np.linspace(0, 1, 40), [1.0, 0.5, 0.2])
    n = estimate_normals(line, 8, np.array([0.0, 0.0, 5.0]))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(np.abs(n @ unit(np.array([1.0, 0.5, 0.2]))) < 1e-6)


# --------------------------------------------------------------------------------------------
# Sphere


@FIT
@given(r=RADII, az=ANGLES, el=ELEVATIONS_DEG, dist=DISTANCES, seed=SEEDS)
def test_sphere_from_a_one_sided_view(r: float, az: float, el: float, dist: float, seed: int):
    rng = np.random.default_rng(seed)
    c = np.array([*rng.uniform(-0.1, 0.1, 2), r])
    points = sphere_view(c, r, camera(c, az, el, dist), rng)
    clean = fit_sphere(points)
    assert clean.kind == "sphere"
    assert np.linalg.norm(clean.centre - c) < 1e-6
    assert abs(clean.dims["radius_m"] - r) < 1e-6
    assert clean.rms_m < 1e-6
    rough = fit_sphere(noisy(points, rng))
    assert np.linalg.norm(rough.centre - c) < 1.0 * MM
    assert abs(rough.dims["radius_m"] - r) < 1.0 * MM
    assert rough.rms_m == pytest.approx(NOISE_M, rel=0.2)


def test_sphere_needs_four_points() -> None:
    with pytest.raises(FitError):
        fit_sphere(np.zeros((3, 3)))


# --------------------------------------------------------------------------------------------
# Cylinder


def check_cylinder(fit, c, axis, r, h, centre_tol, radius_tol, height_tol, angle_tol):
    assert fit.kind == "cylinder"
    assert np.linalg.norm(fit.centre - c) < centre_tol
    assert abs(fit.dims["radius_m"] - r) < radius_tol
    assert abs(fit.dims["height_m"] - h) < height_tol
    assert axis_angle_deg(fit.axes[:, 2], axis) < angle_tol
    np.testing.assert_allclose(fit.axes.T @ fit.axes, np.eye(3), atol=1e-9)
    assert np.linalg.det(fit.axes) == pytest.approx(1.0)


@FIT
@given(r=RADII, h=HEIGHTS, az=ANGLES, el=ELEVATIONS_DEG, dist=DISTANCES, seed=SEEDS)
def test_standing_cylinder_with_the_support_normal(r, h, az, el, dist, seed) -> None:
    """The half-arc seen from a camera beside or above (cap visible) a can on the table."""
    rng = np.random.default_rng(seed)
    base = np.array([*rng.uniform(-0.1, 0.1, 2), 0.0])
    c = base + UP * h / 2
    points = cylinder_view(base, UP, r, h, camera(c, az, el, dist), rng)
    clean = fit_cylinder(points, UP)
    check_cylinder(clean, c, UP, r, h, CLEAN_CENTRE, 1 * MM, CLEAN_SIZE, HINT_DEG)
    assert clean.axes[:, 2] @ UP > 0  # the hint's sense
    rough = fit_cylinder(noisy(points, rng), UP)
    check_cylinder(rough, c, UP, r, h, NOISY_CENTRE, NOISY_RADIUS, NOISY_SIZE, HINT_DEG)


@FIT
@given(
    r=RADII,
    h=HEIGHTS,
    rotvec=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    view_dir=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    dist=DISTANCES,
    seed=SEEDS,
)
def test_cylinder_in_any_pose_without_a_hint(r, h, rotvec, view_dir, dist, seed) -> None:
    """Axis from the data. Views within 30 deg of the axis are left out: head-on, a cap
    alone holds no axis (a disc fits a cylinder lying in its plane as well)."""
    rng = np.random.default_rng(seed)
    axis = Rotation.from_rotvec(rotvec).as_matrix()[:, 2]
    d = np.asarray(view_dir)
    if np.linalg.norm(d) < 0.1 or axis_angle_deg(unit(d), axis) < 30:
        e = np.eye(3)[np.argmin(np.abs(axis))]
        d = unit(np.cross(axis, e)) + 0.5 * axis  # a view about 63 deg off the axis
    base = rng.uniform(-0.1, 0.1, 3)
    c = base + axis * h / 2
    points = cylinder_view(base, axis, r, h, c + dist * unit(d), rng, bottom=True)
    check_cylinder(fit_cylinder(points), c, axis, r, h, CLEAN_CENTRE, 1 * MM, CLEAN_SIZE, 0.5)
    rough = fit_cylinder(noisy(points, rng))
    check_cylinder(rough, c, axis, r, h, NOISY_CENTRE, NOISY_RADIUS, NOISY_SIZE, 2.0)


@pytest.mark.parametrize("arc_deg", [120.0, 180.0])
def test_cylinder_from_a_bare_arc(arc_deg: float) -> None:
    """Only part of the side, no cap, no camera: the circle fit alone carries the centre."""
    rng = np.random.default_rng(7)
    r, h = 0.025, 0.1
    th = rng.uniform(-math.radians(arc_deg) / 2, math.radians(arc_deg) / 2, 1500)
    z = rng.uniform(0, h, 1500)
    points = np.column_stack([r * np.cos(th), r * np.sin(th), z]) + [0.2, 0.1, 0.0]
    c = np.array([0.2, 0.1, h / 2])
    clean = fit_cylinder(points, UP)
    check_cylinder(clean, c, UP, r, h, CLEAN_CENTRE, 0.5 * MM, CLEAN_SIZE, HINT_DEG)
    rough = fit_cylinder(noisy(points, rng), UP)
    check_cylinder(rough, c, UP, r, h, NOISY_CENTRE, 2 * MM, NOISY_SIZE, HINT_DEG)


def test_sparse_cylinder_view() -> None:
    """A hundred-odd points, the bottom of the range the pipeline hands over."""
    rng = np.random.default_rng(8)
    base, r, h = np.array([0.05, 0.0, 0.0]), 0.03, 0.09
    view = camera(base + UP * h / 2, 0.7, 30.0, 0.35)
    points = cylinder_view(base, UP, r, h, view, rng, samples=300)
    assert 100 <= len(points) <= 200
    fit = fit_cylinder(points, UP)
    check_cylinder(fit, base + UP * h / 2, UP, r, h, 1 * MM, 1 * MM, 3 * MM, HINT_DEG)


# --------------------------------------------------------------------------------------------
# Box


def check_box(fit, c, rot, size, seen, centre_tol, size_tol, angle_tol) -> None:
    """Axes match up to order and sign; along axes the view measures, centre and size match;
    along an axis with one face only (the depth behind it unseen) the centre lies on it."""
    assert fit.kind == "box"
    match = np.abs(rot.T @ fit.axes)  # true axis i against fitted axis j
    order = match.argmax(axis=1)
    assert sorted(order) == [0, 1, 2]
    for i in range(3):
        assert axis_angle_deg(rot[:, i], fit.axes[:, order[i]]) < angle_tol
    sizes = np.asarray(fit.dims["size_m"])[order]
    observed = np.asarray(fit.dims["size_observed"])[order]
    offset = rot.T @ (fit.centre - c)  # in the true box's axes
    seen_axes = {k for k, _ in seen}
    for i in range(3):
        if len(seen) == 1 and i in seen_axes:
            # The one visible face: depth unknown, the centre stays on that face.
            assert observed[i] == 0.0
            _, s = seen[0]
            assert abs(offset[i] - s * size[i] / 2) < centre_tol
        else:
            assert observed[i] == 1.0
            assert abs(offset[i]) < centre_tol
            assert abs(sizes[i] - size[i]) < size_tol


@FIT
@given(size=SIDES, yaw=ANGLES, az=ANGLES, el=st.floats(0.0, 70.0), dist=DISTANCES, seed=SEEDS)
def test_box_on_the_table_with_the_support_normal(size, yaw, az, el, dist, seed) -> None:
    rng = np.random.default_rng(seed)
    size = np.asarray(size)
    rot = Rotation.from_euler("z", yaw).as_matrix()
    c = np.array([*rng.uniform(-0.1, 0.1, 2), size[2] / 2])
    points, seen = box_view(c, rot, size, camera(c, az, el, dist), rng)
    clean = fit_box(points, UP)
    check_box(clean, c, rot, size, seen, CLEAN_CENTRE, CLEAN_SIZE, 0.5)
    np.testing.assert_allclose(clean.axes[:, 2], UP, atol=1e-12)
    rough = fit_box(noisy(points, rng), UP)
    check_box(rough, c, rot, size, seen, NOISY_CENTRE, NOISY_SIZE, 2.0)


@FIT
@given(
    size=SIDES,
    rotvec=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    view_dir=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    dist=DISTANCES,
    seed=SEEDS,
)
def test_box_in_any_pose_without_a_hint(size, rotvec, view_dir, dist, seed) -> None:
    rng = np.random.default_rng(seed)
    size = np.asarray(size)
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    d = np.asarray(view_dir)
    if np.linalg.norm(d) < 0.1:
        d = rot @ np.array([1.0, 0.7, 0.5])
    c = rng.uniform(-0.1, 0.1, 3)
    points, seen = box_view(c, rot, size, c + dist * unit(d), rng, bottom=True)
    if len(seen) == 1:  # a face seen square-on: its spin is the footprint's alone
        check_box(fit_box(points), c, rot, size, seen, CLEAN_CENTRE, 3 * MM, 3.0)
        return
    check_box(fit_box(points), c, rot, size, seen, CLEAN_CENTRE, CLEAN_SIZE, 0.5)
    check_box(fit_box(noisy(points, rng)), c, rot, size, seen, NOISY_CENTRE, NOISY_SIZE, 2.0)


@pytest.mark.parametrize("view", ["front", "above"])
def test_box_with_one_visible_face_keeps_its_centre_on_the_face(view: str) -> None:
    rng = np.random.default_rng(9)
    size = np.array([0.06, 0.09, 0.08])
    c = np.array([0.0, 0.0, size[2] / 2])
    # In front of the +x face below the top; or straight above the top face.
    eye = c + ([0.3, 0.0, 0.0] if view == "front" else [0.0, 0.0, 0.4])
    points, seen = box_view(c, np.eye(3), size, eye, rng)
    assert len(seen) == 1
    fit = fit_box(points, UP)
    check_box(fit, c, np.eye(3), size, seen, CLEAN_CENTRE, CLEAN_SIZE, 0.5)
    assert sorted(fit.dims["size_observed"]) == [0.0, 1.0, 1.0]


# --------------------------------------------------------------------------------------------
# fit_best


def bumpy_sphere_view(view: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A sphere with 10 mm bumps: no primitive fits it within a few mm."""
    d = unit(rng.normal(size=(SURFACE_SAMPLES, 3)))
    theta, phi = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    p = (
        np.array([0.0, 0.0, 0.05])
        + (0.04 + 0.01 * np.sin(4 * theta) * np.sin(4 * phi))[:, None] * d
    )
    return p[np.einsum("ij,ij->i", d, view - p) > 0.0]


@settings(max_examples=15, deadline=None, database=None)
@given(az=ANGLES, el=st.floats(5.0, 60.0), dist=DISTANCES, seed=SEEDS)
def test_fit_best_picks_the_right_kind_on_clean_views(az, el, dist, seed) -> None:
    rng = np.random.default_rng(seed)
    r, h = rng.uniform(0.015, 0.045), rng.uniform(0.04, 0.15)
    size = rng.uniform(0.03, 0.12, 3)

    c = np.array([0.0, 0.0, r])
    view = camera(c, az, el, dist)
    best = fit_best(sphere_view(c, r, view, rng), UP, view)
    assert best.kind == "sphere"
    assert np.linalg.norm(best.centre - c) < 1 * MM

    c = np.array([0.0, 0.0, h / 2])
    view = camera(c, az, el, dist)
    best = fit_best(cylinder_view(c - UP * h / 2, UP, r, h, view, rng), UP, view)
    assert best.kind == "cylinder"
    assert np.linalg.norm(best.centre - c) < 1 * MM

    # A can lying on its side: its axis is level.
    axis = np.array([math.cos(az + 1.0), math.sin(az + 1.0), 0.0])
    c = np.array([0.0, 0.0, r])
    view = camera(c, az, el, dist)
    points = cylinder_view(c - axis * h / 2, axis, r, h, view, rng, bottom=True)
    best = fit_best(points, UP, view)
    assert best.kind == "cylinder"
    assert np.linalg.norm(best.centre - c) < 1 * MM

    rot = Rotation.from_euler("z", az * 0.7).as_matrix()
    c = np.array([0.0, 0.0, size[2] / 2])
    view = camera(c, az, el, dist)
    points, seen = box_view(c, rot, size, view, rng)
    best = fit_best(points, UP, view)
    assert best.kind == "box"
    if len(seen) > 1:
        assert np.linalg.norm(best.centre - c) < 1 * MM


def test_fit_best_says_none_for_a_shape_no_primitive_fits() -> None:
    rng = np.random.default_rng(10)
    view = np.array([0.3, 0.1, 0.25])
    points = bumpy_sphere_view(view, rng)
    best = fit_best(points, UP, view)
    assert best.kind == "none"
    np.testing.assert_allclose(best.centre, AABB.of_points(points).centre)
    np.testing.assert_allclose(best.axes, principal_axes(points)[1])
    assert best.dims == {}
    assert best.rms_m > 0.003  # the best any primitive did, above the tolerance


def test_fit_best_rejects_a_centre_in_front_of_the_surface() -> None:
    """The inside of a bowl is a sphere, but its centre lies on the camera's side."""
    rng = np.random.default_rng(11)
    c, r = np.array([0.0, 0.0, 0.045]), 0.045
    d = unit(rng.normal(size=(SURFACE_SAMPLES, 3)))
    d = d[d[:, 2] < -0.2]
    points = c + r * d
    view = np.array([0.05, 0.0, 0.35])
    points = points[np.einsum("ij,ij->i", -d, view - points) > 0]  # the inner surface
    assert fit_best(points, UP, None).kind == "sphere"  # without a camera nothing tells
    assert fit_best(points, UP, view).kind != "sphere"


def test_fit_best_takes_a_flat_patch_for_a_box_face() -> None:
    """A plane fits a huge sphere or cylinder too; the size rule leaves the box."""
    rng = np.random.default_rng(12)
    patch = np.column_stack(
        [rng.uniform(-0.04, 0.04, 1500), rng.uniform(-0.03, 0.03, 1500), np.full(1500, 0.05)]
    )
    best = fit_best(patch, UP, np.array([0.0, 0.0, 0.4]))
    assert best.kind == "box"
    assert sorted(best.dims["size_observed"]) == [0.0, 1.0, 1.0]


def test_fit_best_takes_no_sphere_far_wider_than_the_patch_it_saw() -> None:
    """The gently curved face of a rock (random_urdfs/389, knocked over in a trial) fitted a
    146 mm sphere to a 56 mm patch, its centre 7 cm behind the surface: the planner then told
    the person to move the hand 11 cm the wrong way. A sphere shows its whole disc to a
    camera: the sphere is refused, and the centre stays within the patch's own box."""
    rng = np.random.default_rng(13)
    r, c = 0.073, np.array([0.0, 0.0, -0.073 + 0.05])  # the patch's top at z = 0.05
    d = unit(np.column_stack([rng.uniform(-0.45, 0.45, (3000, 2)), np.ones(3000)]))
    points = c + r * d
    points = points[np.max(np.abs(points[:, :2]), axis=1) < 0.028]
    view = np.array([0.0, 0.0, 0.4])
    assert fit_sphere(points).rms_m < 1e-4  # a sphere fits it, all the same
    best = fit_best(points, UP, view)
    assert best.kind != "sphere"
    lo, hi = points.min(axis=0), points.max(axis=0)
    assert np.all(best.centre[:2] >= lo[:2] - 1e-6) and np.all(best.centre[:2] <= hi[:2] + 1e-6)


def test_fit_best_with_too_few_points_is_none() -> None:
    points = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    best = fit_best(points, UP, np.zeros(3))
    assert best.kind == "none"
    assert best.rms_m == math.inf


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False), min_size=1, max_size=60)
)
def test_the_fits_partition_median_and_quantiles_equal_numpys(values: list[float]) -> None:
    from perception.shape import _column_quantiles, _median

    a = np.asarray(values)
    assert _median(a) == np.median(a)
    cols = np.column_stack([a, -a, a * a])
    got = _column_quantiles(cols, (0.01, 0.5, 0.99))
    assert np.allclose(got, np.quantile(cols, [0.01, 0.5, 0.99], axis=0), rtol=0, atol=1e-12)
