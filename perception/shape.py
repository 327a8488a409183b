"""The shape of a segmented object's points: convex-hull volume and the empty-space ratio
(eq. 11), principal axes, per-point normals, and primitives (sphere, cylinder, box) whose
centres estimate the FULL object's centre from a one-sided RGB-D view.

Pure geometry (numpy, scipy): arrays in, `Primitive`s out, no I/O. Lengths are metres.

What one-sided data can give. An RGB-D camera sees at most the half of a convex object that
faces it. A sphere's centre, and a cylinder's axis, are still determined by the visible arc
(the surface is analytic and the fit extrapolates it); a cylinder's centre along its axis
needs both ends in view (a cap or a rim). A box's centre is determined along every axis on which
some visible face is *parallel* to that axis (the face spans the box's full size there), that is,
whenever two or three faces are seen; when exactly one face is seen, the box's depth behind it
is not in the data at all (see `fit_box`). Sizes measured from the extreme points of a noisy
cloud grow by roughly 2-4 noise sigmas per open end; ends seen as a face (a cylinder's cap, a
box's face) are located by a fit to that face's points instead, which is unbiased.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from perception.narrow import cross
from perception.types import AABB, Primitive

_State = TypeVar("_State")


class FitError(ValueError):
    """A primitive cannot be fitted to these points: too few of them, or no candidate fits."""


@dataclass(frozen=True)
class _CylinderConfig:
    """fit_cylinder's tolerances, as its keyword arguments describe them."""

    band: float = 0.005
    sigmas: float = 3.0
    min_inlier: float = 0.0005
    min_face: int = 8
    iterations: int = 20


_CYLINDER_DEFAULTS = _CylinderConfig()


# --------------------------------------------------------------------------------------------
# Volume and empty-space ratio (eqs. 9 and 11)


def hull_volume(points: np.ndarray, max_points: int | None = None) -> float:
    """Volume (m^3) of the points' convex hull; 0.0 for sets with no volume.

    Fewer than 4 points, coplanar or collinear sets (Qhull cannot build an initial simplex)
    give 0.0 rather than raising: a flat patch of an object has no hull volume.

    Qhull's cost grows with the number of hull vertices: on a clean convex surface nearly
    every point is one (some 2 us each), under noise far fewer. `max_points` (None: use all)
    takes every k-th point first: a faster hull that slightly underestimates the volume.
    """
    p = _as_points(points)
    if max_points is not None and len(p) > max_points:
        p = p[:: int(np.ceil(len(p) / max_points))]
    if len(p) < 4:
        return 0.0
    try:
        return float(ConvexHull(p).volume)
    except QhullError:
        # Qhull reports flat or collinear input ("initial simplex is flat") this way.
        return 0.0


def eta_empty(points: np.ndarray, aabb: AABB, hull_volume_m3: float | None = None) -> float:
    """Empty-space ratio, eq. 11: eta = 1 - V_hull / V_AABB, clipped to [0, 1].

    `aabb` must bound the same points in the frame the ratio is wanted in (the hull volume is
    frame-free, the AABB's is not: the paper uses the palm frame). Pass `hull_volume_m3` when
    it is already known, to skip a second hull. A box with no volume (a flat or empty set) is
    all empty space by definition here: eta = 1.0. The clip only absorbs rounding (a hull
    always fits inside the AABB of its points).
    """
    v_box = aabb.volume
    if not v_box > 0.0:
        return 1.0
    v_obj = hull_volume(points) if hull_volume_m3 is None else hull_volume_m3
    return float(np.clip(1.0 - v_obj / v_box, 0.0, 1.0))


