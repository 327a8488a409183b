"""A seeded depth noise model for the simulated RGB-D cameras.

pybullet renders perfect depth; a real camera does not. The parameters (`[sim.noise]`,
`config.schema.DepthNoiseSettings`) mimic an active stereo RGB-D camera like the Intel RealSense
D435, whose depth is triangulated from a disparity, and the model reproduces its main effects,
applied in this order:

1. Grazing-angle dropout. Stereo matching fails where a surface is seen nearly edge-on. Normals
   come from the deprojected depth (cross product of neighbour differences); a pixel whose
   normal makes an angle above `grazing_angle_deg` with its viewing ray is dropped with
   probability `grazing_dropout`.
2. Edge dropout. Matching also fails beside depth discontinuities (occlusion boundaries): a
   pixel with a 4-neighbour more than `edge_jump_m` nearer or farther, or with no reading, is
   dropped with probability `edge_dropout`.
3. Axial Gaussian noise, sigma(z) = sigma_base_m + sigma_quadratic_per_m * z^2. A stereo
   camera's depth error grows with z^2 because a fixed sub-pixel disparity error maps to
   dz = z^2 dd / (fx b).
4. Disparity quantisation. The camera reports disparity d = fx b / z in steps of
   `disparity_step_px` (sub-pixel interpolation, 1/8 px on the D435); z comes back from the
   quantised d, so the depth step also grows with z^2. A step of 0 turns this off.
5. Storage quantisation to `depth_unit_m` (the 16-bit millimetre PNG the frames are kept in).

Both dropout masks are decided on the input's geometry, not on holes the model itself makes:
a grazing-angle hole is not a depth edge in the scene, and chaining them would let dropout
spread across a tilted surface. Normals use, per image axis, the neighbour on the same side of
any discontinuity (the one with the smaller depth change), so a depth step does not look like a
grazing surface to the pixels beside it; the edge rule handles those.

0 means "no reading" in input and output; zeros stay zero and no reading is ever created. The
model is pure numpy: no I/O, no pybullet. Whether it runs is the caller's choice
(`settings.enabled`); the random stream is the caller's `np.random.Generator`.
"""

from __future__ import annotations

import math

import numpy as np

from config.schema import DepthNoiseSettings
from drivers.types import CameraIntrinsics

DEFAULT_DEPTH_UNIT_M = 0.001  # the 16-bit millimetre depth PNG


