"""Segmentation over voxels: spatial clusters (voxels within a radius of each other: objects
that do not touch never merge), and seeded region growing inside a cluster on chromaticity
(touching objects of different colours stay apart), with small fragments merged back."""

from __future__ import annotations

import functools

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from perception.narrow import col_max, col_min


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(r, g, b) / (r + g + b): colour without the brightness that shading changes."""
    # Column by column (`perception.narrow`): the same arithmetic, several times faster.
    s = rgb[:, 0] + rgb[:, 1] + rgb[:, 2]
    dark = ~(s > 1e-6)
    s = np.maximum(s, 1e-6)
    out = np.column_stack([rgb[:, j] / s for j in range(3)])
    out[dark] = 1.0 / 3.0
    return out


@functools.cache
def neighbour_offsets(radius_cells: int) -> np.ndarray:
    """Every offset within a sphere of radius_cells (both halves). Cached and read-only: the
    pipeline asks for the same few radii a dozen times a frame."""
    half = _offsets(radius_cells)
    return _frozen(np.vstack([half, -half]))


@functools.cache
def _offsets(radius_cells: int) -> np.ndarray:
    """Half of the neighbourhood offsets within a sphere of radius_cells (the other half are
    their negatives: every pair is tested once)."""
    r = radius_cells
    g = np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1].reshape(3, -1).T
    g = g[np.einsum("ij,ij->i", g, g) <= r * r + 1e-9]
    first = np.argmax(g != 0, axis=1)
    positive = g[np.arange(len(g)), first] > 0
    return _frozen(g[positive & np.any(g != 0, axis=1)])


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def absorb_fragments(
    labels: np.ndarray, keys: np.ndarray, radius_cells: int, min_voxels: int
) -> np.ndarray:
    """A region smaller than `min_voxels` that borders exactly one larger region is a
    fragment of it (a highlight, a printed label, a texture patch): merge it there."""
    sizes = np.bincount(labels)
    small = np.flatnonzero(sizes < min_voxels)
    if len(small) == 0:
        return labels
    lo = col_min(keys) - radius_cells
    dims = col_max(keys) + radius_cells - lo + 1
    grid = np.full(int(np.prod(dims)), -1, dtype=np.int64)
    grid[np.ravel_multi_index((keys - lo).T, dims)] = np.arange(len(keys))
    offs = _offsets(max(1, radius_cells))
    offs = np.vstack([offs, -offs])
    is_small = np.zeros(len(sizes), dtype=bool)
    is_small[small] = True
    members = np.flatnonzero(is_small[labels])
    pairs = []
    for off in offs:
        j = grid[np.ravel_multi_index((keys[members] - lo + off).T, dims)]
        ok = j >= 0
        a, b = labels[members[ok]], labels[j[ok]]
        keep = (a != b) & ~is_small[b]
        pairs.append(a[keep] * len(sizes) + b[keep])
    pair = np.unique(np.concatenate(pairs)) if pairs else np.zeros(0, np.int64)
    frag, big = pair // len(sizes), pair % len(sizes)
    uniq, count = np.unique(frag, return_counts=True)
    target = dict(zip(frag.tolist(), big.tolist(), strict=True))
    remap = np.arange(len(sizes))
    for f in uniq[count == 1]:
        remap[f] = target[int(f)]
    return remap[labels]


def components(
    keys: np.ndarray, radius_cells: int, allowed: np.ndarray | None = None
) -> np.ndarray:
    """Spatial clusters: voxels within radius_cells of each other, whatever their colour.
    Voxels outside `allowed` get label -1."""
    from perception.preprocess import NeighbourIndex

    n = len(keys)
    idx = np.arange(n) if allowed is None else np.flatnonzero(allowed)
    labels = np.full(n, -1, dtype=np.int64)
    if len(idx) == 0:
        return labels
    sub = NeighbourIndex(keys[idx], radius_cells)
    nb = sub.neighbours(_offsets(max(1, radius_cells)))
    i, j = np.nonzero(nb >= 0)
    graph = coo_matrix((np.ones(len(i), np.int8), (i, nb[i, j])), shape=(len(idx), len(idx)))
    _, lab = connected_components(graph, directed=False)
    labels[idx] = lab
    return labels


def seeded_region_grow(
    keys: np.ndarray,
    colour: np.ndarray,
    seed: int,
    radius_cells: int,
    colour_threshold: float,
    allowed: np.ndarray,
) -> np.ndarray:
    """Seeded region growing: from the seed voxel, take every adjacent voxel (within
    radius_cells, inside `allowed`) whose chromaticity lies within colour_threshold of the
    region's mean so far, round by round until nothing joins. Comparing with the region's mean,
    not with the neighbour, keeps a chain of mixed voxels at a boundary (half object, half
    table) from walking the region off the object."""
    from perception.preprocess import NeighbourIndex

    chroma = chromaticity(colour)
    index = NeighbourIndex(keys, radius_cells)
    offs = neighbour_offsets(max(1, radius_cells))
    region = np.zeros(len(keys), dtype=bool)
    region[seed] = True
    total, count = chroma[seed].copy(), 1
    frontier = np.array([seed])
    seen = np.zeros(len(keys), dtype=bool)
    open_ = allowed & ~region
    while len(frontier):
        nb = index.neighbours(offs, frontier).ravel()
        # The distinct candidates in ascending order, as np.unique gives them, by marking
        # (a sort per round cost more than the round's other work).
        seen[nb[nb >= 0]] = True
        seen &= open_
        cand = np.flatnonzero(seen)
        seen[cand] = False
        mean = total / count
        d = chroma.take(cand, axis=0) - mean
        join = cand[np.einsum("ij,ij->i", d, d) <= colour_threshold**2]
        region[join] = True
        open_[join] = False
        total += chroma.take(join, axis=0).sum(axis=0)
        count += len(join)
        frontier = join
    return region