# --------------------------------------------------------------------------------------------
# Principal axes and normals


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid (3,), axes (3, 3) as columns by decreasing variance, variances (3,) (m^2).

    The variances are the population covariance's eigenvalues (divided by N). Sign
    convention, so that the same cloud always gives the same frame: columns 0 and 1 are
    flipped so that their largest-magnitude component is positive (the first such component
    on a tie), and column 2 is column 0 x column 1, which makes the frame right-handed (its
    largest component may therefore be negative). Axes of equal variance (a sphere, a cube)
    are any orthonormal basis of their eigenspace: only the variances mean anything there.
    """
    p = _as_points(points, minimum=1)
    centroid = p.mean(axis=0)
    q = p - centroid
    variances, vectors = np.linalg.eigh(q.T @ q / len(p))
    order = np.argsort(variances)[::-1]
    variances, vectors = np.maximum(variances[order], 0.0), vectors[:, order]
    return centroid, _canonical_frame(vectors[:, 0], vectors[:, 1]), variances


def estimate_normals(
    points: np.ndarray,
    neighbours: int,
    view_point: np.ndarray,
    *,
    radius_m: float | None = None,
    workers: int = 1,
) -> np.ndarray:
    """Unit normals (N, 3): per point, the least-variance direction of its `neighbours`
    nearest points (itself included; at least 3, at most N), turned to face `view_point` (the
    camera's origin in the points' frame: a camera only sees surfaces that face it).

    `radius_m`, if given, also drops neighbours farther than that (a hybrid search, like
    open3d's), except that the point and its two nearest neighbours always count so that every
    point has a plane. `workers` is passed to the k-d tree query (-1: all cores).
    A point whose neighbourhood has no plane (collinear) gets an arbitrary normal
    perpendicular to its line.
    """
    p = _as_points(points)
    n = len(p)
    if n < 3:
        raise ValueError(f"normals need at least 3 points, got {n}")
    k = int(min(max(neighbours, 3), n))
    dist, idx = cKDTree(p).query(p, k=k, workers=workers)
    # Neighbour offsets from the query point rather than absolute coordinates: the covariance
    # of small offsets keeps its precision far from the origin.
    x = p[idx] - p[:, None, :]
    if radius_m is not None:
        keep = dist <= radius_m
        keep[:, :3] = True
        x *= keep[..., None]
        count = keep.sum(axis=1).astype(float)
    else:
        count = np.full(n, float(k))
    normals = _smallest_eigenvectors(_batched_covariance(x, count))
    flip = np.einsum("ij,ij->i", normals, np.asarray(view_point, dtype=float) - p) < 0.0
    normals[flip] *= -1.0
    return normals


# --------------------------------------------------------------------------------------------
# Primitives


def fit_sphere(points: np.ndarray, *, iterations: int = 20) -> Primitive:
    """Least-squares sphere: the algebraic (Kasa) fit, which is linear and needs no start,
    then Levenberg-Marquardt steps on the geometric distance | |p - c| - r |, which removes
    the algebraic fit's bias on a noisy cap. A cap of a few tens of degrees is enough for the
    centre. A flat set fits a huge sphere with a small residual: judge `radius_m`.
    The axes are the identity (a sphere has none)."""
    p = _as_points(points, minimum=4)
    m = p.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((p - m) ** 2, axis=1))))
    if not scale > 0.0:
        raise FitError("all points coincide")
    q = (p - m) / scale  # centred and scaled: the linear system stays well conditioned
    a = np.column_stack([2.0 * q, np.ones(len(q))])
    sol = _lstsq(a, np.sum(q * q, axis=1))
    r2 = sol[3] + sol[:3] @ sol[:3]
    if not r2 > 0.0:
        raise FitError("no sphere through these points")
    x0 = np.concatenate([m + scale * sol[:3], [scale * np.sqrt(r2)]])

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = p - x[:3]
        rho = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        jac = np.column_stack([-d / rho[:, None], -np.ones(len(p))])
        return rho - x[3], jac

    x, res = _levenberg_marquardt(evaluate, lambda x, dx: x + dx, x0, iterations)
    return Primitive(
        "sphere",
        x[:3].copy(),
        np.eye(3),
        {"radius_m": float(abs(x[3]))},
        _rms(res),
    )


def fit_cylinder(
    points: np.ndarray,
    axis_hint: np.ndarray | None = None,
    *,
    refine_axis: bool = False,
    end_band_m: float = _CYLINDER_DEFAULTS.band,
    inlier_sigmas: float = _CYLINDER_DEFAULTS.sigmas,
    min_inlier_m: float = _CYLINDER_DEFAULTS.min_inlier,
    min_face_points: int = _CYLINDER_DEFAULTS.min_face,
    max_radius_m: float = 1.0,
    normal_neighbours: int = 10,
    iterations: int = _CYLINDER_DEFAULTS.iterations,
) -> Primitive:
    """A finite cylinder fitted to a possibly one-sided view (a visible arc of ~90-180 deg,
    with or without a cap).

    Axis: `axis_hint` when given (for an upright object, the support plane's normal), kept
    fixed unless `refine_axis`. Without a hint the axis is searched: candidates are the
    normal of the plane through a visible cap (the normals' mode, from `normal_neighbours`
    neighbourhoods on a subsample), the least-scatter direction of the normals (side normals
    are orthogonal to the axis) and the principal axes; quick free-axis fits on a subsample
    rank them and the best is refined on all the points. Candidates whose radius exceeds
    `max_radius_m` are passed over: a flat patch (a cap seen head-on) fits a huge cylinder
    lying in its plane almost perfectly. A view along the axis that shows only the cap has
    no axis in it.

    Side: a circle in the plane orthogonal to the axis. The algebraic (Kasa) fit starts it,
    on the points away from both ends (within `end_band_m` of an end lies a visible cap,
    whose points would pull the circle in) and trimmed to the points within `inlier_sigmas`
    robust sigmas (at least `min_inlier_m`) of it. Levenberg-Marquardt then minimises the
    geometric distance of the side points together with the distance of each visible cap's
    points to its plane (a cap pins a free axis far better than a partial arc does),
    re-classifying side, cap and outlier points between rounds. When the side points span
    less than 90 deg around the axis (a steep view), a visible cap's outline (its convex
    hull's vertices across the axis) joins them on the circle for a last refinement: a short
    arc fixes the radius poorly, and the axis's distance from the camera with it.

    Ends: a cap is seen when at least `min_face_points` points near that end lie inside the
    circle; that end is then the cap's fitted plane (unbiased under noise). An end seen only
    as a rim is the extreme side point (exact on clean data, 2-4 sigma long with noise). The
    height is the distance between the ends and the centre is the axis point at mid-height.
    A part hidden by the table or by another object is not in the data: the height then
    comes out short and the centre moves toward the visible part.

    Axes: column 2 is the axis (same sense as the hint, else largest component positive),
    columns 0 and 1 a fixed right-handed completion. `rms_m` is the RMS distance of all the
    points to the closed cylinder's surface (side and caps).
    """
    p = _as_points(points, minimum=5)
    cfg = _CylinderConfig(end_band_m, inlier_sigmas, min_inlier_m, min_face_points, iterations)
    if axis_hint is not None:
        hint = _unit(np.asarray(axis_hint, dtype=float))
        result = _fit_cylinder_on_axis(p, hint, refine_axis, cfg)
        if result is None:
            raise FitError("too few side points to fit a cylinder around this axis")
        return _cylinder_primitive(p, result, sense=hint)

    # Quick fits on a subsample rank the candidate axes; the best is refined on all points
    # (and the next if that fails).
    candidates = _cylinder_axis_candidates(p, normal_neighbours)
    for _, a in _screen_cylinder_axes(p, candidates, cfg, max_radius_m):
        final = _fit_cylinder_on_axis(p, a, True, cfg)
        if final is not None and final.radius <= max_radius_m:
            return _cylinder_primitive(p, final)
    raise FitError("no candidate axis gave a cylinder")


def fit_box(
    points: np.ndarray,
    up_hint: np.ndarray | None = None,
    *,
    end_band_m: float = 0.005,
    thin_m: float = 0.006,
    min_face_points: int = 8,
    area_slack: float = 0.15,
    normal_neighbours: int = 24,
) -> Primitive:
    """An oriented box fitted to a possibly one-sided view (1-3 visible faces).

    Orientation: one axis is "up": `up_hint` when given (a box stands on a face, so the
    support's normal is one of its axes), else the dominant normal direction (the normal of
    the largest visible face, from `normal_neighbours`-point normals on a subsample: enough
    neighbours to average 1 mm noise on a small face). The points are projected onto
    the plane orthogonal to up and the footprint's minimum-area bounding rectangle is found
    by rotating calipers over its 2-D convex hull. Two visible side faces project to an L
    whose hull is a right triangle, and a right triangle has the same least rectangle flush
    with its legs as with its hypotenuse, so every rectangle within `area_slack` of the least
    area is ranked by the RMS distance of the points to its box (the least area wins among
    near-equal RMS, as on a single face every rectangle's box fits). The best is then
    refined on the visible faces' points (Gauss-Newton on the rotation; about up only when
    up is the hint). A single visible face does not fix its own spin: there the footprint's
    rectangle alone decides (to a few degrees under 1 mm noise).

    Extents: along each axis, an end where a face is seen (at least `min_face_points` points
    within `end_band_m` of the end, spread across the face's interior rather than along its
    edges) is the median of that face's points; an end seen only as the edge of another face
    is the extreme point. Both are exact on clean data; under noise an edge end is 2-4 sigma
    long.

    One visible face: when the points along an axis span less than `thin_m` (robust 1-99 %
    range), only the face orthogonal to it is seen and the box's depth behind that face is
    not in the data. Nothing is guessed: the size there is the measured thickness, the centre
    stays ON the visible face, and `dims["size_observed"]` holds 0.0 for that axis (1.0 for
    measured ones) so that a caller can tell. Two or three visible faces determine all three
    sizes and the centre. (A box thinner than `thin_m` is taken for a single face.)

    Axes: columns are the box's axes, column 2 = up (same sense as the hint, if given), column
    0 with its largest component positive; `size_m` = (a, b, c) along the columns; `rms_m` is
    the RMS distance of the points to the box's surface.
    """
    p = _as_points(points, minimum=4)
    cfg = _BoxConfig(end_band_m, thin_m, min_face_points, area_slack)
    if up_hint is not None:
        return _fit_box_with_up(p, _unit(np.asarray(up_hint, dtype=float)), True, cfg)
    if len(p) < 10:
        up = principal_axes(p)[1][:, 2]  # too few points for normals: the flattest direction
    else:
        up = _dominant_normal(p, *_subset_normals(p, normal_neighbours))
    return _fit_box_with_up(p, up, False, cfg)


def fit_best(
    points: np.ndarray,
    up_hint: np.ndarray | None = None,
    view_point: np.ndarray | None = None,
    *,
    max_rms_m: float = 0.003,
    prefer_simpler_m: float = 0.0005,
    min_size_m: float = 0.005,
    max_size_m: float = 0.25,
    behind_tolerance_m: float = 0.002,
    min_arc_deg: float = 60.0,
    retry_without_hint: bool = True,
) -> Primitive:
    """The primitive that explains the points best, or kind "none".

    Fits a sphere, a cylinder with its axis along `up_hint`, a box standing on `up_hint`
    (objects stand on the support) and a cylinder lying on the support, its axis along one of
    that box's horizontal axes (screened on a subsample first, so it costs little when it
    does not fit; its refined axis must stay level within 5 deg). If none of these is
    plausible and `retry_without_hint`, the cylinder and the box are fitted again with axes
    from the data (a box leaning on something, a tilted can); that search costs several
    times the hinted fits.
    A fit is plausible when:
    - its RMS residual is at most `max_rms_m`;
    - its sizes lie in [`min_size_m`, `max_size_m`] (diameter, height, observed box sides),
      and a sphere or cylinder shows at least `min_arc_deg` of its circumference (a camera
      sees well over 120 deg of a grasp-sized one): together these reject the large sphere
      or cylinder whose sliver of surface fits a flat face;
    - with a `view_point`, its centre is not in front of the visible points (by more than
      `behind_tolerance_m` along the line of sight to their centroid): a convex object's
      centre lies behind the surface the camera sees, and a fit to a concave surface does not.
    Each fit uses its own function's default tolerances. Among plausible fits the simplest
    (sphere, then cylinder, then box: 4, 7 and 9 parameters) whose RMS is within
    `prefer_simpler_m` of the least RMS wins: more parameters must buy a clearly better fit.
    With none plausible the result is kind "none": centre = the points'
    AABB centre, axes = their principal axes, no dims, and `rms_m` = the least RMS any fit
    reached (inf when none could be fitted at all).
    """
    p = _as_points(points, minimum=1)
    view = None if view_point is None else np.asarray(view_point, dtype=float)

    def attempt(fit: Callable[[], Primitive]) -> Primitive | None:
        try:
            return fit()
        except FitError:
            return None

    def plausible(f: Primitive) -> bool:
        return (
            f.rms_m <= max_rms_m
            and _sizes_plausible(f, min_size_m, max_size_m)
            and _arc_deg(f, p) >= min_arc_deg
            and _footprint_plausible(f, p)
            and (view is None or _behind_surface(f, p, view, behind_tolerance_m))
        )

    # In order of simplicity. The first plausible fit within `prefer_simpler_m` of zero RMS
    # wins whatever the later ones reach (an RMS is no less than zero), so they are not
    # fitted: the box and the lying cylinder cost 5 ms a frame that a clean can or ball need
    # not pay. (After a plausible sphere, a cylinder cannot win this way: a sphere within
    # prefer_simpler_m of the cylinder's RMS would still be preferred.)
    fits: list[Primitive] = []
    simpler_plausible = False
    for fit in (lambda: fit_sphere(p), lambda: fit_cylinder(p, up_hint)):
        f = attempt(fit)
        if f is None:
            continue
        fits.append(f)
        if plausible(f):
            if f.rms_m <= prefer_simpler_m and not simpler_plausible:
                return f
            simpler_plausible = True
    box = attempt(lambda: fit_box(p, up_hint))
    if box is not None:
        fits.append(box)
    if up_hint is not None and box is not None and len(p) >= 5:
        lying = _lying_cylinder(p, box, max_rms_m, max_size_m)
        if lying is not None:
            fits.append(lying)
    good = [f for f in fits if plausible(f)]
    if not good and up_hint is not None and retry_without_hint:
        retries = [f for f in map(attempt, [lambda: fit_cylinder(p), lambda: fit_box(p)]) if f]
        fits += retries
        good = [f for f in retries if plausible(f)]
    if good:
        least = min(f.rms_m for f in good)
        order = {"sphere": 0, "cylinder": 1, "box": 2}
        simple_enough = [f for f in good if f.rms_m <= least + prefer_simpler_m]
        return min(simple_enough, key=lambda f: order[f.kind])

    _, axes, _ = principal_axes(p)
    rms = min((f.rms_m for f in fits), default=float("inf"))
    return Primitive("none", AABB.of_points(p).centre, axes, {}, rms)


# --------------------------------------------------------------------------------------------
# Helpers: validation, frames, linear algebra


def _as_points(points: np.ndarray, minimum: int = 0) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected an (N, 3) point array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points hold NaN or inf")
    if len(p) < minimum:
        raise FitError(f"needs at least {minimum} points, got {len(p)}")
    return p


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0.0 or not np.isfinite(n):
        raise ValueError(f"direction has no length: {v}")
    return v / n


def _positive_largest(v: np.ndarray) -> np.ndarray:
    """v flipped so that its largest-magnitude component is positive."""
    return v if v[np.argmax(np.abs(v))] >= 0.0 else -v


def _canonical_frame(c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    c0 = _positive_largest(_unit(c0))
    c1 = c1 - (c1 @ c0) * c0  # re-orthogonalise: callers pass nearly orthogonal vectors
    c1 = _positive_largest(_unit(c1))
    return np.column_stack([c0, c1, cross(c0, c1)])


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, w) with (u, w, a) right-handed and orthonormal, chosen the same
    way for the same a: u = a x e / |a x e| with e the coordinate axis least aligned with a.
    Plain floats: this runs in every solver step, where numpy's per-call cost dominates."""
    x, y, z = (float(v) for v in a)
    k = min(range(3), key=lambda i: abs((x, y, z)[i]))
    if k == 0:  # a x e_x
        u = (0.0, z, -y)
    elif k == 1:  # a x e_y
        u = (-z, 0.0, x)
    else:  # a x e_z
        u = (y, -x, 0.0)
    n = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    ux, uy, uz = u[0] / n, u[1] / n, u[2] / n
    w = (y * uz - z * uy, z * ux - x * uz, x * uy - y * ux)  # a x u
    return np.array((ux, uy, uz)), np.array(w)


def _batched_covariance(x: np.ndarray, count: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariances of (N, k, 3) offsets whose masked rows are zero. The six
    distinct products are summed directly: faster than a batched matmul on 3x3 blocks."""
    mean = x.sum(axis=1) / count[:, None]
    cov = np.empty((len(x), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = np.einsum("nk,nk->n", x[..., i], x[..., j]) / count
            cov[:, i, j] -= mean[:, i] * mean[:, j]
            cov[:, j, i] = cov[:, i, j]
    return cov


def _smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the least eigenvalue of each symmetric (N, 3, 3) matrix.

    Closed form (about twice as fast as a batched eigh): the least eigenvalue by the
    trigonometric formula for symmetric 3x3 matrices, then the eigenvector as the largest
    cross product of two rows of C - lambda I (its rows span the plane orthogonal to the
    eigenvector). Where that cross product vanishes (a repeated least eigenvalue: a collinear
    or isotropic neighbourhood, with no well-defined normal) eigh decides instead.
    """
    n = len(cov)
    q = np.trace(cov, axis1=1, axis2=2) / 3.0
    b = cov - q[:, None, None] * np.eye(3)
    s = np.sqrt(np.sum(b * b, axis=(1, 2)) / 6.0)
    safe = np.where(s > 0.0, s, 1.0)
    r = np.clip(np.linalg.det(b / safe[:, None, None]) / 2.0, -1.0, 1.0)
    lam = q + 2.0 * s * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
    m = cov - lam[:, None, None] * np.eye(3)
    crosses = np.stack(
        [cross(m[:, 0], m[:, 1]), cross(m[:, 0], m[:, 2]), cross(m[:, 1], m[:, 2])],
        axis=1,
    )
    norms = np.linalg.norm(crosses, axis=2)
    pick = np.argmax(norms, axis=1)
    best = crosses[np.arange(n), pick]
    best_norm = norms[np.arange(n), pick]
    # A well-separated spectrum gives |cross| ~ (gap)^2 ~ s^2; far below that the rows are
    # nearly parallel and the direction is noise.
    ok = best_norm > 1e-6 * s * s
    out = np.empty((n, 3))
    out[ok] = best[ok] / best_norm[ok, None]
    if not np.all(ok):
        out[~ok] = np.linalg.eigh(cov[~ok])[1][:, :, 0]
    return out


def _levenberg_marquardt(
    evaluate: Callable[[_State], tuple[np.ndarray, np.ndarray]],
    apply: Callable[[_State, np.ndarray], _State],
    state: _State,
    iterations: int,
    step_tol: float = 1e-7,
    cost_tol: float = 1e-6,
) -> tuple[_State, np.ndarray]:
    """Minimise |res|^2 for a model whose `evaluate` gives residuals and their Jacobian and
    whose `apply` moves the state by a parameter step (it may re-base a local
    parameterisation). Stops when a step is below `step_tol` (metres or radians: far below
    any tolerance here) or lowers the cost by less than the fraction `cost_tol`. Returns the
    final state and residuals."""
    res, jac = evaluate(state)
    cost = float(res @ res)
    lam = 1e-3
    for _ in range(iterations):
        jtj = jac.T @ jac
        g = jac.T @ res
        damped = jtj + lam * np.diag(np.diag(jtj) + 1e-12)
        try:
            step = -np.linalg.solve(damped, g)
        except np.linalg.LinAlgError:
            break
        cand = apply(state, step)
        res_c, jac_c = evaluate(cand)
        cost_c = float(res_c @ res_c)
        if cost_c < cost:
            small = cost - cost_c <= cost_tol * cost or float(np.linalg.norm(step)) < step_tol
            state, res, jac, cost = cand, res_c, jac_c, cost_c
            lam = max(lam / 3.0, 1e-9)
            if small:
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    return state, res


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least-squares (least-norm when rank-deficient) solution of a x = b through the normal
    equations. LAPACK's multithreaded solver takes milliseconds on the tall, thin systems
    here and the normal equations microseconds; callers centre and scale their columns, so
    squaring the condition number costs no accuracy that matters."""
    return np.linalg.lstsq(a.T @ a, a.T @ b, rcond=None)[0]


def _median(a: np.ndarray) -> float:
    """np.median of a 1-D array, by partition: np.median's generic path costs 20 us a call,
    and the fits call it dozens of times a frame."""
    n = len(a)
    if n == 0:
        return float("nan")
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    part = np.partition(a, [h - 1, h])
    return float((part[h - 1] + part[h]) / 2.0)


def _column_quantiles(a: np.ndarray, qs: tuple[float, ...]) -> np.ndarray:
    """np.quantile(a, qs, axis=0) with its default linear interpolation, by partition (a
    third of np.quantile's 120 us on the fits' few hundred points)."""
    pos = np.asarray(qs) * (len(a) - 1)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, len(a) - 1)
    part = np.partition(a, np.unique(np.concatenate([lo, hi])), axis=0)
    return part[lo] + (part[hi] - part[lo]) * (pos - lo)[:, None]


def _rms(res: np.ndarray) -> float:
    return float(np.sqrt(np.mean(res * res))) if len(res) else float("inf")


# Solver steps per round when screening candidate axes on a subsample: enough to tell the
# right axis; the winner is then refined in full.
_SCREEN_ITERATIONS = 5
# Split-and-solve rounds when refining a rough axis on the normals (it settles in two or
# three).
_AXIS_FROM_NORMALS_ROUNDS = 5
# Candidate axes closer than this (cosine of ~15 deg) converge to the same fit: try one.
_SAME_AXIS_COS = 0.966
# Normals estimated on this many points suffice to find an object's axis directions.
_DIRECTION_SAMPLES = 300


def _subsample(n: int, limit: int) -> np.ndarray:
    """Every k-th index: a deterministic spread-out subset of at most `limit` of n."""
    return np.arange(0, n, max(1, int(np.ceil(n / limit))))


def _subset_normals(p: np.ndarray, neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of a deterministic subset of the points and their unoriented normals (with
    neighbourhoods from all the points): enough to estimate directions, at a fraction of
    the cost of all normals."""
    idx = _subsample(len(p), _DIRECTION_SAMPLES)
    k = int(min(max(neighbours, 3), len(p)))
    _, nb = cKDTree(p).query(p[idx], k=k)
    x = p[nb] - p[idx][:, None, :]
    return idx, _smallest_eigenvectors(_batched_covariance(x, np.full(len(idx), float(k))))


# --------------------------------------------------------------------------------------------
# Cylinder internals


# The robust rounds (fit, reclassify side / cap / outlier points, refit) stop when fewer than
# this fraction of the points change class, or after this many rounds.
_SETTLED_FRACTION = 0.01
_ROBUST_ROUNDS = 4
# A side arc narrower than this does not fix its circle: a visible cap's outline joins it.
_SHORT_ARC_DEG = 90.0


@dataclass(frozen=True)
class _Cyl:
    """A finite cylinder: unit axis, a point on it, radius, and its ends as axial coordinates
    measured from that point."""

    axis: np.ndarray
    point: np.ndarray
    radius: float
    lo: float
    hi: float


def _cylinder_axis_candidates(p: np.ndarray, neighbours: int) -> list[np.ndarray]:
    """Candidate axes, near-duplicates dropped: the normals' mode, refined by a plane fit to
    the points carrying it (a visible cap's normals all agree, and the plane through its
    points is accurate to a fraction of a degree); the least-scatter direction of the normals
    (side normals are orthogonal to the axis) and the principal axes, each refined on the
    normals (rough starts: a few degrees off, as noisy normals leave them)."""
    _, pca, _ = principal_axes(p)
    rough = [pca[:, i] for i in range(3)]
    found: list[np.ndarray] = []
    if len(p) >= 10:
        idx, normals = _subset_normals(p, neighbours)
        rough.insert(0, np.linalg.eigh(normals.T @ normals)[1][:, 0])
        found.append(_dominant_normal(p, idx, normals))
        found += [_axis_from_normals(a, normals) for a in rough]
    else:
        found = rough
    out: list[np.ndarray] = []
    for a in found:
        if all(abs(a @ b) < _SAME_AXIS_COS for b in out):
            out.append(_unit(a))
    return out


def _axis_from_normals(a: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """A cylinder axis near a from unoriented normals: the side's normals (nearer orthogonal
    to a than 45 deg) should be orthogonal to it and the caps' (nearer parallel) parallel, so
    the axis maximises sum_cap (n . a)^2 - sum_side (n . a)^2: the top eigenvector of
    S_cap - S_side, re-split and re-solved a few times."""
    for _ in range(_AXIS_FROM_NORMALS_ROUNDS):
        cos2 = (normals @ a) ** 2
        sign = np.where(cos2 > 0.5, 1.0, -1.0)
        m = (normals * sign[:, None]).T @ normals
        new = np.linalg.eigh(m)[1][:, 2]
        if abs(new @ a) > 1.0 - 1e-12:
            return new
        a = new
    return a


def _screen_cylinder_axes(
    p: np.ndarray,
    axes: list[np.ndarray],
    cfg: _CylinderConfig,
    max_radius_m: float = np.inf,
    free_axis: bool = True,
) -> list[tuple[float, np.ndarray]]:
    """(RMS, axis) of a quick fit on a subsample from each start axis, best first. Free axes
    for rough starts: a start a few degrees off ranks below wrong axes in a fixed-axis fit,
    yet converges to the right one. Fixed axes for starts known to be close: then only the
    trimmed algebraic circle, spanning the points along the axis (cheap, and enough to tell
    a cylinder from a surface that is none)."""
    sub = p[_subsample(len(p), _DIRECTION_SAMPLES)]
    screen = replace(cfg, iterations=_SCREEN_ITERATIONS)
    trials = []
    for a in axes:
        if free_axis:
            trial = _fit_cylinder_on_axis(sub, a, True, screen)
        else:
            quick = _trimmed_circle(sub, a, _away_from_ends(sub, a, cfg.band), screen)
            trial = None if quick is None else quick[0]
        if trial is not None and trial.radius <= max_radius_m:
            trials.append((_cylinder_primitive(sub, trial).rms_m, trial.axis))
    return sorted(trials, key=lambda tr: tr[0])


def _reject(d: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The components of the rows of d orthogonal to the unit vector a."""
    return d - (d @ a)[:, None] * a


def _radial(p: np.ndarray, cyl: _Cyl) -> tuple[np.ndarray, np.ndarray]:
    """Axial coordinate t (from cyl.point) and radial distance rho of each point."""
    d = p - cyl.point
    t = d @ cyl.axis
    return t, np.linalg.norm(d - t[:, None] * cyl.axis, axis=1)


def _kasa_circle(p: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Algebraic circle fit in the plane orthogonal to a (linear, no start needed): a point on
    the axis (at the points' mean height) and the radius."""
    u, w = _perp_basis(a)
    q = np.column_stack([p @ u, p @ w])
    m = q.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((q - m) ** 2, axis=1))))
    if not scale > 0.0:
        return None
    z = (q - m) / scale
    sol = _lstsq(np.column_stack([2.0 * z, np.ones(len(z))]), np.sum(z * z, axis=1))
    r2 = sol[2] + sol[:2] @ sol[:2]
    if not r2 > 0.0:
        return None
    centre2 = m + scale * sol[:2]
    along = float(p.mean(axis=0) @ a)
    return centre2[0] * u + centre2[1] * w + along * a, float(scale * np.sqrt(r2))


def _refine_cylinder(
    side: np.ndarray,
    top: np.ndarray,
    bottom: np.ndarray,
    cyl: _Cyl,
    free_axis: bool,
    iterations: int,
) -> _Cyl:
    """Levenberg-Marquardt on the side points' rho - r and the cap points' t - hi (t - lo):
    a visible cap's plane pins the axis direction far better than a partial arc does.

    Local parameters about the current axis a with basis (u, w): the tilt (alpha, beta) ->
    a + alpha u + beta w (only if free_axis), the shift (gamma, delta) -> point + gamma u +
    delta w, r, and lo / hi when that cap has points. Each step is re-based, and the point is
    kept at the side points' mean along the axis so that tilt and shift stay decoupled."""
    mean_side = side.mean(axis=0)
    has_lo, has_hi = len(bottom) > 0, len(top) > 0
    pts = np.concatenate([side, bottom, top])
    ns, nb = len(side), len(bottom)
    tilt = 2 if free_axis else 0
    jac = np.zeros((len(pts), tilt + 3 + has_lo + has_hi))
    jac[:ns, tilt + 2] = -1.0  # d(rho - r)/dr
    if has_lo:
        jac[ns : ns + nb, tilt + 3] = -1.0
    if has_hi:
        jac[ns + nb :, tilt + 3 + has_lo] = -1.0

    def evaluate(s: _Cyl) -> tuple[np.ndarray, np.ndarray]:
        # In the (u, w) basis of the plane orthogonal to the axis, rho is just the 2-D norm.
        u, w = _perp_basis(s.axis)
        local = (pts - s.point) @ np.column_stack([s.axis, u, w])
        t, duw = local[:, 0], local[:, 1:]
        rho = np.maximum(np.hypot(duw[:ns, 0], duw[:ns, 1]), 1e-12)
        radial = duw[:ns] / rho[:, None]
        if free_axis:
            jac[:ns, 0:2] = -t[:ns, None] * radial
            jac[ns:, 0:2] = duw[ns:]
        jac[:ns, tilt : tilt + 2] = -radial
        res = np.concatenate([rho - s.radius, t[ns : ns + nb] - s.lo, t[ns + nb :] - s.hi])
        return res, jac.copy()

    def apply(s: _Cyl, step: np.ndarray) -> _Cyl:
        a, c = s.axis, s.point
        u, w = _perp_basis(a)
        if free_axis:
            a = _unit(a + step[0] * u + step[1] * w)
            step = step[2:]
        c = c + step[0] * u + step[1] * w
        lo = s.lo + (step[3] if has_lo else 0.0)
        hi = s.hi + (step[3 + has_lo] if has_hi else 0.0)
        shift = float((mean_side - c) @ a)
        return _Cyl(a, c + shift * a, s.radius + float(step[2]), lo - shift, hi - shift)

    out, _ = _levenberg_marquardt(evaluate, apply, cyl, iterations)
    return out


def _away_from_ends(p: np.ndarray, a: np.ndarray, band: float) -> np.ndarray:
    """The points farther than `band` from both ends along a: a visible cap lies within the
    band of its end, and so do its points' noisy copies. All points for an object too short
    to leave any."""
    t = p @ a
    keep = (t > t.min() + band) & (t < t.max() - band)
    return keep if keep.sum() >= 5 else np.ones(len(p), dtype=bool)


def _trimmed_circle(
    p: np.ndarray, axis: np.ndarray, side: np.ndarray, cfg: _CylinderConfig
) -> tuple[_Cyl, np.ndarray] | None:
    """The algebraic circle about this axis through the `side` points, trimmed of outliers,
    as a cylinder spanning all the points along the axis; and the kept side points."""
    circle = _kasa_circle(p[side], axis)
    # The algebraic fit weighs a point by its squared power rho^2 - r^2, so the few cap points
    # that leak past the band (noise) pull it far inward: trim them before refining.
    for _ in range(_ROBUST_ROUNDS):
        if circle is None:
            return None
        rho = np.linalg.norm(_reject(p - circle[0], axis), axis=1)
        res = rho - circle[1]
        sigma = 1.4826 * _median(np.abs(res[side]))
        trimmed = side & (np.abs(res) <= max(cfg.sigmas * sigma, cfg.min_inlier))
        if trimmed.sum() < 5 or np.count_nonzero(trimmed != side) <= _SETTLED_FRACTION * len(p):
            break
        side = trimmed
        circle = _kasa_circle(p[side], axis)
    if circle is None:
        return None
    t = (p - circle[0]) @ axis
    return _Cyl(axis, circle[0], circle[1], float(t.min()), float(t.max())), side


def _fit_cylinder_on_axis(
    p: np.ndarray, axis: np.ndarray, free_axis: bool, cfg: _CylinderConfig
) -> _Cyl | None:
    """The cylinder about (or, if free_axis, starting from) this axis, or None if the points
    leave too little side to fit a circle. See `fit_cylinder` for the rules."""
    side = _away_from_ends(p, axis, cfg.band)
    start = _trimmed_circle(p, axis, side, cfg)
    if start is None:
        return None
    cyl, side = start
    top = bottom = np.zeros(len(p), dtype=bool)
    for round_ in range(_ROBUST_ROUNDS + 2):
        # The first round keeps the axis: until the caps are told apart, a short arc alone
        # lets a free axis wander, and the caps' points are then misclassified.
        free = free_axis and round_ > 0
        cyl = _refine_cylinder(p[side], p[top], p[bottom], cyl, free, cfg.iterations)
        t, rho = _radial(p, cyl)
        res = rho - cyl.radius
        sigma = 1.4826 * _median(np.abs(res[side]))
        threshold = max(cfg.sigmas * sigma, cfg.min_inlier)
        on_side = np.abs(res) <= threshold
        new_side = on_side & _away_from_ends(p, cyl.axis, cfg.band)
        if new_side.sum() < 5:
            return None
        # The rims: every point on the side counts here, the end bands included.
        lo_rim, hi_rim = float(t[on_side].min()), float(t[on_side].max())
        inside = rho < cyl.radius - threshold
        new_top = inside & (t > hi_rim - cfg.band)
        new_bottom = inside & (t < lo_rim + cfg.band)
        new_top &= new_top.sum() >= cfg.min_face
        new_bottom &= new_bottom.sum() >= cfg.min_face
        changed = (
            np.count_nonzero(new_side != side)
            + np.count_nonzero(new_top != top)
            + np.count_nonzero(new_bottom != bottom)
        )
        side, top, bottom = new_side, new_top, new_bottom
        if changed <= _SETTLED_FRACTION * len(p) and free == free_axis:
            break
    # A short visible arc of the side (a steep view: grazing pixels drop out) fixes the
    # circle's radius, and with it the axis's distance from the camera, poorly. Table 2's
    # camera, 70 deg above a can with the noise model, left 30-170 voxels over 40-50 deg, a
    # little outside the true surface, and radii came out 2-7 mm long. A visible cap's
    # outline is a whole circle: its points then join the side's on the circle. (The outline
    # lies inside the rim by up to the points' spacing: little on the pipeline's even voxel
    # grid, 1-2 mm on a cap sampled sparsely at random.)
    short_arc = _arc_span_deg(p[side], cyl) < _SHORT_ARC_DEG
    rim = np.zeros(len(p), dtype=bool)
    if short_arc:
        rim = _cap_rim(p, cyl, top) | _cap_rim(p, cyl, bottom)
    if rim.any():
        cyl = _refine_cylinder(p[side | rim], p[top], p[bottom], cyl, False, cfg.iterations)
        t, _ = _radial(p, cyl)  # the refinement re-bases the axis point
        lo_rim, hi_rim = float(t[on_side].min()), float(t[on_side].max())
    # A cap's end is its plane across the axis, the least-squares (mean) position of its
    # points, from the final classification; an end seen only as a rim is the extreme side
    # point.
    return replace(
        cyl,
        lo=float(t[bottom].mean()) if bottom.any() else lo_rim,
        hi=float(t[top].mean()) if top.any() else hi_rim,
    )


def _arc_span_deg(p: np.ndarray, cyl: _Cyl) -> float:
    """The angle the points cover around the axis: 360 deg less the widest empty gap."""
    u, w = _perp_basis(cyl.axis)
    d = p - cyl.point
    angle = np.sort(np.arctan2(d @ w, d @ u))
    if len(angle) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([angle, angle[:1] + 2.0 * np.pi]))
    return float(np.degrees(2.0 * np.pi - gaps.max()))