def apply_depth_noise(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    settings: DepthNoiseSettings,
    rng: np.random.Generator,
    depth_unit_m: float = DEFAULT_DEPTH_UNIT_M,
) -> np.ndarray:
    """A noisy copy of `depth_m` ((H, W) metric depth along the optical axis, 0 = no reading).

    Returns a new float32 (H, W) array, 0 = no reading; `depth_m` is not modified. Non-finite
    or negative input pixels count as no reading. The same input, settings and generator state
    give the same output.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D (H, W) array, got shape {depth.shape}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth shape {depth.shape} does not match the intrinsics "
            f"({intrinsics.height}, {intrinsics.width})"
        )
    if not depth_unit_m > 0.0:
        raise ValueError(f"depth_unit_m must be positive, got {depth_unit_m}")

    # A C-ordered float32 copy: the caller's array is never touched, float32 is what frames
    # carry, and flat pixel indices below mean the same pixel in every array.
    z = np.array(depth, dtype=np.float32, order="C", copy=True)
    valid = np.isfinite(z) & (z > 0.0)
    z[~valid] = 0.0

    # (1), (2): both masks read the clean geometry (see the module docstring), so both are
    # computed before either is applied. One uniform draw per candidate pixel, in a fixed
    # order, so the output depends only on the input, the settings and the generator's state.
    # A dropout probability of 0 skips its mask (and its draws) altogether.
    keep = valid.copy()
    grazing = (
        _grazing_mask(z, valid, intrinsics, settings.grazing_angle_deg)
        if settings.grazing_dropout > 0.0
        else None
    )
    edges = _edge_mask(z, valid, settings.edge_jump_m) if settings.edge_dropout > 0.0 else None
    if grazing is not None:
        _drop(keep, grazing, settings.grazing_dropout, rng)
    if edges is not None:
        _drop(keep, edges, settings.edge_dropout, rng)

    # Work on the surviving pixels only, in place, in float32: its 7 digits resolve 0.1 um at
    # 1 m, far below any step of the model, and it is twice as fast as float64 here.
    zk = z[keep]

    # (3) Axial noise whose sigma grows with z^2, as a stereo camera's does.
    noise = rng.standard_normal(zk.shape, dtype=np.float32)
    noise *= settings.sigma_base_m + settings.sigma_quadratic_per_m * zk * zk
    zk += noise

    # Noise may push z to <= 0 and the quantisation below may give 0 or inf; those divisions
    # are expected, and every such result is turned into "no reading" at the end.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # (4) Disparity quantisation: depth is triangulated from a disparity with finite
        # sub-pixel resolution. z <= 0 gives d <= 0 or inf and a disparity that rounds to 0 is
        # beyond the camera's range (z = inf): all dropped below.
        step = settings.disparity_step_px
        if step > 0.0:
            fb = np.float32(intrinsics.fx * settings.baseline_m)  # px * m
            d = np.divide(fb, zk)
            d *= np.float32(1.0 / step)
            np.rint(d, out=d)
            d *= np.float32(step)
            zk = np.divide(fb, d, out=d)

        # (5) Storage in whole depth units.
        zk *= np.float32(1.0 / depth_unit_m)
        np.rint(zk, out=zk)
        zk *= np.float32(depth_unit_m)
        # Results <= 0, inf or NaN are no reading.
        zk[~((zk > 0.0) & (zk < np.inf))] = 0.0

    out = np.zeros(z.shape, dtype=np.float32)
    out[keep] = zk
    return out


def _drop(keep: np.ndarray, candidates: np.ndarray, p: float, rng: np.random.Generator) -> None:
    """Clear `keep` on each candidate pixel still kept, independently with probability p."""
    idx = np.flatnonzero(candidates & keep)
    if idx.size == 0:
        return
    np.put(keep, idx[rng.random(idx.size) < p], False)  # flat C-order indices, like flatnonzero


def _edge_mask(z: np.ndarray, valid: np.ndarray, jump_m: float) -> np.ndarray:
    """Valid pixels with a 4-neighbour that has no reading or differs by more than jump_m.

    The image border is not a discontinuity: pixels outside the image are not neighbours.
    """
    # A pair of neighbours is a break if either has no reading or their depths differ by more
    # than the jump; both pixels of a breaking pair are marked.
    brk_u = ~(valid[:, 1:] & valid[:, :-1]) | (np.abs(z[:, 1:] - z[:, :-1]) > jump_m)
    brk_v = ~(valid[1:, :] & valid[:-1, :]) | (np.abs(z[1:, :] - z[:-1, :]) > jump_m)
    edge = np.zeros_like(valid)
    edge[:, 1:] |= brk_u
    edge[:, :-1] |= brk_u
    edge[1:, :] |= brk_v
    edge[:-1, :] |= brk_v
    return edge & valid


def _grazing_mask(
    z: np.ndarray, valid: np.ndarray, intrinsics: CameraIntrinsics, angle_deg: float
) -> np.ndarray:
    """Valid pixels whose surface normal makes an angle above angle_deg with the viewing ray.

    The normal at a pixel is that of the plane through its deprojected point and one neighbour
    along each image axis: the cross product of the two neighbour differences. It is computed
    in inverse depth, where it is cheap: with P = z q, q = ((u - cx) / fx, (v - cy) / fy, 1),
    a plane n . P = delta has w = 1 / z = (n . q) / delta, affine in (u, v). So the plane
    through the three points has n / delta = (fx w_u, fy w_v, w - fx w_u qx - fy w_v qy), with
    w_u, w_v the one-pixel differences of w (exact, not an approximation), and n . q / delta = w.
    """
    h, w_px = z.shape
    qx = ((np.arange(w_px, dtype=np.float32) - np.float32(intrinsics.cx)) / intrinsics.fx)[None, :]
    qy = ((np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / intrinsics.fy)[:, None]
    inv = np.zeros_like(z)
    np.divide(1.0, z, out=inv, where=valid)

    slope_u = _slope(inv, valid, axis=1)
    slope_v = _slope(inv, valid, axis=0)
    if slope_u is None or slope_v is None:
        return np.zeros_like(valid)
    (wu, has_u), (wv, has_v) = slope_u, slope_v

    nx = wu
    nx *= np.float32(intrinsics.fx)
    ny = wv
    ny *= np.float32(intrinsics.fy)
    nz = inv - nx * qx - ny * qy
    # angle > threshold  <=>  |n . q| < cos(threshold) |n| |q|; squared, to spare the square
    # roots and the arccos.
    n2 = nx * nx
    n2 += ny * ny
    n2 += nz * nz
    n2 *= (qx * qx + qy * qy + np.float32(1.0)) * np.float32(math.cos(math.radians(angle_deg)) ** 2)
    grazing = inv * inv < n2
    # Where a pixel has no neighbour with a reading along an axis its normal is unknown: keep.
    grazing &= has_u
    grazing &= has_v
    grazing &= valid
    return grazing


def _slope(inv: np.ndarray, valid: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray] | None:
    """One-pixel difference of `inv` along `axis` at each pixel, and where one exists.

    Of the forward and backward neighbour (both with a reading), the one with the smaller
    change is used: on a smooth surface both are on it, and beside a depth step it is the one
    on the same surface (the step is the edge rule's business, not a grazing surface). Both
    are differences in the +axis direction, so they estimate the same slope. Returns None when
    the axis has a single pixel.
    """
    if inv.shape[axis] < 2:
        return None
    # Pixels 0..n-2 ("lo"), 1..n-1 ("hi") and the last pixel along `axis`.
    lo = (slice(None), slice(None, -1)) if axis == 1 else (slice(None, -1), slice(None))
    hi = (slice(None), slice(1, None)) if axis == 1 else (slice(1, None), slice(None))
    last = (slice(None), slice(-1, None)) if axis == 1 else (slice(-1, None), slice(None))

    # d[k] = inv[k + 1] - inv[k], defined where both pixels have a reading; its size is +inf
    # where not, so "smaller change" also means "exists".
    ok = valid[hi] & valid[lo]
    d = inv[hi] - inv[lo]
    size = np.abs(d)
    size[~ok] = np.inf

    # Pixel k's forward difference is d[k] (none for the last pixel), its backward one d[k-1]
    # (none for the first). Start from forward everywhere, then for pixels 1..n-1 take the
    # backward one where its change is strictly smaller (for the last: wherever it exists).
    size_f_hi = np.empty_like(size)  # forward change of pixels 1..n-1
    size_f_hi[lo] = size[hi]
    size_f_hi[last] = np.inf
    slope = np.empty_like(inv)
    slope[lo] = d
    slope[last] = 0.0
    np.copyto(slope[hi], d, where=size < size_f_hi)

    has = np.zeros_like(valid)  # some neighbour along the axis has a reading too
    has[lo] = ok
    has[hi] |= ok
    return slope, has
