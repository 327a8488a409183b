"""The column-by-column forms equal numpy's row-wise ones exactly."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from perception import narrow
from perception.segment import chromaticity

_floats = st.floats(-1e3, 1e3, width=64) | st.just(float("nan"))
_points = st.integers(1, 300).flatmap(lambda n: arrays(np.float64, (n, 3), elements=_floats))
_keys = st.integers(1, 300).flatmap(
    lambda n: arrays(np.int64, (n, 3), elements=st.integers(-(2**40), 2**40))
)


@settings(max_examples=100, deadline=None)
@given(_points, _keys)
def test_reductions_equal_numpys(p: np.ndarray, k: np.ndarray) -> None:
    for a in (p, k):
        for mine, theirs in (
            (narrow.col_min(a), a.min(axis=0)),
            (narrow.col_max(a), a.max(axis=0)),
            (narrow.col_ptp(a), np.ptp(a, axis=0)),
        ):
            assert mine.dtype == theirs.dtype
            assert np.array_equal(mine, theirs, equal_nan=a.dtype.kind == "f")


@settings(max_examples=100, deadline=None)
@given(_points, st.integers(0, 2**31 - 1))
def test_within_equals_numpys(p: np.ndarray, seed: int) -> None:
    # Bounds taken from the points themselves, so that some lie exactly on a bound (a strict
    # comparison in place of <= would then differ), and NaN coordinates are never within.
    rng = np.random.default_rng(seed)
    lo, hi = np.sort(p[rng.integers(0, len(p), (2, 3)), [0, 1, 2]], axis=0)
    assert np.array_equal(narrow.within(p, lo, hi), np.all((p >= lo) & (p <= hi), axis=1))


@settings(max_examples=100, deadline=None)
@given(_keys, st.integers(1, 3))
def test_the_neighbour_index_flat_is_ravel_multi_index(k: np.ndarray, r: int) -> None:
    from perception.preprocess import NeighbourIndex

    k = k % 200  # a dense grid over the keys' box must fit in memory
    index = NeighbourIndex(k, r)
    lo = k.min(axis=0)
    assert np.array_equal(index.flat, np.ravel_multi_index((k - lo + r).T, index.dims))


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 200).flatmap(lambda n: arrays(np.float64, (n, 3), elements=st.floats(0, 1))))
def test_chromaticity_is_colour_over_its_sum(rgb: np.ndarray) -> None:
    s = rgb.sum(axis=1, keepdims=True)
    expected = np.where(s > 1e-6, rgb / np.maximum(s, 1e-6), 1.0 / 3.0)
    assert np.array_equal(chromaticity(rgb), expected)


@settings(max_examples=100, deadline=None)
@given(_points, _points)
def test_cross_equals_numpys(a: np.ndarray, b: np.ndarray) -> None:
    b = np.resize(b, a.shape)
    assert np.array_equal(narrow.cross(a, b), np.cross(a, b), equal_nan=True)
    assert np.array_equal(narrow.cross(a[0], b[0]), np.cross(a[0], b[0]), equal_nan=True)