def _cap_rim(p: np.ndarray, cyl: _Cyl, cap: np.ndarray) -> np.ndarray:
    """The points of a visible cap on its outline: the vertices of the cap's convex hull in
    the plane across the axis."""
    out = np.zeros(len(p), dtype=bool)
    if cap.sum() < 8:
        return out
    idx = np.flatnonzero(cap)
    u, w = _perp_basis(cyl.axis)
    q = np.column_stack([p[idx] @ u, p[idx] @ w])
    with contextlib.suppress(QhullError):  # a cap seen edge-on is a line: no outline
        out[idx[ConvexHull(q).vertices]] = True
    return out


def _cylinder_primitive(p: np.ndarray, cyl: _Cyl, sense: np.ndarray | None = None) -> Primitive:
    a = cyl.axis
    centre = cyl.point + a * (cyl.lo + cyl.hi) / 2.0
    a = _positive_largest(a) if sense is None else (a if a @ sense >= 0.0 else -a)
    u, w = _perp_basis(a)
    half = (cyl.hi - cyl.lo) / 2.0
    d = p - centre
    z = d @ a
    rho = np.linalg.norm(d - z[:, None] * a, axis=1)
    dist = _box_like_distance(np.column_stack([rho - cyl.radius, np.abs(z) - half]))
    dims: dict[str, float | tuple[float, float, float]] = {
        "radius_m": cyl.radius,
        "height_m": cyl.hi - cyl.lo,
    }
    return Primitive("cylinder", centre, np.column_stack([u, w, a]), dims, _rms(dist))


