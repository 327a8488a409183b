"""Which spatial clusters the outlier stage's shaved voxels chain together
(`perception.pipeline._bridged_clusters`), against hops computed by hand on a line."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings
from perception import preprocess as pre
from perception import segment
from perception.pipeline import _bridged_clusters

PARAMS = load_settings(env={}).for_perception().params
ORANGE = np.array([0.8, 0.3, 0.1])
BLUE = np.array([0.1, 0.3, 0.8])
ORANGE_REF = segment.chromaticity(ORANGE[None, :])[0]  # the target's chromaticity


def cloud(points: np.ndarray, colour: np.ndarray) -> pre.VoxelCloud:
    n = len(points)
    return pre.VoxelCloud(
        points,
        points.copy(),
        np.tile(colour, (n, 1)),
        np.zeros((n, 3), dtype=np.int64),
        np.arange(n),
        np.arange(n),
        np.arange(n + 1),
    )


def two_pieces(length_m: float) -> tuple[pre.VoxelCloud, np.ndarray]:
    """Two pieces of 5 voxels each, 3 mm apart along y: one at x = 0, one at x = length_m."""
    y = np.arange(5) * 0.003
    a = np.column_stack([np.zeros(5), y, np.zeros(5)])
    b = np.column_stack([np.full(5, length_m), y, np.zeros(5)])
    return cloud(np.concatenate([a, b]), ORANGE), np.repeat([0, 1], 5)


@settings(max_examples=60, deadline=None)
@given(
    length=st.floats(0.03, 0.12),
    cuts=st.lists(st.floats(0.0, 1.0), min_size=0, max_size=12),
)
def test_pieces_are_linked_exactly_when_every_hop_is_within_the_gap(length, cuts) -> None:
    gap = PARAMS.split_gap_m
    vox, geo = two_pieces(length)
    xs = np.sort(np.asarray(cuts, dtype=float)) * length
    stones = np.column_stack([xs, np.zeros(len(xs)), np.zeros(len(xs))])
    labels = _bridged_clusters(geo, vox, cloud(stones, ORANGE), ORANGE_REF, PARAMS)
    # The stones lie on the line y = 0 through both pieces' nearest voxels: the chain's hops
    # are the gaps between consecutive x along it.
    hops = np.diff(np.concatenate([[0.0], xs, [length]]))
    # Hops within a micron of the gap are left to rounding either way.
    if np.any(np.abs(hops - gap) < 1e-6):
        return
    linked = bool(np.all(hops <= gap))
    assert (labels[0] == labels[5]) == linked, hops
    assert len(set(labels[:5])) == 1 and len(set(labels[5:])) == 1


@settings(max_examples=40, deadline=None)
@given(spacing=st.floats(0.006, 0.018), hops=st.integers(2, 8))
def test_evenly_spaced_stones_link_when_their_spacing_is_within_the_gap(spacing, hops) -> None:
    gap = PARAMS.split_gap_m
    if abs(spacing - gap) < 1e-6:
        return
    vox, geo = two_pieces(hops * spacing)
    xs = np.arange(1, hops) * spacing
    stones = np.column_stack([xs, np.zeros(len(xs)), np.zeros(len(xs))])
    labels = _bridged_clusters(geo, vox, cloud(stones, ORANGE), ORANGE_REF, PARAMS)
    assert (labels[0] == labels[5]) == (spacing <= gap)


def test_the_gap_is_a_closed_bound() -> None:
    """Hops a tenth of a millimetre inside the gap link; as far outside, they do not."""
    gap = PARAMS.split_gap_m
    for spacing, linked in ((gap - 1e-4, True), (gap + 1e-4, False)):
        vox, geo = two_pieces(3 * spacing)
        stones = np.array([[spacing, 0.0, 0.0], [2 * spacing, 0.0, 0.0]])
        labels = _bridged_clusters(geo, vox, cloud(stones, ORANGE), ORANGE_REF, PARAMS)
        assert (labels[0] == labels[5]) == linked, spacing


def test_stones_of_another_colour_do_not_link() -> None:
    vox, geo = two_pieces(0.04)
    xs = np.arange(1, 8) * 0.005
    stones = np.column_stack([xs, np.zeros(len(xs)), np.zeros(len(xs))])
    orange = _bridged_clusters(geo, vox, cloud(stones, ORANGE), ORANGE_REF, PARAMS)
    blue = _bridged_clusters(geo, vox, cloud(stones, BLUE), ORANGE_REF, PARAMS)
    assert orange[0] == orange[5]
    assert blue[0] != blue[5]


def test_without_shaved_voxels_each_cluster_is_its_own() -> None:
    vox, geo = two_pieces(0.005)  # near, but linking by distance is the caller's rule
    geo = geo.copy()
    geo[2] = -1
    labels = _bridged_clusters(geo, vox, None, ORANGE_REF, PARAMS)
    assert labels[2] == -1
    assert labels[0] != labels[5]
    assert len(set(labels[[0, 1, 3, 4]])) == 1
