"""`graspd bench bvh`: graspd's own BVH (perception/bvh.py) against scipy's cKDTree on the same
clouds and queries: build, nearest (eq. 18's d_min), k nearest, and radius queries.

The cloud stands in for a segmented object: points on the surface of a cylinder (radius 3 cm,
height 10 cm, 0.1 mm noise), as the camera sees a cup; the queries are surface points pushed
off by 1 cm per axis, as fingertip candidates are. Nothing is printed: `run` returns the rows
and `ratios` turns them into BVH / cKDTree median time ratios.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from perception.bvh import BVH
from service.bench.stats import Summary, summarize, time_calls

CYLINDER_RADIUS_M = 0.03
CYLINDER_HEIGHT_M = 0.10
SURFACE_NOISE_M = 1e-4
QUERY_OFFSET_M = 0.01

BVH_PREFIX = "bvh"
REFERENCE_PREFIX = "ckdtree"


def object_cloud(n_points: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on a cylinder's side, in metres."""
    theta = rng.uniform(0, 2 * np.pi, n_points)
    z = rng.uniform(0, CYLINDER_HEIGHT_M, n_points)
    p = np.stack([CYLINDER_RADIUS_M * np.cos(theta), CYLINDER_RADIUS_M * np.sin(theta), z], 1)
    return p + rng.normal(0, SURFACE_NOISE_M, p.shape)


def fingertip_queries(points: np.ndarray, n_queries: int, rng: np.random.Generator) -> np.ndarray:
    """(m, 3) query points near the surface."""
    base = points[rng.integers(0, len(points), n_queries)]
    return base + rng.normal(0, QUERY_OFFSET_M, base.shape)


def _check_same_answers(tree: BVH, ref: cKDTree, q: np.ndarray, k: int, r: float) -> None:
    """The timings compare equal work only if both give the same answers."""
    _, d = tree.nearest_batch(q)
    d_ref, _ = ref.query(q)
    _, dk = tree.knn_batch(q, k)
    dk_ref, _ = ref.query(q, k)
    balls = tree.within_radius_batch(q, r)
    balls_ref = ref.query_ball_point(q, r)
    same = (
        np.allclose(d, d_ref, rtol=1e-12, atol=0)
        and np.allclose(dk, np.asarray(dk_ref).reshape(dk.shape), rtol=1e-12, atol=0)
        and all(len(a) == len(b) for a, b in zip(balls, balls_ref, strict=True))
    )
    if not same:
        raise RuntimeError("BVH and cKDTree disagree; the benchmark would compare unlike work")


def run(
    sizes: Sequence[int],
    seed: int = 0,
    *,
    n_queries: int = 2000,
    k: int = 8,
    radius_m: float = 0.01,
    leaf_size: int = 16,
    calls: int = 30,
    warmup: int = 3,
) -> list[Summary]:
    """Per cloud size: build, nearest, knn and radius query times of the BVH and cKDTree, one
    `Summary` per (implementation, operation); a query row times one batch of n_queries.
    Row names are "<bvh|ckdtree> n=<size>: <operation>", paired by `ratios`."""
    rows: list[Summary] = []
    for n in sizes:
        rng = np.random.default_rng([seed, n])
        p = object_cloud(int(n), rng)
        q = fingertip_queries(p, n_queries, rng)
        tree = BVH.build(p, leaf_size)
        ref = cKDTree(p)
        _check_same_answers(tree, ref, q, min(k, int(n)), radius_m)
        cases: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
            ("build", lambda p=p: BVH.build(p, leaf_size), lambda p=p: cKDTree(p)),
            (
                f"nearest M={n_queries}",
                lambda t=tree, q=q: t.nearest_batch(q),
                lambda t=ref, q=q: t.query(q),
            ),
            (
                f"knn k={k} M={n_queries}",
                lambda t=tree, q=q: t.knn_batch(q, k),
                lambda t=ref, q=q: t.query(q, k),
            ),
            (
                f"radius r={radius_m:g} M={n_queries}",
                lambda t=tree, q=q: t.within_radius_batch(q, radius_m),
                lambda t=ref, q=q: t.query_ball_point(q, radius_m),
            ),
        ]
        for op, ours, theirs in cases:
            # Interleave the two so a busy spell on the machine hits both alike.
            mine: list[float] = []
            other: list[float] = []
            for _ in range(warmup):
                ours()
                theirs()
            for _ in range(calls):
                mine += time_calls(ours, 1, 0)
                other += time_calls(theirs, 1, 0)
            rows.append(summarize(f"{BVH_PREFIX} n={n}: {op}", mine))
            rows.append(summarize(f"{REFERENCE_PREFIX} n={n}: {op}", other))
    return rows


def ratios(rows: Sequence[Summary]) -> dict[str, float]:
    """Median time of the BVH over cKDTree's for each "n=<size>: <operation>" in `rows`
    (below 1: the BVH is faster)."""
    by_name = {r.name: r for r in rows}
    out: dict[str, float] = {}
    for name, row in by_name.items():
        if not name.startswith(BVH_PREFIX + " "):
            continue
        case = name[len(BVH_PREFIX) + 1 :]
        ref = by_name.get(f"{REFERENCE_PREFIX} {case}")
        if ref is not None and ref.median_us > 0:
            out[case] = row.median_us / ref.median_us
    return out