def _box_like_distance(o: np.ndarray) -> np.ndarray:
    """Unsigned distance to the surface of a convex set given per-point signed gaps o (N, m)
    to its bounding slabs (positive outside), as for a box or a capped cylinder."""
    outside = np.linalg.norm(np.maximum(o, 0.0), axis=1)
    inside = np.minimum(np.max(o, axis=1), 0.0)
    return np.abs(outside + inside)


# --------------------------------------------------------------------------------------------
# Box internals


@dataclass(frozen=True)
class _BoxConfig:
    band: float
    thin: float
    min_face: int
    area_slack: float


# Normals within this angle of each other count as one face's (sampled normals scatter by a
# few degrees under noise; a box's faces are 90 deg apart).
_SAME_FACE_COS = math.cos(math.radians(10.0))
# The plane fit to a face's points replaces its mode normal unless it turns it this far.
_PLANE_AGREES_COS = math.cos(math.radians(20.0))
# Footprint rectangles whose directions differ less than this are one candidate; at most so
# many candidates are ranked.
_SAME_DIRECTION_COS = math.cos(math.radians(1.0))
_MAX_RECTANGLES = 8
_DIRECTION_BIN_RAD = math.radians(0.25)  # hull edges this close in angle are one direction
# Box orientations whose RMS differ by less than this fraction plus this length fit alike.
_RMS_TIE = 0.05
_RMS_TIE_M = 1e-4
# Of the points within the band of an end, at least this share must lie in the face's
# interior for the end to be a face (the rest: edges of the neighbouring faces).
_FACE_INTERIOR_SHARE = 0.2
# Face assignment and rotation steps for a box: from a start a few degrees off the first
# step does nearly all the work; from a rough one (noisy normals on small faces, tens of
# degrees off) the faces' points sort themselves out over several.
_BOX_REFINE_ROUNDS = 6
_BOX_SETTLED_RAD = 1e-4  # a smaller rotation step moves a 0.1 m face by under 0.01 mm


