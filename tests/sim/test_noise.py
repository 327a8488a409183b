"""The depth noise model against analytic expectations.

The truths here come from geometry and statistics, not from the code: a plane n . P = delta
seen through a pinhole has depth z = delta / (n . q) and a viewing angle arccos(|n . q| / |q|)
at each pixel; the sample std of N Gaussian draws is sigma to within about sigma / sqrt(2 N);
stereo depth levels are fx b / (k step) for integer k.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings
from config.schema import DepthNoiseSettings
from drivers.types import CameraIntrinsics
from sim.noise import apply_depth_noise

# Every effect off; each test turns on the one it checks. The depth unit is tiny so that
# storage quantisation does not hide what a test measures.
QUIET = DepthNoiseSettings(
    enabled=True,
    seed=0,
    sigma_base_m=0.0,
    sigma_quadratic_per_m=0.0,
    grazing_angle_deg=75.0,
    grazing_dropout=0.0,
    edge_jump_m=0.01,
    edge_dropout=0.0,
    disparity_step_px=0.0,
    baseline_m=0.05,
)
TINY_UNIT = 1e-9
# The D435-like parameters as shipped: a test of the whole model with them.
SHIPPED = load_settings().sim.noise


def intrinsics(width: int, height: int, f: float) -> CameraIntrinsics:
    return CameraIntrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def rays(k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """q = (qx, qy, 1) through each pixel centre, as (H, W) arrays qx, qy."""
    v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
    return (u - k.cx) / k.fx, (v - k.cy) / k.fy


def tilted_plane(k: CameraIntrinsics, z0: float, tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Depth of a plane through (0, 0, z0) whose normal is turned tilt_deg from the optical
    axis about the camera's y axis, and the true angle between normal and ray at each pixel."""
    a = math.radians(tilt_deg)
    n = np.array([math.sin(a), 0.0, math.cos(a)])
    delta = n[2] * z0
    qx, qy = rays(k)
    nq = n[0] * qx + n[1] * qy + n[2]
    assert np.all(nq > 0), "plane must lie in front of the camera over the whole image"
    depth = delta / nq
    angle = np.degrees(np.arccos(np.abs(nq) / np.sqrt(qx * qx + qy * qy + 1.0)))
    return depth.astype(np.float32), angle


def flat(k: CameraIntrinsics, z: float) -> np.ndarray:
    return np.full((k.height, k.width), z, dtype=np.float32)


