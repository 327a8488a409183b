"""The bounding volume hierarchy of AABBs over an object's points (the paper's BVH-AABB module).

The paper's BVH "stored per-leaf extents and point indices" and answers nearest-point,
collision and distance queries. This is graspd's own: a binary tree built by median splits
along the longest axis of each node's tight box (eqs. 2-4), stored in flat arrays so every
query runs as a few vectorised numpy passes over a whole batch of queries instead of a Python
loop per query.

Queries:
- `nearest` / `nearest_batch`: eq. 18's d_min(t) = min_p |t - p|, exact.
- `knn` / `knn_batch`: the k nearest points, exact, sorted.
- `within_radius` / `within_radius_batch` / `within_radius_csr`: all points within r.
- `ray_hits`: leaves hit by a ray (the slab test, eq. 20, on the tree).
- `overlapping_leaves`: leaves whose box overlaps a box (|c_A - c_B| <= h_A + h_B).
- `leaf_boxes`: the leaves as boxes for the collision checker, inflated by eq. 21.

The pure box functions `ray_aabb`, `ray_aabb_batch` and `aabb_overlap_batch` work on any boxes.

How the point queries stay exact and fast: a squared lower bound from a query to a box is the
squared distance to the box's nearest point, computed with the same subtractions and the same
summation order as a point's squared distance. Floating-point rounding is monotone, so the
computed bound never exceeds the computed squared distance of any point inside the box, and
pruning a box whose bound exceeds the best distance found so far can never lose the answer.
The first upper bound per query comes from the points of one node near it (a leaf, or for
knn the smallest node holding k points), reached by stepping into the nearer child from the
root. Then all (query, node) pairs descend the tree level by level together, pairs whose lower
bound exceeds their query's upper bound are dropped, and the surviving leaves are evaluated
exactly. Each level is one vectorised pass over all pairs of all queries: the number of numpy
calls grows with the tree's depth, not with the number of queries.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.types import AABB

# Floating-point slack for the inner-node overlap test only (see `overlapping_leaves`): the
# centre/half-extent test of the paper and the min/max interval test agree in exact arithmetic
# but can differ by a few ulps, so inner nodes are visited a hair conservatively.
_OVERLAP_SLACK_ULPS = 16.0


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return p


def _as_point(q: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(q, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must be a (3,) vector, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return v


# ----------------------------------------------------------------------------------------------
# Pure box functions.


def ray_aabb(
    origin: np.ndarray, direction: np.ndarray, box_min: np.ndarray, box_max: np.ndarray
) -> tuple[bool, float, float]:
    """The slab test (eq. 20) for the ray r(t) = o + t d against one closed box.

    Per axis, t1 = (min - o) / d and t2 = (max - o) / d; t_enter is the largest of the per-axis
    min(t1, t2), t_exit the smallest of the max(t1, t2). The ray hits iff t_enter <= t_exit and
    t_exit >= 0 (the paper's condition). A zero direction component means the ray is parallel
    to that slab: it contributes (-inf, inf) when the origin lies within the slab (bounds
    included) and makes the ray miss otherwise; -0.0 counts as zero. No division by zero is
    performed and no floating-point warning is raised.

    Returns (hit, t_enter, t_exit) in units of |d| (metres when d is a unit vector). t_enter < 0
    means the origin is inside the box (the ray leaves it at t_exit). On a miss the times are
    still the slab result (possibly inf / -inf) and carry no meaning.

    Raises ValueError for a zero direction, non-finite input or a box with min > max.
    """
    o = _as_point(origin, "origin")
    d = _as_point(direction, "direction")
    lo = _as_point(box_min, "box_min")
    hi = _as_point(box_max, "box_max")
    if not np.any(d != 0.0):
        raise ValueError("ray direction must be non-zero")
    if np.any(lo > hi):
        raise ValueError(f"box has min > max: {lo} > {hi}")
    hit, t0, t1 = _slab(o[None, None], d[None, None], lo[None, None], hi[None, None])
    return bool(hit[0, 0]), float(t0[0, 0]), float(t1[0, 0])


def ray_aabb_batch(
    origins: np.ndarray, directions: np.ndarray, box_min: np.ndarray, box_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The slab test (eq. 20) of M rays against B boxes: every ray against every box.

    origins, directions (M, 3); box_min, box_max (B, 3). Returns hit (M, B) bool and t_enter,
    t_exit (M, B) float, with the conventions of `ray_aabb`. A box with min > max on any axis
    (an empty box) is never hit. Raises ValueError for a zero direction or non-finite input.
    """
    o = _as_points(origins, "origins")
    d = _as_points(directions, "directions")
    lo = _as_points(box_min, "box_min")
    hi = _as_points(box_max, "box_max")
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} must match")
    if lo.shape != hi.shape:
        raise ValueError(f"box_min {lo.shape} and box_max {hi.shape} must match")
    if np.any(~np.any(d != 0.0, axis=1)):
        raise ValueError("every ray direction must be non-zero")
    hit, t0, t1 = _slab(o[:, None], d[:, None], lo[None], hi[None])
    hit &= np.all(lo <= hi, axis=1)[None, :]
    return hit, t0, t1