def _dominant_normal(p: np.ndarray, idx: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The normal direction shared by the most of the sampled points p[idx] (within 10 deg):
    the normal of the largest visible face. Refined by the least-variance direction of the
    points that carry it (a plane fit averages out the noise of single normals)."""
    agree = np.abs(normals @ normals.T) > _SAME_FACE_COS
    mode = int(np.argmax(agree.sum(axis=1)))
    members = p[idx[agree[mode]]]
    n = normals[mode]
    if len(members) >= 3:
        q = members - members.mean(axis=0)
        refined = np.linalg.eigh(q.T @ q)[1][:, 0]
        if abs(refined @ n) > _PLANE_AGREES_COS:
            n = refined
    return _unit(n)


def _rectangle_directions(q: np.ndarray, slack: float) -> list[np.ndarray]:
    """Unit 2-D directions of the footprint's bounding rectangles within (1 + slack) of the
    least area, by rotating calipers: the least rectangle has a side flush with a hull edge."""
    try:
        hull = q[ConvexHull(q).vertices]
    except QhullError:
        # A collinear footprint (one vertical face seen edge-on from above): its line.
        centred = q - q.mean(axis=0)
        return [np.linalg.eigh(centred.T @ centred)[1][:, 1]]
    edges = np.roll(hull, -1, axis=0) - hull
    # A rectangle flush with an edge is flush with its normal too: directions count modulo
    # 90 deg. One edge per bin of that angle: a round footprint's hull has hundreds of edges.
    angle = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2.0)
    _, first = np.unique(np.round(angle / _DIRECTION_BIN_RAD), return_index=True)
    angle = angle[first]
    dirs = np.column_stack([np.cos(angle), np.sin(angle)])
    perp = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    area = np.ptp(hull @ dirs.T, axis=0) * np.ptp(hull @ perp.T, axis=0)
    order = np.argsort(area)
    chosen: list[np.ndarray] = []
    for i in order:
        if area[i] > area[order[0]] * (1.0 + slack) + 1e-18:
            break
        if all(abs(dirs[i] @ e) < _SAME_DIRECTION_COS for e in chosen):
            chosen.append(dirs[i])
        if len(chosen) >= _MAX_RECTANGLES:
            break
    return chosen


@dataclass(frozen=True)
class _BoxFaces:
    """Per box axis, in centred box coordinates: the low and high ends, whether a face is seen
    there, and whether the size along the axis is observed at all (1.0) or not (0.0: one
    face only, lo == hi on that face)."""

    lo: np.ndarray
    hi: np.ndarray
    face_lo: np.ndarray
    face_hi: np.ndarray
    observed: np.ndarray


def _box_faces(local: np.ndarray, cfg: _BoxConfig) -> _BoxFaces:
    """The ends of the box along each of its axes, from box-aligned points. See `fit_box`."""
    lo, hi = local.min(axis=0), local.max(axis=0)
    out_lo, out_hi = lo.copy(), hi.copy()
    face_lo, face_hi = np.zeros(3, dtype=bool), np.zeros(3, dtype=bool)
    observed = np.ones(3)
    q01, q99 = _column_quantiles(local, (0.01, 0.99))
    for k in range(3):
        s = local[:, k]
        if q99[k] - q01[k] < cfg.thin:
            out_lo[k] = out_hi[k] = _median(s)
            observed[k] = 0.0
            continue
        # The neighbouring faces' points lie within the band of the extremes.
        interior = _within(local, k, lo + cfg.band, hi - cfg.band)
        for is_hi, slab in ((False, s < lo[k] + cfg.band), (True, s > hi[k] - cfg.band)):
            face = slab & interior
            # A face fills its slab's interior; the edges of faces orthogonal to it only
            # reach the slab's rim, so a count of interior points tells the two apart.
            if face.sum() >= cfg.min_face and face.sum() >= _FACE_INTERIOR_SHARE * slab.sum():
                (out_hi if is_hi else out_lo)[k] = _median(s[face])
                (face_hi if is_hi else face_lo)[k] = True
    return _BoxFaces(out_lo, out_hi, face_lo, face_hi, observed)


def _within(local: np.ndarray, k: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points strictly between lo and hi on the two axes other than k."""
    i, j = (1, 2) if k == 0 else ((0, 2) if k == 1 else (0, 1))
    a, b = local[:, i], local[:, j]
    return (a > lo[i]) & (a < hi[i]) & (b > lo[j]) & (b < hi[j])


def _quick_box_rms(pc: np.ndarray, axes: np.ndarray) -> float:
    """RMS distance to the tight box of the points in these axes: enough to rank
    orientations."""
    local = pc @ axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    return _rms(_box_like_distance(np.abs(local - (lo + hi) / 2.0) - (hi - lo) / 2.0))


def _refine_box_axes(
    pc: np.ndarray, axes: np.ndarray, up: np.ndarray | None, cfg: _BoxConfig
) -> np.ndarray:
    """Gauss-Newton on the box's rotation from its visible faces' points: each point p of the
    face with axis e at offset c should satisfy p . e' = c, with e' = e + omega x e for a small
    rotation omega, which is linear in (omega, c): p . e + omega . (e x p) = c. With `up`,
    omega is about up only (the support fixes the rest). A rotation the faces leave free (a
    single face's spin about its normal) gets no step (least-norm solution)."""
    for _ in range(_BOX_REFINE_ROUNDS):
        local = pc @ axes
        f = _box_faces(local, cfg)
        blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (A rows of omega, b) per face
        for k in range(3):
            # A face's own points only: its strips along the edges also hold the neighbouring
            # faces' points, which lie across the plane and would tilt it.
            inside = _within(local, k, f.lo + cfg.band, f.hi - cfg.band)
            ends = [f.lo[k]] if not f.observed[k] else []
            ends += [f.lo[k]] * bool(f.face_lo[k]) + [f.hi[k]] * bool(f.face_hi[k])
            for end in ends:
                on = inside & (np.abs(local[:, k] - end) <= cfg.band)
                if on.sum() >= cfg.min_face:
                    pts, e = pc[on], axes[:, k]
                    blocks.append((cross(np.broadcast_to(e, pts.shape), pts), -(pts @ e)))
        if not blocks:
            break
        rows = sum(len(b) for _, b in blocks)
        dof = 3 if up is None else 1
        a_mat = np.zeros((rows, dof + len(blocks)))
        b_vec = np.empty(rows)
        start = 0
        for i, (ep, b) in enumerate(blocks):
            stop = start + len(b)
            a_mat[start:stop, :dof] = ep if up is None else (ep @ up)[:, None]
            a_mat[start:stop, dof + i] = -1.0
            b_vec[start:stop] = b
            start = stop
        x = _lstsq(a_mat, b_vec)
        omega = x[:3] if up is None else x[0] * up
        axes = _rotation(omega) @ axes
        if float(np.linalg.norm(omega)) < _BOX_SETTLED_RAD:
            break
    return axes


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(omega))
    if angle < 1e-15:
        return np.eye(3)
    k = omega / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def _box_primitive(p: np.ndarray, axes: np.ndarray, cfg: _BoxConfig) -> Primitive:
    m = p.mean(axis=0)
    local = (p - m) @ axes
    f = _box_faces(local, cfg)
    centre_local = (f.lo + f.hi) / 2.0
    size = f.hi - f.lo
    o = np.abs(local - centre_local) - size / 2.0
    return Primitive(
        "box",
        m + axes @ centre_local,
        axes,
        {"size_m": tuple(float(x) for x in size), "size_observed": tuple(f.observed.tolist())},
        _rms(_box_like_distance(o)),
    )