def scene(k: CameraIntrinsics) -> np.ndarray:
    """A tilted table, a box on it and a hole with no reading: every effect has work to do."""
    depth, _ = tilted_plane(k, 0.6, 60.0)
    depth[k.height // 4 : k.height // 2, k.width // 4 : k.width // 2] = 0.45
    depth[: k.height // 8, : k.width // 8] = 0.0
    return depth


# -- determinism -------------------------------------------------------------------------------


def test_same_seed_same_output_different_seed_different_output() -> None:
    k = intrinsics(160, 120, 150.0)
    depth = scene(k)
    a = apply_depth_noise(depth, k, SHIPPED, np.random.default_rng(7))
    b = apply_depth_noise(depth, k, SHIPPED, np.random.default_rng(7))
    c = apply_depth_noise(depth, k, SHIPPED, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# -- Gaussian noise ----------------------------------------------------------------------------


@pytest.mark.parametrize("z", [0.5, 1.0])
def test_noise_std_on_a_fronto_parallel_plane_matches_sigma(z: float) -> None:
    s = replace(QUIET, sigma_base_m=0.0005, sigma_quadratic_per_m=0.0015)
    k = intrinsics(640, 480, 600.0)
    out = apply_depth_noise(flat(k, z), k, s, np.random.default_rng(1), depth_unit_m=TINY_UNIT)
    err = out.astype(np.float64) - z
    sigma = 0.0005 + 0.0015 * z * z
    n = err.size
    assert np.count_nonzero(out) == n  # no dropout asked for, none happened
    # std of the sample std is sigma / sqrt(2 n), 0.13 % here: 2 % is a wide margin.
    assert np.std(err) == pytest.approx(sigma, rel=0.02)
    assert abs(np.mean(err)) < 5.0 * sigma / math.sqrt(n)


def test_noise_std_grows_by_the_predicted_quadratic_ratio() -> None:
    base, quad = 0.0002, 0.004
    s = replace(QUIET, sigma_base_m=base, sigma_quadratic_per_m=quad)
    k = intrinsics(640, 480, 600.0)
    rng = np.random.default_rng(2)
    std = {
        z: np.std(apply_depth_noise(flat(k, z), k, s, rng, depth_unit_m=TINY_UNIT) - z)
        for z in (0.5, 1.0)
    }
    predicted = (base + quad * 1.0**2) / (base + quad * 0.5**2)  # 3.5
    assert std[1.0] / std[0.5] == pytest.approx(predicted, rel=0.03)


@settings(max_examples=25, deadline=None)
@given(
    z=st.floats(0.2, 3.0),
    base=st.floats(0.0, 0.005),
    quad=st.floats(0.0, 0.01),
    seed=st.integers(0, 2**32 - 1),
)
def test_noise_std_matches_sigma_for_any_parameters(
    z: float, base: float, quad: float, seed: int
) -> None:
    sigma = base + quad * z * z
    if sigma < 1e-5:  # below what float32 depth resolves well at a few metres
        return
    s = replace(QUIET, sigma_base_m=base, sigma_quadratic_per_m=quad)
    k = intrinsics(200, 200, 200.0)
    out = apply_depth_noise(flat(k, z), k, s, np.random.default_rng(seed), depth_unit_m=TINY_UNIT)
    kept = out[out > 0].astype(np.float64)
    assert kept.size >= 0.99 * out.size  # only a 4+ sigma draw to z <= 0 may be lost
    # 40k samples: the sample std is within 0.35 % (1 sigma) of the truth.
    assert np.std(kept - z) == pytest.approx(sigma, rel=0.03)


# -- grazing-angle dropout ---------------------------------------------------------------------


def test_a_plane_at_80_degrees_loses_every_pixel_a_fronto_parallel_one_none() -> None:
    s = replace(QUIET, grazing_angle_deg=75.0, grazing_dropout=1.0)
    k = intrinsics(64, 48, 600.0)
    tilted, angle = tilted_plane(k, 0.5, 80.0)
    assert angle.min() > 76.0  # narrow field of view: 80 +- 3 degrees everywhere
    out = apply_depth_noise(tilted, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    assert np.count_nonzero(out) == 0

    k = intrinsics(640, 480, 600.0)  # fronto-parallel: at most 34 degrees, at the corners
    out = apply_depth_noise(flat(k, 0.5), k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    assert np.count_nonzero(out) == out.size


@pytest.mark.parametrize("tilt_deg", [65.0, 75.0, 78.0])
def test_grazing_dropout_follows_the_true_viewing_angle(tilt_deg: float) -> None:
    # A wide field of view (|qx| <= 0.2) sweeps the viewing angle across the threshold within
    # one image: from 64 to 87 degrees for a 75 degree tilt.
    s = replace(QUIET, grazing_angle_deg=75.0, grazing_dropout=1.0)
    k = intrinsics(160, 120, 400.0)
    depth, angle = tilted_plane(k, 0.5, tilt_deg)
    assert angle.min() < 75.0 < angle.max()
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    clear = np.abs(angle - 75.0) > 0.05  # float32 depth may decide pixels right at the line
    np.testing.assert_array_equal((out == 0)[clear], (angle > 75.0)[clear])


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_grazing_dropout_rate_is_its_probability(p: float) -> None:
    s = replace(QUIET, grazing_angle_deg=75.0, grazing_dropout=p)
    k = intrinsics(320, 240, 3000.0)
    depth, angle = tilted_plane(k, 0.5, 80.0)
    assert angle.min() > 76.0
    out = apply_depth_noise(depth, k, s, np.random.default_rng(3), depth_unit_m=TINY_UNIT)
    n = out.size
    dropped = 1.0 - np.count_nonzero(out) / n
    assert abs(dropped - p) < 5.0 * math.sqrt(p * (1.0 - p) / n)


def test_a_depth_step_is_not_taken_for_a_grazing_surface() -> None:
    # Beside the step the normal is estimated from the neighbour on the same surface.
    s = replace(QUIET, grazing_dropout=1.0)
    k = intrinsics(64, 48, 60.0)
    depth = flat(k, 0.5)
    depth[:, 32:] = 0.8
    depth[20:30, 10:20] = 0.0
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    np.testing.assert_array_equal(out > 0, depth > 0)


# -- edge dropout ------------------------------------------------------------------------------


def test_edge_dropout_takes_the_pixels_along_a_step_only() -> None:
    s = replace(QUIET, edge_jump_m=0.01, edge_dropout=1.0)
    k = intrinsics(64, 48, 60.0)
    depth = flat(k, 0.5)
    depth[:, 32:] = 0.8  # a 0.3 m step between columns 31 and 32
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    expected = np.zeros(depth.shape, dtype=bool)
    expected[:, 31:33] = True  # both sides of the step; the image border is no edge
    np.testing.assert_array_equal(out == 0, expected)


def test_a_step_below_the_jump_threshold_is_no_edge() -> None:
    s = replace(QUIET, edge_jump_m=0.01, edge_dropout=1.0)
    k = intrinsics(64, 48, 60.0)
    depth = flat(k, 0.5)
    depth[:, 32:] = 0.505
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    assert np.count_nonzero(out) == out.size


def test_pixels_beside_a_hole_are_edge_pixels() -> None:
    s = replace(QUIET, edge_jump_m=0.01, edge_dropout=1.0)
    k = intrinsics(32, 32, 30.0)
    depth = flat(k, 0.5)
    depth[10:15, 10:15] = 0.0
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    expected = np.zeros(depth.shape, dtype=bool)
    expected[9:16, 10:15] = True  # the hole and its 4-neighbours above and below
    expected[10:15, 9:16] = True  # ... left and right; the diagonal corners stay
    np.testing.assert_array_equal(out == 0, expected)


def test_edge_dropout_rate_is_its_probability() -> None:
    p = 0.5
    s = replace(QUIET, edge_dropout=p)
    k = intrinsics(64, 2000, 60.0)
    depth = flat(k, 0.5)
    depth[:, 32:] = 0.8
    out = apply_depth_noise(depth, k, s, np.random.default_rng(4), depth_unit_m=TINY_UNIT)
    step = out[:, 31:33]
    dropped = 1.0 - np.count_nonzero(step) / step.size
    assert abs(dropped - p) < 5.0 * math.sqrt(p * (1.0 - p) / step.size)
    assert np.all(out[:, :31] > 0) and np.all(out[:, 33:] > 0)


# -- disparity quantisation --------------------------------------------------------------------


def depth_ramp(z_lo: float, z_hi: float, n: int = 20_000) -> tuple[CameraIntrinsics, np.ndarray]:
    """One row of depths from z_lo to z_hi. A single image row has no vertical neighbours, so
    no normal and no grazing test; neighbouring depths differ by far less than the edge jump."""
    k = CameraIntrinsics(n, 1, 600.0, 600.0, (n - 1) / 2.0, 0.0)
    return k, np.linspace(z_lo, z_hi, n, dtype=np.float32)[None, :]


def test_disparity_quantised_depths_lie_on_the_stereo_levels() -> None:
    step, b = 0.125, 0.05
    s = replace(QUIET, disparity_step_px=step, baseline_m=b)
    k, depth = depth_ramp(0.3, 2.0)
    out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
    fb = k.fx * b
    level = fb / (out.astype(np.float64) * step)  # z = fx b / (k step)  =>  k
    np.testing.assert_allclose(level, np.round(level), rtol=1e-5)
    # Rounding to the nearest disparity level moves d by at most step / 2, so z by at most
    # fx b / ((k - 1/2) step) - fx b / (k step).
    kk = np.round(level)
    half = fb / step * (1.0 / (kk - 0.5) - 1.0 / kk)
    assert np.all(np.abs(out - depth) <= half * (1.0 + 1e-4))


def test_disparity_depth_step_grows_with_z_squared() -> None:
    step, b = 0.125, 0.05
    s = replace(QUIET, disparity_step_px=step, baseline_m=b)
    spacing = {}
    for z0 in (0.5, 1.0):
        k, depth = depth_ramp(z0 - 0.03, z0 + 0.03)
        out = apply_depth_noise(depth, k, s, np.random.default_rng(0), depth_unit_m=TINY_UNIT)
        levels = np.unique(out).astype(np.float64)
        gaps = np.diff(levels)
        # Between the levels z_k = fx b / (k step) and z_(k+1) the gap is exactly
        # z_k z_(k+1) step / (fx b): the z^2 step / (fx b) of stereo depth resolution.
        np.testing.assert_allclose(gaps, levels[:-1] * levels[1:] * step / (k.fx * b), rtol=1e-4)
        spacing[z0] = float(np.median(gaps))
    assert spacing[0.5] == pytest.approx(0.5**2 * step / (600.0 * b), rel=0.05)
    assert spacing[1.0] / spacing[0.5] == pytest.approx(4.0, rel=0.05)


def test_a_disparity_below_half_a_step_is_no_reading() -> None:
    step, b = 0.125, 0.05
    s = replace(QUIET, disparity_step_px=step, baseline_m=b)
    k = intrinsics(4, 4, 600.0)
    far = 3.0 * k.fx * b / step  # disparity step / 3: rounds to 0, infinitely far
    out = apply_depth_noise(flat(k, far), k, s, np.random.default_rng(0))
    assert np.count_nonzero(out) == 0


# -- storage quantisation ----------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(unit=st.sampled_from([0.0001, 0.00025, 0.001, 0.005]), seed=st.integers(0, 2**32 - 1))
def test_outputs_are_whole_depth_units(unit: float, seed: int) -> None:
    k = intrinsics(80, 60, 75.0)
    out = apply_depth_noise(scene(k), k, SHIPPED, np.random.default_rng(seed), depth_unit_m=unit)
    steps = out.astype(np.float64) / unit
    # float32 holds k units to within k * 2^-24 (0.002 units at 4 m in 0.1 mm units).
    np.testing.assert_allclose(steps, np.round(steps), rtol=1.2e-7, atol=1e-6)
    assert np.count_nonzero(out) > 0


def test_shipped_model_on_a_plane_keeps_the_depth_to_millimetres() -> None:
    k = intrinsics(640, 480, 600.0)
    out = apply_depth_noise(flat(k, 0.6), k, SHIPPED, np.random.default_rng(5))
    kept = out[out > 0].astype(np.float64)
    assert kept.size == out.size  # fronto-parallel, no edges: nothing dropped
    assert abs(np.mean(kept) - 0.6) < 0.5e-3
    # sigma(0.6) = 1.04 mm; disparity and millimetre steps add about 0.5 mm of spread.
    assert 0.8e-3 < np.std(kept) < 2.0e-3


# -- invariants --------------------------------------------------------------------------------


@st.composite
def depth_maps(draw: st.DrawFn) -> np.ndarray:
    h = draw(st.integers(1, 24))
    w = draw(st.integers(1, 24))
    gen = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    depth = gen.uniform(0.05, 4.0, (h, w)).astype(np.float32)
    if draw(st.booleans()):  # a smooth surface rather than independent pixels
        depth = np.full((h, w), depth[0, 0], dtype=np.float32)
        depth += np.linspace(0.0, 0.1, w, dtype=np.float32)[None, :]
    depth[gen.random((h, w)) < draw(st.floats(0.0, 0.5))] = 0.0
    return depth


noise_settings = st.builds(
    DepthNoiseSettings,
    enabled=st.booleans(),
    seed=st.integers(0, 100),
    sigma_base_m=st.floats(0.0, 0.1),
    sigma_quadratic_per_m=st.floats(0.0, 0.1),
    grazing_angle_deg=st.floats(1.0, 90.0),
    grazing_dropout=st.floats(0.0, 1.0),
    edge_jump_m=st.floats(0.001, 1.0),
    edge_dropout=st.floats(0.0, 1.0),
    disparity_step_px=st.floats(0.0, 1.0),
    baseline_m=st.floats(0.001, 1.0),
)


@settings(max_examples=60, deadline=None)
@given(
    depth=depth_maps(),
    s=noise_settings,
    seed=st.integers(0, 2**32 - 1),
    unit=st.sampled_from([TINY_UNIT, 0.001]),
)
def test_invariants(depth: np.ndarray, s: DepthNoiseSettings, seed: int, unit: float) -> None:
    h, w = depth.shape
    k = intrinsics(w, h, 50.0)
    before = depth.copy()
    out = apply_depth_noise(depth, k, s, np.random.default_rng(seed), depth_unit_m=unit)
    np.testing.assert_array_equal(depth, before)  # input untouched
    assert out is not depth
    assert out.dtype == np.float32
    assert out.shape == depth.shape
    assert np.all(np.isfinite(out))
    assert np.all(out >= 0.0)
    assert np.all(out[depth == 0] == 0)  # zeros stay zero: no reading is ever invented


def test_non_finite_and_negative_input_is_no_reading() -> None:
    k = intrinsics(4, 1, 4.0)
    depth = np.array([[np.nan, np.inf, -0.5, 0.5]], dtype=np.float32)
    out = apply_depth_noise(depth, k, QUIET, np.random.default_rng(0))
    np.testing.assert_array_equal(out, np.array([[0.0, 0.0, 0.0, 0.5]], dtype=np.float32))


def test_a_non_contiguous_input_gives_what_its_contiguous_copy_does() -> None:
    k = intrinsics(60, 80, 75.0)
    depth_t = scene(intrinsics(80, 60, 75.0)).T  # (80, 60), Fortran-ordered view
    a = apply_depth_noise(depth_t, k, SHIPPED, np.random.default_rng(9))
    b = apply_depth_noise(np.ascontiguousarray(depth_t), k, SHIPPED, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a) < np.count_nonzero(depth_t)  # dropout did happen


def test_float64_input_gives_float32_output() -> None:
    k = intrinsics(8, 6, 8.0)
    out = apply_depth_noise(
        np.full((6, 8), 0.5), k, SHIPPED, np.random.default_rng(0), depth_unit_m=0.001
    )
    assert out.dtype == np.float32


def test_bad_arguments_are_rejected() -> None:
    k = intrinsics(8, 6, 8.0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="intrinsics"):
        apply_depth_noise(np.zeros((6, 7), np.float32), k, QUIET, rng)
    with pytest.raises(ValueError, match="2-D"):
        apply_depth_noise(np.zeros((6, 8, 1), np.float32), k, QUIET, rng)
    with pytest.raises(ValueError, match="depth_unit_m"):
        apply_depth_noise(np.zeros((6, 8), np.float32), k, QUIET, rng, depth_unit_m=0.0)