def _slab(
    o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Broadcast slab test; o, d (..., 3) against lo, hi (..., 3) -> hit, t_enter, t_exit."""
    lo, hi, o, d = np.broadcast_arrays(lo, hi, o, d)
    parallel = d == 0.0  # true for -0.0 as well
    moving = ~parallel
    t1 = np.zeros(lo.shape)
    t2 = np.zeros(lo.shape)
    # Divide only where d != 0 (no division by zero). A tiny d may overflow to +-inf, which is
    # the right limit for a nearly parallel ray, so the overflow warning is silenced locally;
    # no NaN can arise (finite or infinite numerator over a finite non-zero denominator).
    with np.errstate(over="ignore"):
        np.divide(lo - o, d, out=t1, where=moving)
        np.divide(hi - o, d, out=t2, where=moving)
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    # Parallel axes: no constraint inside the slab, an empty interval outside it.
    inside = (o >= lo) & (o <= hi)
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), t_near)
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), t_far)
    t_enter = t_near.max(axis=-1)
    t_exit = t_far.min(axis=-1)
    hit = (t_enter <= t_exit) & (t_exit >= 0.0)
    return hit, t_enter, t_exit


def aabb_overlap_batch(
    a_min: np.ndarray, a_max: np.ndarray, b_min: np.ndarray, b_max: np.ndarray
) -> np.ndarray:
    """Overlap of every box A with every box B: |c_A - c_B| <= h_A + h_B on all three axes.

    The paper's AABB-AABB collision test (centres c and half-extents h, eqs. 6-7), computed
    with the same arithmetic as `AABB.overlaps`, so the two agree bit for bit. Closed boxes:
    touching counts as overlapping. a_min, a_max (A, 3); b_min, b_max (B, 3) -> (A, B) bool.
    """
    a_lo = _as_points(a_min, "a_min")
    a_hi = _as_points(a_max, "a_max")
    b_lo = _as_points(b_min, "b_min")
    b_hi = _as_points(b_max, "b_max")
    if a_lo.shape != a_hi.shape or b_lo.shape != b_hi.shape:
        raise ValueError("box min and max arrays must have matching shapes")
    c_a, h_a = (a_lo + a_hi) / 2, (a_hi - a_lo) / 2
    c_b, h_b = (b_lo + b_hi) / 2, (b_hi - b_lo) / 2
    out = np.ones((len(a_lo), len(b_lo)), dtype=bool)
    # One axis at a time keeps the temporaries at (A, B), not (A, B, 3).
    for ax in range(3):
        out &= np.abs(c_a[:, None, ax] - c_b[None, :, ax]) <= h_a[:, None, ax] + h_b[None, :, ax]
    return out


# ----------------------------------------------------------------------------------------------
# The tree.


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class BVH:
    """A BVH of tight AABBs over a point cloud: per-leaf extents and point indices (the paper).

    Leaves partition the points: leaf i holds the original point indices
    `leaf_indices[leaf_offsets[i]:leaf_offsets[i + 1]]` (at most `leaf_size`, at least one)
    and its box `leaf_min[i]`, `leaf_max[i]` is their coordinate-wise extrema (eqs. 2-4).

    Inner nodes are stored as arrays too, in breadth-first order with the root at 0:
    `node_min`, `node_max` (n_nodes, 3) tight boxes; `node_children` (n_nodes, 2), -1 for a
    leaf; `node_leaf` (n_nodes,) the leaf id of a leaf node, else -1; `node_range` (n_nodes, 2)
    the node's slice of `leaf_indices` (every node's points are contiguous there);
    `leaf_node` (L,) the node id of each leaf. Coordinates are metres in whatever frame the
    points came in. Build with `BVH.build`; the arrays are read-only.
    """

    points: np.ndarray  # (N, 3) as given
    leaf_size: int
    leaf_min: np.ndarray  # (L, 3)
    leaf_max: np.ndarray  # (L, 3)
    leaf_indices: np.ndarray  # (N,) original point indices, grouped by leaf
    leaf_offsets: np.ndarray  # (L + 1,)
    leaf_node: np.ndarray  # (L,)
    node_min: np.ndarray  # (n_nodes, 3)
    node_max: np.ndarray  # (n_nodes, 3)
    node_children: np.ndarray  # (n_nodes, 2), -1 for leaves
    node_leaf: np.ndarray  # (n_nodes,), -1 for inner nodes
    node_range: np.ndarray  # (n_nodes, 2) [start, end) into leaf_indices
    depth: int  # levels below the root (0 when the root is a leaf)
    # Query helpers derived at build time. Coordinates are kept per axis ("structure of
    # arrays"): numpy gathers and arithmetic on contiguous 1-D rows are several times faster
    # than on (P, 3) rows, and that is most of a query's time.
    _descend: np.ndarray = field(repr=False)  # (n_nodes, 2) children; leaves point to self
    _trav_child: np.ndarray = field(repr=False)  # (n_nodes + 1, 2); leaf -> (self, sentinel)
    _trav_lo: np.ndarray = field(repr=False)  # (3, n_nodes + 1); the sentinel box is empty
    _trav_hi: np.ndarray = field(repr=False)
    _tree_xyz: np.ndarray = field(repr=False)  # (3, N + 1) leaf order, last column at inf
    _leaf_rows: np.ndarray = field(repr=False)  # (3, L, S) leaf points, padded at inf
    _leaf_cols: np.ndarray = field(repr=False)  # (3, S, L) the same, transposed
    _leaf_slots: np.ndarray = field(repr=False)  # (L, S) original indices, padding N

    # ------------------------------------------------------------------------------------------
    # Building.

    @classmethod
    def build(cls, points: np.ndarray, leaf_size: int = 16) -> BVH:
        """Build the tree over (N, 3) points, N >= 1.

        Each node holding more than `leaf_size` points is split at the median of its points
        along the longest axis of its tight box (equal coordinates in a fixed but arbitrary
        order, so duplicate, collinear and coplanar points split by count like any others).
        The halves differ by at most one point, so the tree is balanced (depth about
        log2(N / leaf_size)) and every leaf holds between 1 and `leaf_size` points. All nodes
        of one level are split together: one integer sort per level.
        """
        p = _as_points(points, "points")
        if len(p) == 0:
            raise ValueError("a BVH needs at least one point")
        if isinstance(leaf_size, bool) or not isinstance(leaf_size, (int, np.integer)):
            raise TypeError(f"leaf_size must be an int, got {type(leaf_size).__name__}")
        if leaf_size < 1:
            raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
        leaf_size = int(leaf_size)
        n = len(p)
        # Per-axis ranks (0..N-1) turn "sort a node's points along its axis" into an integer
        # sort, and a composite key (node start * N + rank) sorts every splitting node of a
        # level at once while keeping each node on its own slice.
        ranks = np.empty((3, n), dtype=np.int64)
        np.put_along_axis(ranks, np.argsort(p, axis=0).T, np.arange(n)[None, :], axis=1)
        ranks = ranks.ravel()
        pT = np.ascontiguousarray(p.T)

        order = np.arange(n)
        starts = np.array([0])
        ends = np.array([n])
        level_start, level_end, level_min, level_max, level_split = [], [], [], [], []
        while True:
            # Boxes of all nodes of the level: reduce over [start, end) pairs; the padding
            # column lets `end == n` be a valid reduceat index, and the odd results (the gaps
            # between pairs) are discarded.
            cols = np.concatenate([order, order[-1:]])
            idx = np.empty(2 * len(starts), dtype=np.int64)
            idx[0::2] = starts
            idx[1::2] = ends
            mn = np.empty((len(starts), 3))
            mx = np.empty((len(starts), 3))
            for ax in range(3):
                coord = pT[ax].take(cols)
                mn[:, ax] = np.minimum.reduceat(coord, idx)[0::2]
                mx[:, ax] = np.maximum.reduceat(coord, idx)[0::2]
            split = (ends - starts) > leaf_size
            level_start.append(starts)
            level_end.append(ends)
            level_min.append(mn)
            level_max.append(mx)
            level_split.append(split)
            if not split.any():
                break
            # Sort the points of every splitting node along its longest axis, in one sort.
            s, e = starts[split], ends[split]
            axis = np.argmax(mx[split] - mn[split], axis=1)
            sizes = e - s
            pos = _ranges(s, e)
            seg = order.take(pos)
            key = s.repeat(sizes) * n + ranks.take(axis.repeat(sizes) * n + seg)
            order[pos] = seg.take(np.argsort(key))
            mid = s + sizes // 2
            starts = np.stack([s, mid], axis=1).ravel()
            ends = np.stack([mid, e], axis=1).ravel()

        # Number the nodes breadth-first: level by level, in slice order within a level.
        counts = [len(x) for x in level_start]
        offsets = np.concatenate([[0], np.cumsum(counts)])
        n_nodes = int(offsets[-1])
        node_start = np.concatenate(level_start)
        node_end = np.concatenate(level_end)
        node_min = np.concatenate(level_min)
        node_max = np.concatenate(level_max)
        children = np.full((n_nodes, 2), -1, dtype=np.int64)
        for lv, split in enumerate(level_split):
            ids = offsets[lv] + np.flatnonzero(split)
            if len(ids):
                first = offsets[lv + 1] + 2 * np.arange(len(ids))
                children[ids, 0] = first
                children[ids, 1] = first + 1
        is_leaf = children[:, 0] < 0
        leaf_nodes = np.flatnonzero(is_leaf)
        # Leaf ids in slice order, so leaf_offsets is monotone and leaf_indices is `order`.
        leaf_nodes = leaf_nodes[np.argsort(node_start[leaf_nodes], kind="stable")]
        n_leaves = len(leaf_nodes)
        node_leaf = np.full(n_nodes, -1, dtype=np.int64)
        node_leaf[leaf_nodes] = np.arange(n_leaves)
        leaf_offsets = np.concatenate([node_start[leaf_nodes], [n]])

        descend = children.copy()
        descend[leaf_nodes] = leaf_nodes[:, None]
        # Level-synchronous traversal: a leaf reached early rides along as its own child, and
        # its second child is a sentinel with an empty box (min +inf, max -inf) whose lower
        # bound is +inf, so it is always pruned without a branch.
        sentinel = n_nodes
        trav_child = np.empty((n_nodes + 1, 2), dtype=np.int64)
        trav_child[:n_nodes] = children
        trav_child[leaf_nodes, 0] = leaf_nodes
        trav_child[leaf_nodes, 1] = sentinel
        trav_child[sentinel] = sentinel
        trav_lo = np.concatenate([node_min, np.full((1, 3), np.inf)]).T
        trav_hi = np.concatenate([node_max, np.full((1, 3), -np.inf)]).T

        # Padded per-leaf point blocks: one gather fetches a leaf's points; the padding row is
        # at infinity so it is never nearest, never within a radius.
        tree_points = np.concatenate([p[order], np.full((1, 3), np.inf)])
        sizes = np.diff(leaf_offsets)
        width = int(sizes.max())
        slot = leaf_offsets[:-1, None] + np.arange(width)[None, :]
        valid = slot < leaf_offsets[1:, None]
        slot = np.where(valid, slot, n)
        leaf_rows = np.moveaxis(tree_points[slot], 2, 0)  # (3, L, S)
        order_ext = np.concatenate([order, [n]])
        leaf_slots = order_ext[slot]

        return cls(
            points=_readonly(p.copy()),
            leaf_size=leaf_size,
            leaf_min=_readonly(node_min[leaf_nodes]),
            leaf_max=_readonly(node_max[leaf_nodes]),
            leaf_indices=_readonly(order),
            leaf_offsets=_readonly(leaf_offsets),
            leaf_node=_readonly(leaf_nodes),
            node_min=_readonly(node_min),
            node_max=_readonly(node_max),
            node_children=_readonly(children),
            node_leaf=_readonly(node_leaf),
            node_range=_readonly(np.stack([node_start, node_end], axis=1)),
            depth=len(counts) - 1,
            _descend=_readonly(descend),
            _trav_child=_readonly(trav_child),
            _trav_lo=_readonly(trav_lo),
            _trav_hi=_readonly(trav_hi),
            _tree_xyz=_readonly(tree_points.T),
            _leaf_rows=_readonly(leaf_rows),
            _leaf_cols=_readonly(leaf_rows.transpose(0, 2, 1)),
            _leaf_slots=_readonly(leaf_slots),
        )

    # ------------------------------------------------------------------------------------------
    # Structure.

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_leaves(self) -> int:
        return len(self.leaf_min)

    @property
    def n_nodes(self) -> int:
        return len(self.node_min)

    def leaf(self, i: int) -> np.ndarray:
        """Original indices of the points in leaf i."""
        return self.leaf_indices[self.leaf_offsets[i] : self.leaf_offsets[i + 1]]

    def leaf_aabb(self, i: int) -> AABB:
        return AABB(self.leaf_min[i].copy(), self.leaf_max[i].copy())

    @property
    def aabb(self) -> AABB:
        """The root box: the AABB of all the points (eqs. 2-5)."""
        return AABB(self.node_min[0].copy(), self.node_max[0].copy())

    def leaf_boxes(self, inflate_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The leaves as boxes (mins (L, 3), maxs (L, 3)) for the collision checker, with every
        half-extent grown by `inflate_m` (eq. 21: h' = h + r 1, the fingertip clearance), i.e.
        min - r and max + r, the same as `AABB.inflated`. Fresh, writable arrays."""
        r = float(inflate_m)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"inflate_m must be finite and >= 0, got {inflate_m}")
        return self.leaf_min - r, self.leaf_max + r

    # ------------------------------------------------------------------------------------------
    # Point queries.

    def _descend_to(self, qT: np.ndarray, min_count: int) -> np.ndarray:
        """Per query (qT is (3, M)), a node near it holding at least min_count points: from the
        root, step into the child whose box is nearer (ties left) while that child still holds
        min_count points. Its points give the query's first upper bound. (Following the split
        planes as a k-d tree does is cheaper per step, but from off-surface queries it often
        lands on the far side of the object, and a loose first bound costs more later.)"""
        m = qT.shape[1]
        node = np.zeros(m, dtype=np.int64)
        cols = np.arange(m)
        pairs = cols.repeat(2)
        count = self.node_range[:, 1] - self.node_range[:, 0]
        for _ in range(self.depth):
            kids = self._descend.take(node, axis=0)  # (M, 2); a leaf's children are itself
            lb2 = _box_lb2_soa(qT, pairs, self._trav_lo, self._trav_hi, kids.ravel())
            lb2 = lb2.reshape(m, 2)
            nxt = kids[cols, (lb2[:, 1] < lb2[:, 0]).astype(np.int64)]
            if min_count > 1:
                nxt = np.where(count.take(nxt) >= min_count, nxt, node)
            node = nxt
        return node

    def _surviving_leaves(
        self, qT: np.ndarray, bound2: np.ndarray, strict: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """(query, leaf id) pairs whose leaf box lower bound is < (strict) or <= bound2[query].

        All pairs descend one level per step: each pair is replaced by its two children, whose
        lower bounds are computed in one vectorised pass, and pairs above the bound are
        dropped. Children replace their parent in place, so pairs stay grouped by query in
        increasing query order."""
        m = qT.shape[1]
        rows = np.arange(m)
        nodes = np.zeros(m, dtype=np.int64)
        lo, hi, child = self._trav_lo, self._trav_hi, self._trav_child
        steps = self.depth
        if steps == 0:
            # The root is the only leaf; a zero-step "descent" still tests it against bound2.
            child = np.zeros((1, 1), dtype=np.int64)
            steps = 1
        for _ in range(steps):
            nodes = child.take(nodes, axis=0).ravel()
            rows = rows.repeat(child.shape[1])
            lb2 = _box_lb2_soa(qT, rows, lo, hi, nodes)
            bound = bound2.take(rows)
            keep = np.flatnonzero(lb2 < bound if strict else lb2 <= bound)
            nodes = nodes.take(keep)
            rows = rows.take(keep)
        return rows, self.node_leaf.take(nodes)

    def _leaf_d2_rows(self, qT: np.ndarray, rows: np.ndarray, leaves: np.ndarray) -> np.ndarray:
        """Squared distances (P, S) from query rows[j] to the points of leaf leaves[j]."""
        d2 = None
        for ax in range(3):
            d = self._leaf_rows[ax].take(leaves, axis=0)
            d -= qT[ax].take(rows)[:, None]
            d *= d
            if d2 is None:
                d2 = d
            else:
                d2 += d
        return d2

    def _leaf_d2_cols(self, qT: np.ndarray, rows: np.ndarray, leaves: np.ndarray) -> np.ndarray:
        """`_leaf_d2_rows` transposed, (S, P): reductions over a leaf's points then run down
        the first axis, which numpy does far faster than along short rows."""
        d2 = None
        for ax in range(3):
            d = self._leaf_cols[ax].take(leaves, axis=1)
            d -= qT[ax].take(rows)[None, :]
            d *= d
            if d2 is None:
                d2 = d
            else:
                d2 += d
        return d2

    def nearest_batch(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 18 for M queries: for each, the index of its nearest point and d_min in metres.

        Exact: the distance is sqrt(dx^2 + dy^2 + dz^2) to the returned point, and no point is
        nearer. Among equally near points any one may be returned. (M, 3) -> (M,), (M,).
        """
        q = _as_points(queries, "queries")
        m = len(q)
        if m == 0:
            return np.empty(0, dtype=np.int64), np.empty(0)
        qT = np.ascontiguousarray(q.T)
        rows = np.arange(m)
        # First upper bound: the exact nearest point in the leaf each query descends into.
        home = self.node_leaf.take(self._descend_to(qT, 1))
        d2 = self._leaf_d2_cols(qT, rows, home)
        slot = d2.argmin(axis=0)
        best2 = d2[slot, rows]
        best_idx = self._leaf_slots[home, slot]
        # Only leaves whose lower bound is strictly below can hold a strictly nearer point.
        r, leaves = self._surviving_leaves(qT, best2, strict=True)
        others = np.flatnonzero(leaves != home.take(r))
        r, leaves = r.take(others), leaves.take(others)
        if len(r):
            d2 = self._leaf_d2_cols(qT, r, leaves)
            pair2 = d2.min(axis=0)
            np.minimum.at(best2, r, pair2)
            # Only the winning pairs (about one per improved query) need the argmin.
            win = np.flatnonzero(pair2 == best2.take(r))
            slot = d2.take(win, axis=1).argmin(axis=0)
            best_idx[r.take(win)] = self._leaf_slots[leaves.take(win), slot]
        return best_idx, np.sqrt(best2)

    def nearest_within(self, queries: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """For each of M queries the nearest point within radius_m (closed ball): its index
        (-1 where there is none) and the distance (inf where there is none). Exact, like
        `nearest_batch`, but a flat pass: one (M, L) query-to-leaf box test, then the points of
        the leaves within reach. For the small batches of a planner's collision probes near a
        small cloud this costs a fraction of the tree descent's per-call overhead (measured:
        0.1 against 0.5 ms for 200 probes near 900 points)."""
        q = _as_points(queries, "queries")
        r = float(radius_m)
        if not (np.isfinite(r) and r >= 0.0):
            raise ValueError(f"radius_m must be finite and >= 0, got {radius_m}")
        m = len(q)
        idx = np.full(m, -1, dtype=np.int64)
        dist = np.full(m, np.inf)
        if m == 0:
            return idx, dist
        d2b = np.zeros((m, len(self.leaf_min)))
        for ax in range(3):
            col = q[:, ax, None]
            gap = np.maximum(self.leaf_min[None, :, ax] - col, col - self.leaf_max[None, :, ax])
            np.maximum(gap, 0.0, out=gap)
            d2b += gap * gap
        qi, li = np.nonzero(d2b <= r * r)  # row-major: qi ascending
        if not len(qi):
            return idx, dist
        d2 = None
        for ax in range(3):
            d = self._leaf_rows[ax][li] - q[qi, ax][:, None]  # (P, S), padding at inf
            d *= d
            d2 = d if d2 is None else d2 + d
        assert d2 is not None
        slot = d2.argmin(axis=1)
        best = d2[np.arange(len(qi)), slot]
        # Per query, its cheapest pair: sort pairs by (query, distance), take each first.
        order = np.lexsort((best, qi))
        qi, li, slot, best = qi[order], li[order], slot[order], best[order]
        first = np.flatnonzero(np.r_[True, qi[1:] != qi[:-1]])
        keep = first[best[first] <= r * r]
        rows = qi[keep]
        idx[rows] = self._leaf_slots[li[keep], slot[keep]]
        dist[rows] = np.sqrt(best[keep])
        return idx, dist

    def nearest(self, query: np.ndarray) -> tuple[int, float]:
        """Eq. 18 for one query point (3,): (index of the nearest point, d_min in metres)."""
        idx, dist = self.nearest_batch(_as_point(query, "query")[None])
        return int(idx[0]), float(dist[0])

    def knn_batch(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points of each of M queries: indices (M, k') and distances (M, k') in
        metres, each row sorted by increasing distance, exact (ties in any order).

        k' = min(k, N): asking for more neighbours than there are points returns all the
        points (the result is truncated, never padded). k must be >= 1.
        """
        q = _as_points(queries, "queries")
        k = self._check_k(k)
        m = len(q)
        if m == 0:
            return np.empty((0, k), dtype=np.int64), np.empty((0, k))
        qT = np.ascontiguousarray(q.T)
        # First upper bound: the k-th distance among the points of the smallest node on the
        # query's descent path that still holds k points.
        home = self._descend_to(qT, k)
        start, end = self.node_range[home, 0], self.node_range[home, 1]
        width = int((end - start).max())
        slot = start[:, None] + np.arange(width)[None, :]
        slot = np.where(slot < end[:, None], slot, self.n_points)  # padding column at inf
        d2 = None
        for ax in range(3):
            d = self._tree_xyz[ax].take(slot)
            d -= qT[ax][:, None]
            d *= d
            d2 = d if d2 is None else d2 + d
        bound2 = np.partition(d2, k - 1, axis=1)[:, k - 1] if width > k else d2.max(axis=1)
        # Non-strict: the leaves of those k points have bounds <= their distances <= bound2,
        # so the surviving leaves hold at least k candidates within bound2 for every query.
        r, leaves = self._surviving_leaves(qT, bound2, strict=False)
        d2 = self._leaf_d2_rows(qT, r, leaves)
        # Flat (pair-major) positions keep the candidates grouped by query.
        flat = np.flatnonzero(d2 <= bound2.take(r)[:, None])
        width = d2.shape[1]
        pair = flat // width
        cand_q = r.take(pair)
        cand_d2 = d2.ravel().take(flat)
        cand_i = self._leaf_slots.ravel().take(leaves.take(pair) * width + (flat - pair * width))
        return _top_k_grouped(cand_q, cand_d2, cand_i, m, k)

    def knn(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points of one query (3,): indices (k',), distances (k',) in metres,
        sorted ascending; k' = min(k, N) as in `knn_batch`."""
        idx, dist = self.knn_batch(_as_point(query, "query")[None], k)
        return idx[0], dist[0]

    def _check_k(self, k: int) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise TypeError(f"k must be an int, got {type(k).__name__}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        return min(int(k), self.n_points)

    def within_radius_csr(
        self, queries: np.ndarray, radius_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """All points within radius_m (closed ball: sqrt(dx^2 + dy^2 + dz^2) <= r) of each of
        M queries, CSR-style: query j's indices are `indices[offsets[j]:offsets[j + 1]]`, sorted
        ascending. Returns (indices, offsets (M + 1,))."""
        q = _as_points(queries, "queries")
        r = float(radius_m)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"radius_m must be finite and >= 0, got {radius_m}")
        m = len(q)
        n = self.n_points
        if m == 0:
            return np.empty(0, dtype=np.int64), np.zeros(1, dtype=np.int64)
        qT = np.ascontiguousarray(q.T)
        # Membership is decided on the distance itself, as a brute force would; the squared
        # bound used for pruning is widened by a few ulps so that sqrt's rounding cannot admit
        # a point from a pruned box.
        # (The absolute term covers r^2 in the subnormal range, where relative ulps fail.)
        wide2 = r * r * (1.0 + 8 * np.finfo(float).eps) + np.finfo(float).tiny
        rows, leaves = self._surviving_leaves(qT, np.full(m, wide2), strict=False)
        d2 = self._leaf_d2_rows(qT, rows, leaves)
        flat = np.flatnonzero(d2 <= wide2)
        flat = flat.take(np.flatnonzero(np.sqrt(d2.ravel().take(flat)) <= r))
        width = d2.shape[1]
        pair = flat // width
        cand_q = rows.take(pair)
        cand_i = self._leaf_slots.ravel().take(leaves.take(pair) * width + (flat - pair * width))
        # Integer keys sort by query, then by point index, in one pass.
        key = np.sort(cand_q * n + cand_i)
        owner = key // n
        offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=m))])
        return key - owner * n, offsets

    def within_radius_batch(self, queries: np.ndarray, radius_m: float) -> list[np.ndarray]:
        """`within_radius_csr` as a list of M sorted index arrays."""
        idx, offsets = self.within_radius_csr(queries, radius_m)
        return np.split(idx, offsets[1:-1]) if len(offsets) > 1 else []

    def within_radius(self, query: np.ndarray, radius_m: float) -> np.ndarray:
        """Sorted indices of the points within radius_m of one query (3,), closed ball."""
        idx, _ = self.within_radius_csr(_as_point(query, "query")[None], radius_m)
        return idx

    # ------------------------------------------------------------------------------------------
    # Box queries.

    def ray_hits(
        self, origin: np.ndarray, direction: np.ndarray, t_max: float = np.inf
    ) -> np.ndarray:
        """Leaf ids whose boxes the ray o + t d hits (the slab test, eq. 20, with the paper's
        t_enter <= t_exit and t_exit >= 0), ordered by entry time (origin inside first), ties
        by id. With a finite t_max only hits with max(t_enter, 0) <= t_max count (a segment,
        for visibility checks up to a point).

        Inner nodes are pruned with the same test; their boxes contain their leaves' boxes and
        the slab arithmetic is monotone in the box bounds, so no hit leaf is ever pruned.
        """
        o = _as_point(origin, "origin")
        d = _as_point(direction, "direction")
        if not np.any(d != 0.0):
            raise ValueError("ray direction must be non-zero")
        if np.isnan(t_max):
            raise ValueError("t_max must not be NaN")
        nodes = np.zeros(1, dtype=np.int64)
        hit_nodes, hit_t = [], []
        while len(nodes):
            hit, t0, _ = _slab(o, d, self.node_min[nodes], self.node_max[nodes])
            hit &= np.maximum(t0, 0.0) <= t_max
            nodes, t0 = nodes[hit], t0[hit]
            leaf = self.node_leaf[nodes] >= 0
            hit_nodes.append(nodes[leaf])
            hit_t.append(t0[leaf])
            nodes = self.node_children[nodes[~leaf]].ravel()
        leaf_ids = self.node_leaf[np.concatenate(hit_nodes)]
        t = np.concatenate(hit_t)
        return leaf_ids[np.lexsort((leaf_ids, t))]

    def overlapping_leaves(self, box: AABB, inflate_m: float = 0.0) -> np.ndarray:
        """Sorted ids of the leaves whose boxes, inflated by inflate_m (eq. 21), overlap `box`
        by the paper's test |c_A - c_B| <= h_A + h_B on all axes (as `aabb_overlap_batch`).

        Inner nodes are pruned by the min/max interval test widened by a few ulps of the
        coordinates' scale, so rounding in the centre/half-extent form cannot lose a leaf."""
        r = float(inflate_m)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"inflate_m must be finite and >= 0, got {inflate_m}")
        b_lo = _as_point(box.min, "box.min")
        b_hi = _as_point(box.max, "box.max")
        scale = max(
            float(np.abs(b_lo).max()),
            float(np.abs(b_hi).max()),
            r,
            float(np.abs(self.node_min[0]).max()),
            float(np.abs(self.node_max[0]).max()),
        )
        slack = _OVERLAP_SLACK_ULPS * np.finfo(float).eps * max(scale, 1e-300)
        nodes = np.zeros(1, dtype=np.int64)
        found = []
        while len(nodes):
            lo = self.node_min[nodes] - r
            hi = self.node_max[nodes] + r
            near = np.all((lo <= b_hi + slack) & (b_lo <= hi + slack), axis=1)
            nodes = nodes[near]
            leaf = self.node_leaf[nodes] >= 0
            found.append(nodes[leaf])
            nodes = self.node_children[nodes[~leaf]].ravel()
        cand = self.node_leaf[np.concatenate(found)]
        lo, hi = self.leaf_min[cand] - r, self.leaf_max[cand] + r
        ok = aabb_overlap_batch(lo, hi, b_lo[None], b_hi[None])[:, 0]
        return np.sort(cand[ok])