def _fit_box_with_up(
    p: np.ndarray, up: np.ndarray, up_is_known: bool, cfg: _BoxConfig
) -> Primitive:
    """The box with one axis along `up` (refined unless `up_is_known`): calipers candidates
    ranked by a quick RMS, the best refined on its faces."""
    pc = p - p.mean(axis=0)
    u, w = _perp_basis(up)
    q = pc @ np.column_stack([u, w])
    sub = pc[_subsample(len(pc), _DIRECTION_SAMPLES)]  # ranking needs no more
    ranked = []
    for d in _rectangle_directions(q, cfg.area_slack):  # least area first
        e1 = d[0] * u + d[1] * w
        axes = np.column_stack([e1, cross(up, e1), up])
        ranked.append((_quick_box_rms(sub, axes), axes))
    # The least RMS, or the least area among RMS ties: on a single face every rectangle's
    # box fits as well, and only the footprint's area tells the face's own orientation.
    least = min(rms for rms, _ in ranked)
    axes = next(a for rms, a in ranked if rms <= least * (1.0 + _RMS_TIE) + _RMS_TIE_M)
    axes = _refine_box_axes(pc, axes, up if up_is_known else None, cfg)
    # The same cloud gives the same frame: column 0's largest component positive.
    e1, e3 = _positive_largest(axes[:, 0]), axes[:, 2]
    return _box_primitive(p, np.column_stack([e1, cross(e3, e1), e3]), cfg)


