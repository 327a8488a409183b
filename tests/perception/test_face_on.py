"""A box seen face-on whose measured depth is a sliver (`perception.pipeline`'s
`_depth_unmeasured_face_on`, then `_complete_unseen`), on hand-built views whose true box is
known by construction. The simulator's frames of the bars it was seen on are in
test_pipeline.py."""

from __future__ import annotations

import numpy as np
import pytest

from perception.pipeline import _complete_unseen, _depth_unmeasured_face_on
from perception.types import Primitive

UP = np.array([0.0, 0.0, 1.0])
VIEW = np.array([0.45, 0.0, 0.1])  # the camera, along +x from the object
WIDTH, HEIGHT = 0.03, 0.12
MM = 1e-3


def fitted(points: np.ndarray) -> Primitive:
    """The box a fit reports when it takes the points' span along x for the depth: from the
    farthest point behind the face to the nearest straggler toward the camera."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    dims = {"size_m": tuple(float(v) for v in hi - lo), "size_observed": (1.0, 1.0, 1.0)}
    return Primitive("box", (lo + hi) / 2, np.eye(3), dims, 0.001)


def completed(points: np.ndarray) -> Primitive:
    box = _depth_unmeasured_face_on(fitted(points), points, UP, VIEW)
    return _complete_unseen(box, points, UP, 0.0, VIEW)


def bar_face_on(rng: np.random.Generator, sliver_share: float, sliver_depth: float):
    """A 30 mm square bar centred on the z axis: its front face (toward the camera, at x =
    15 mm), a sliver of its +y side face `sliver_depth` deep, 5 % stragglers up to 8 mm
    toward the camera, 0.5 mm noise."""
    n = 1500
    face = np.column_stack(
        [np.full(n, WIDTH / 2), rng.uniform(-WIDTH / 2, WIDTH / 2, n), rng.uniform(0, HEIGHT, n)]
    )
    k = int(n * sliver_share)
    sliver = np.column_stack(
        [
            WIDTH / 2 - rng.uniform(0, sliver_depth, k),
            np.full(k, WIDTH / 2),
            rng.uniform(0, HEIGHT, k),
        ]
    )
    m = n // 20
    toward_camera = face[:m] + np.outer(rng.uniform(0, 0.008, m), [1.0, 0.0, 0.0])
    points = np.concatenate([face, sliver, toward_camera])
    return points + 0.5 * MM * rng.normal(size=points.shape)


@pytest.mark.parametrize(("sliver_share", "sliver_depth"), [(0.0, 0.0), (0.1, 0.007), (0.2, 0.015)])
def test_a_face_with_a_sliver_of_its_side_is_as_deep_as_it_is_wide(sliver_share, sliver_depth):
    points = bar_face_on(np.random.default_rng(5), sliver_share, sliver_depth)
    before = fitted(points)
    assert before.dims["size_m"][0] < 0.025  # the span taken for the depth: 8-23 mm
    box = completed(points)
    assert box.dims["size_observed"] == (0.0, 1.0, 1.0)
    assert box.dims["size_m"][0] == pytest.approx(box.dims["size_m"][1])
    assert np.linalg.norm(box.centre[:2]) <= 1.5 * MM  # the bar's axis, by construction
    assert np.linalg.norm(before.centre[:2]) > 5 * MM


def test_a_side_face_seen_whole_keeps_the_measured_depth() -> None:
    """The block from the front camera at a 10 deg yaw: most points on its 45 mm front face,
    but its side face, seen whole, spans the 60 mm depth, more than the width."""
    rng = np.random.default_rng(3)
    depth, width, n = 0.06, 0.045, 2000
    front = np.column_stack(
        [np.full(n, depth / 2), rng.uniform(-width / 2, width / 2, n), rng.uniform(0, HEIGHT, n)]
    )
    side = np.column_stack(
        [
            rng.uniform(-depth / 2, depth / 2, 350),
            np.full(350, width / 2),
            rng.uniform(0, HEIGHT, 350),
        ]
    )
    points = np.concatenate([front, side])
    box = fitted(points)
    assert _depth_unmeasured_face_on(box, points, UP, VIEW) is box


def test_a_box_not_seen_face_on_is_left_alone() -> None:
    """A 20 mm deep, 30 mm wide box seen on two faces equally: its depth is measured."""
    rng = np.random.default_rng(4)
    depth, n = 0.02, 1000
    front = np.column_stack(
        [np.full(n, depth / 2), rng.uniform(-WIDTH / 2, WIDTH / 2, n), rng.uniform(0, HEIGHT, n)]
    )
    side = np.column_stack(
        [rng.uniform(-depth / 2, depth / 2, n), np.full(n, WIDTH / 2), rng.uniform(0, HEIGHT, n)]
    )
    points = np.concatenate([front, side])
    box = fitted(points)
    assert _depth_unmeasured_face_on(box, points, UP, VIEW) is box