def _box_lb2_soa(
    qT: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray, nodes: np.ndarray
) -> np.ndarray:
    """Squared distance from query rows[j] to box nodes[j] (0 inside, else to the nearest
    face, edge or corner): the lower bound of eq. 18 over the box's points. qT is (3, M), lo
    and hi (3, n_boxes).

    Per axis max(lo - q, q - hi, 0), squared, summed x, y, z in that order: the same operations
    in the same order as a point's squared distance (p - q per axis, squared, summed x, y, z)
    in `_leaf_d2_rows`. Rounding is monotone, so for any point p in the box the computed bound
    never exceeds the computed distance, and pruning on it is exact (module docstring)."""
    lb2 = None
    for ax in range(3):
        qa = qT[ax].take(rows)
        d = lo[ax].take(nodes)
        d -= qa
        np.maximum(d, qa - hi[ax].take(nodes), out=d)
        np.maximum(d, 0.0, out=d)
        d *= d
        if lb2 is None:
            lb2 = d
        else:
            lb2 += d
    return lb2


def _top_k_grouped(
    cand_q: np.ndarray, cand_d2: np.ndarray, cand_i: np.ndarray, m: int, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest candidates of each of m queries, sorted; candidates come grouped by
    query (cand_q non-decreasing) and each query has at least k.

    Candidate counts have a long tail (a query whose first bound was loose), so one padded
    (m, max count) block would cost m times the worst count. Queries are bucketed by count
    into power-of-two widths instead, and each bucket is partitioned in its own block; the
    blocks together hold at most twice the candidates."""
    counts = np.bincount(cand_q, minlength=m)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out_i = np.empty((m, k), dtype=np.int64)
    out_d2 = np.empty((m, k))
    width_of = np.maximum(k, 1 << np.ceil(np.log2(np.maximum(counts, 1))).astype(np.int64))
    pad_d2 = np.concatenate([cand_d2, [np.inf]])  # the padding slot sorts last
    pad_i = np.concatenate([cand_i, [-1]])
    pad = len(cand_d2)
    for w in np.unique(width_of):
        qs = np.flatnonzero(width_of == w)
        slot = first.take(qs)[:, None] + np.arange(w)[None, :]
        slot = np.where(slot < (first.take(qs) + counts.take(qs))[:, None], slot, pad)
        block = pad_d2.take(slot)
        # numpy's default row argsort beats argpartition on short rows; partition first only
        # when rows are long.
        if w > 128:
            part = np.argpartition(block, k - 1, axis=1)[:, :k]
            slot = np.take_along_axis(slot, part, axis=1)
            block = np.take_along_axis(block, part, axis=1)
        srt = np.argsort(block, axis=1)[:, :k]
        sel = np.take_along_axis(slot, srt, axis=1)
        out_d2[qs] = pad_d2.take(sel)
        out_i[qs] = pad_i.take(sel)
    return out_i, np.sqrt(out_d2)


def _ranges(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Concatenation of arange(s, e) for each pair, vectorised."""
    sizes = ends - starts
    total = int(sizes.sum())
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return np.arange(total) - np.repeat(first - starts, sizes)