# --------------------------------------------------------------------------------------------
# fit_best's plausibility rules

# A cylinder lying on the support has its axis level to within this angle (sine).
_LYING_TILT_SIN = math.sin(math.radians(5.0))


def _lying_cylinder(
    p: np.ndarray, box: Primitive, max_rms_m: float, max_diameter_m: float
) -> Primitive | None:
    """A cylinder lying on the support, its axis along one of the horizontal axes of the box
    standing there (the footprint of a lying cylinder is a rectangle along its axis). The
    horizontal axes are screened on a subsample; the full fit, axis free, only runs when the
    screen fits within max_rms_m: a curved side that a box fits within the tolerance (a thin
    can) is then still told apart.

    A screened circle wider than `max_diameter_m` (a radius of twice the largest plausible
    one) is passed over: a box's flat face fits a circle of metres (the block seen face-on:
    131 km) within the tolerance, and the full fit that then ran cost 3-19 ms a frame, only
    for fit_best to reject its size."""
    level = [box.axes[:, 0], box.axes[:, 1]]  # a lying can's footprint is along its axis
    trials = _screen_cylinder_axes(
        p, level, _CYLINDER_DEFAULTS, max_radius_m=max_diameter_m, free_axis=False
    )
    if not trials or trials[0][0] > max_rms_m:
        return None
    try:
        fit = fit_cylinder(p, trials[0][1], refine_axis=True)
    except FitError:
        return None
    # Lying on the support means a level axis; a free axis that tilts away is fitting some
    # other curved surface (a cone's flank, say).
    return fit if abs(fit.axes[:, 2] @ box.axes[:, 2]) <= _LYING_TILT_SIN else None


