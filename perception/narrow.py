"""Exact operations over the rows of narrow (N, 3) arrays (points, voxel keys, colours), done
column by column.

numpy 2.4 runs an elementwise or reducing operation along the rows of an (N, 3) array as N
inner loops of 3 elements, and that per-row overhead is most of the cost. On 5500 points
(a typical frame's voxels), measured in the project's venv: `p.min(axis=0)` 117 us against
14 column by column, `np.all(c, axis=1)` 113 against 12, `p[idx]` 58 against 8 for
`p.take(idx, axis=0)` (which the pipeline calls directly). Each function here returns exactly
what the row-wise form returns.
"""

from __future__ import annotations

import numpy as np


def col_min(a: np.ndarray) -> np.ndarray:
    """a.min(axis=0)."""
    return np.array([a[:, j].min() for j in range(a.shape[1])], dtype=a.dtype)


def col_max(a: np.ndarray) -> np.ndarray:
    """a.max(axis=0)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])], dtype=a.dtype)


def col_ptp(a: np.ndarray) -> np.ndarray:
    """np.ptp(a, axis=0)."""
    return col_max(a) - col_min(a)


def within(p: np.ndarray, lo, hi) -> np.ndarray:
    """np.all((p >= lo) & (p <= hi), axis=1)."""
    return within_columns([p[:, j] for j in range(p.shape[1])], lo, hi)


def within_columns(columns, lo, hi) -> np.ndarray:
    """`within` of the points whose coordinates are the arrays `columns`."""
    inside = (columns[0] >= lo[0]) & (columns[0] <= hi[0])
    for j in range(1, len(columns)):
        inside &= (columns[j] >= lo[j]) & (columns[j] <= hi[j])
    return inside


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross(a, b) over the last axis (3-vectors or rows of them): np.cross costs tens of
    microseconds a call in its argument handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