def _sizes_plausible(f: Primitive, lo: float, hi: float) -> bool:
    dims = {k: np.asarray(v, dtype=float) for k, v in f.dims.items()}
    if f.kind == "sphere":
        sizes = [2.0 * dims["radius_m"]]
    elif f.kind == "cylinder":
        sizes = [2.0 * dims["radius_m"], dims["height_m"]]
    else:
        sizes = list(dims["size_m"][dims["size_observed"] > 0.0])
    return all(lo <= s <= hi for s in sizes)


# A cylinder's or sphere's diameter over the widest extent of its points across its axis (a
# sphere's: across the mean direction of its points from its centre): a camera that sees 90 deg
# of the circumference sees a chord of 0.71 diameters (ratio 1.41), and a sphere from any
# distance shows its whole disc unless something hides it. A fit to a flat cap and a sliver
# of side can make the cap a sliver of a far wider cylinder (67 mm radius for a 28 mm cap,
# ratio 2.4); the gently curved face of a rock fitted a 146 mm sphere to a 56 mm patch.
_MAX_DIAMETER_OVER_EXTENT = 1.5


def _footprint_plausible(f: Primitive, p: np.ndarray) -> bool:
    """A cylinder or sphere is no wider than `_MAX_DIAMETER_OVER_EXTENT` times its points'
    widest extent across its axis (over four directions 45 deg apart). True for boxes."""
    if f.kind == "cylinder":
        across = f.axes[:, :2]
    elif f.kind == "sphere":
        mean = (p - f.centre).mean(axis=0)
        if not np.linalg.norm(mean) > 1e-9:
            return True  # points all round the centre: the whole sphere is seen
        across = np.column_stack(_perp_basis(_unit(mean)))
    else:
        return True
    local = (p - f.centre) @ across
    c = math.sqrt(0.5)
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [c, c], [c, -c]])
    extent = float(np.ptp(local @ dirs.T, axis=0).max())
    return 2.0 * float(np.asarray(f.dims["radius_m"])) <= _MAX_DIAMETER_OVER_EXTENT * extent


def _arc_deg(f: Primitive, p: np.ndarray) -> float:
    """The angle of a sphere's or cylinder's surface the points cover: the cylinder's arc
    around its axis (points off the axis by over half the radius: a cap's middle has no
    angle), the sphere's cap (twice the widest angle from the mean direction). 360 for other
    kinds."""
    d = p - f.centre
    if f.kind == "cylinder":
        local = d @ f.axes[:, :2]
        radius = float(np.asarray(f.dims["radius_m"]))
        far = np.hypot(local[:, 0], local[:, 1]) > 0.5 * radius
        if far.sum() < 2:
            return 0.0
        angle = np.sort(np.arctan2(local[far, 1], local[far, 0]))
        gaps = np.diff(np.concatenate([angle, angle[:1] + 2.0 * np.pi]))
        return math.degrees(2.0 * np.pi - float(gaps.max()))
    if f.kind == "sphere":
        u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        mean = u.mean(axis=0)
        if not np.linalg.norm(mean) > 1e-9:
            return 360.0
        cos = np.clip(u @ (mean / np.linalg.norm(mean)), -1.0, 1.0)
        return math.degrees(2.0 * float(np.arccos(cos.min())))
    return 360.0


def _behind_surface(f: Primitive, p: np.ndarray, view: np.ndarray, tol: float) -> bool:
    centroid = p.mean(axis=0)
    sight = centroid - view
    dist = float(np.linalg.norm(sight))
    if not dist > 0.0:
        return True
    return float((f.centre - centroid) @ sight) / dist >= -tol
