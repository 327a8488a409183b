"""Damped-least-squares inverse kinematics per finger: the paper's eq. 16.

    q* = argmin_{q in Q}  ||trans(T_f,i(q)) - t||^2  +  w_theta * angle(rot(T_f,i(q)), R*)^2

is a least-squares problem in the residual

    e(q) = [ t - p(q) ;  sqrt(w_theta) * log(R* R(q)^T) ]      (metres; sqrt(w_theta) x radians)

whose squared norm is exactly eq. 16 (`log` gives the rotation vector in hand axes; its norm is
the angle). Each iteration takes the damped least-squares step

    dq = J^T (J J^T + l^2 I)^-1 e  =  (J^T J + l^2 I)^-1 J^T e

(the right-hand form solves a dof x dof system: 1x1 for a curl finger, 3x3 for the thumb) with:

- joint limits: every iterate is clamped into Q, and a joint resting on a limit that the
  descent direction pushes out of Q is held there while the step is solved for the other
  joints (projected Newton), so a joint on its limit never stalls the others;
- a velocity limit: the step is scaled so that no joint moves more than `max_step_rad`;
- adaptive damping: l^2 = (1 - sigma_min^2 / d^2)+ * min(d^2, |e|^2) + mu with d = `damping`.
  It is zero while the smallest singular value of J is above d and rises smoothly as the finger
  nears a singularity (Nakamura; Chiaverini); it is capped by the squared error (Sugihara's
  Levenberg-Marquardt IK) so that it fades at the goal and a target at a singular configuration
  still converges fast; mu is the Levenberg-Marquardt term, raised when a step fails to lower
  eq. 16 and lowered by the gain ratio when one succeeds (Nielsen), so every accepted iterate
  lowers eq. 16 and a large residual does not zigzag;
- an iteration bound per start and an optional time budget.

Which terms apply: a curl finger (index..pinky) has one joint, which cannot meet an
orientation, so it solves the position term only. The thumb's three joints have no redundancy
for a full pose, so its orientation is the lower-priority term: minimising the weighted sum
picks among the configurations that put the tip on the target (the thumb has several), and a
final position-only pass restores the position tolerance if the weighted optimum traded some
of it for orientation.

Unreachable targets: a curl finger's problem is one-dimensional and is solved globally: a dense
table of the fingertip over the joint range brackets every local minimum of the distance, and a
safeguarded secant search on the derivative refines the best two. The thumb restarts the DLS
from the lowest local minima of the distance over a table of its joint grid (its position map
folds: several configurations reach one point, and a start can end on a branch stopped by a
limit). Either way the answer is the nearest reachable fingertip found, with `reached=False`
and the distance in `reason`; a table lower bound on the distance skips the DLS from the start
when no configuration can reach.

Speed: the solver calls pinocchio directly on the hand model's `model` / `data` / `coupling`
(one forward pass gives the tip pose and the Jacobian), uses only the finger's own columns of
the coupling, does the dof x dof algebra on Python floats (numpy's per-call overhead dominates
at this size), and keeps the per-finger tables in a cache keyed by the hand model.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from config.schema import IKSettings
from planning.hand_model import HandModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# Numerical constants, not tunables: each sits far below any accuracy a user would ask for.
_AT_LIMIT_RAD = 1e-12  # a joint this close to a limit counts as resting on it
_MIN_STEP_RAD = 1e-10  # a step this small moves a fingertip by < 1e-11 m
# An accepted step gaining less than 10 nm, or a millionth of the remaining distance (0.1 um
# at 10 cm): the start has converged to its (constrained) minimum.
_MIN_PROGRESS_M = 1e-8
_MIN_PROGRESS_REL = 1e-6
_FLOOR, _TINY = 1e-12, 1e-300  # the least damping: relative to trace(J^T J), absolute
_MU_MAX = 1e6  # Levenberg-Marquardt damping at which no step lowers the cost: a minimum
_ROT_TOL = 1e-6  # how far from orthonormal a target rotation may be
# Table resolution over each joint range: one cell of a curl finger is 5.3 mrad (the tip moves
# about 0.5 mm); the thumb's table minima seed its restarts.
_CURL_SAMPLES = 257
_THUMB_GRID = (13, 21, 7)  # thumb_cmc_roll, thumb_cmc_yaw, thumb_cmc_pitch
_THUMB_RESTARTS = 4  # table minima the thumb restarts from when the first start fails
_SECANT_MAX = 40  # the safeguarded secant needs 5-10 evaluations; this bounds a pathology


@dataclass(frozen=True, eq=False)
class IKResult:
    """One finger's answer to eq. 16.

    `q_act` (7,) radians, read-only, is `q_start_act` with only this finger's actuated joints
    changed, and those inside their limits. `position_error_m` is the fingertip's distance from
    the target; `orientation_error_rad` the angle between the tip's rotation and the target
    rotation, or None when no rotation was given. `reached` means the position is within
    tolerance (the orientation is a soft, lower-priority term and never decides it).
    `iterations` counts kinematic evaluations: the DLS iterations of every start plus the 1-D
    refinement's. `reason` says what happened, in words. `trace` (only with `trace=True`) holds
    one (k, 7) array per start: its seed, then each accepted iterate (a curl finger's global
    search: its table seed and the refined point, at most one table cell, 5.3 mrad, apart).
    """

    q_act: np.ndarray
    finger: str
    position_error_m: float
    orientation_error_rad: float | None
    reached: bool
    iterations: int
    reason: str
    trace: tuple[np.ndarray, ...] = ()


# ----------------------------------------------------------------------------------------------
# Per-finger data, computed once per hand model.


class _Kernel:
    """One finger's kinematics as the solver uses it, and its table over the joint range."""

    def __init__(self, model: HandModel, finger: str) -> None:
        chain = model.fingers[finger]
        self.pin_model = model.model
        self.pin_data = model.data
        self.frame_id = model.model.getFrameId(chain.tip_frame, pin.FrameType.BODY)
        self.index = np.array(chain.actuated_index, dtype=np.intp)
        self.dof = chain.dof
        self.coupling = model.coupling
        # q_full = coupling @ q_act; during a solve only this finger's columns vary.
        self.columns = np.ascontiguousarray(model.coupling[:, self.index])
        self.lo = [float(v) for v in chain.lower_rad]
        self.hi = [float(v) for v in chain.upper_rad]
        self._build_table()

    def evaluate(
        self, base_full: np.ndarray, q: list[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip position (3,), rotation (3, 3) and Jacobian (6, dof) [linear; angular] in hand
        axes at the finger's joints q: one pinocchio forward pass serves all three."""
        q_full = base_full + self.columns @ q
        J = pin.computeFrameJacobian(self.pin_model, self.pin_data, q_full, self.frame_id, _LWA)
        pose = pin.updateFramePlacement(self.pin_model, self.pin_data, self.frame_id)
        return pose.translation, pose.rotation, J @ self.columns

    def _build_table(self) -> None:
        if self.dof not in (1, len(_THUMB_GRID)):
            raise ValueError(f"no IK table layout for a finger of {self.dof} joints")
        shape = (_CURL_SAMPLES,) if self.dof == 1 else _THUMB_GRID
        axes = [np.linspace(a, b, n) for a, b, n in zip(self.lo, self.hi, shape, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dof)
        base = np.zeros(self.pin_model.nq)  # the table's finger does not see other joints
        p = np.empty((len(grid), 3))
        R = np.empty((len(grid), 3, 3))
        Jp = np.empty((len(grid), 3, self.dof))
        for i, q in enumerate(grid):
            pi, Ri, Ji = self.evaluate(base, q.tolist())
            p[i], R[i], Jp[i] = pi, Ri, Ji[:3]
        self.table_q, self.table_p, self.table_R, self.table_Jp = grid, p, R, Jp
        # Every q lies within half a cell (per joint) of a table entry, so its tip lies within
        # sum(half cell x that joint's fastest tip speed) of that entry's tip (10 % above the
        # fastest sampled): a lower bound on the nearest distance that costs no iteration.
        cell = np.array([(a[-1] - a[0]) / (len(a) - 1) for a in axes])
        speed = np.linalg.norm(Jp, axis=1).max(axis=0) * 1.1
        self.table_slack_m = float(0.5 * np.sum(cell * speed))
        # The same bound around each entry, from the tip speeds sampled there: how much closer
        # than the entry its cell can bring the tip, to first order.
        self.entry_slack_m = 0.5 * np.linalg.norm(Jp, axis=1) @ cell


_KERNELS: weakref.WeakKeyDictionary[HandModel, dict[str, _Kernel]] = weakref.WeakKeyDictionary()


def prepare(model: HandModel) -> None:
    """Build every finger's solver tables for this hand model now (some 10-30 ms, once per
    model) rather than in the first solve_finger call: for a worker's warm-up."""
    for finger in model.fingers:
        _kernel(model, finger)


def _kernel(model: HandModel, finger: str) -> _Kernel:
    per_model = _KERNELS.setdefault(model, {})
    k = per_model.get(finger)
    if k is None:
        k = per_model[finger] = _Kernel(model, finger)
    return k


# ----------------------------------------------------------------------------------------------
# Small dense algebra on Python floats.


def _min_eig_sym3(a: list[list[float]]) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix (Smith's closed form)."""
    a00, a01, a02 = a[0]
    a11, a12, a22 = a[1][1], a[1][2], a[2][2]
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 0.0:
        return q  # a multiple of the identity
    p = math.sqrt(p2 / 6.0)
    det_b = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = max(-1.0, min(1.0, det_b / (2.0 * p * p * p)))
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)


def _solve_sym3(a: list[list[float]], d: float, g: list[float]) -> list[float]:
    """(A + d I)^-1 g for a symmetric 3x3 A, by cofactors (A + d I is positive definite)."""
    m00, m01, m02 = a[0][0] + d, a[0][1], a[0][2]
    m11, m12, m22 = a[1][1] + d, a[1][2], a[2][2] + d
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    g0, g1, g2 = g
    return [
        (c00 * g0 + c01 * g1 + c02 * g2) / det,
        (c01 * g0 + c11 * g1 + c12 * g2) / det,
        (c02 * g0 + c12 * g1 + c22 * g2) / det,
    ]


# ----------------------------------------------------------------------------------------------
# One solve: its fixed data and its starts.


@dataclass
class _Start:
    q: list[float]  # the finger's joints
    position_error_m: float
    angle_rad: float | None
    cost: float  # the eq. 16 value this start minimised
    iterations: int
    status: str  # "converged" | "stationary" | "iterations" | "budget"
    trace: list[list[float]]


class _Problem:
    """The fixed data of one solve_finger call, shared by its starts."""

    def __init__(
        self,
        k: _Kernel,
        base_full: np.ndarray,
        target: np.ndarray,
        rotation: np.ndarray | None,
        w_theta: float,
        settings: IKSettings,
        tolerance_m: float,
        deadline_ns: int | None,
        clock: Callable[[], int],
    ) -> None:
        self.k = k
        self.base_full = base_full
        self.target = target
        self.rotation = rotation
        self.w_theta = w_theta
        self.sqrt_w = math.sqrt(w_theta)
        self.weights = np.array([1.0, 1.0, 1.0] + [self.sqrt_w] * 3)  # e's rows, eq. 16
        self.damping2 = settings.damping**2
        self.max_iterations = settings.max_iterations
        self.max_step = settings.max_step_rad
        self.tolerance_m = tolerance_m
        self.deadline_ns = deadline_ns
        self.clock = clock
        self.iterations = 0  # over every start of the call
        self.out_of_time = False
        self.proven_unreachable = False  # by the table's lower bound on the distance

    # --- the cost --------------------------------------------------------------------------

    def residual(
        self, p: np.ndarray, R: np.ndarray, J: np.ndarray, with_rotation: bool
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """e, its Jacobian and eq. 16 = |e|^2: the position rows, plus the sqrt(w_theta)-
        weighted rotation rows when the orientation term applies."""
        if with_rotation:
            e = np.concatenate((self.target - p, pin.log3(self.rotation @ R.T))) * self.weights
            Je = J * self.weights[:, None]
        else:
            e = self.target - p
            Je = J[:3]
        return e, Je, float(e @ e)

    def angle(self, R: np.ndarray) -> float | None:
        if self.rotation is None:
            return None
        return float(np.linalg.norm(pin.log3(self.rotation @ R.T)))

    def expired(self) -> bool:
        if self.deadline_ns is not None and self.clock() >= self.deadline_ns:
            self.out_of_time = True
        return self.out_of_time

    # --- the DLS step -----------------------------------------------------------------------

    def _lambda2(self, s2_min: float, cost: float) -> float:
        # Zero while sigma_min >= damping, rising smoothly as it falls (singularity-robust
        # damping), and never above the squared error, so it fades at the goal (Sugihara).
        if s2_min >= self.damping2:
            return 0.0
        return (1.0 - max(s2_min, 0.0) / self.damping2) * min(self.damping2, cost)

    def _damped(
        self, A: list[list[float]], g: list[float], free: list[int], cost: float, mu: float
    ) -> list[float]:
        """(A_ff + l^2 I)^-1 g_f over the free joints."""
        # The floor (relative to the trace) keeps the system positive definite under rounding
        # should the tolerance be set absurdly small; it is far below any damping in use.
        n = len(free)
        if n == 1:
            i = free[0]
            s2 = A[i][i]
            return [g[i] / (s2 + max(self._lambda2(s2, cost) + mu, _FLOOR * s2, _TINY))]
        if n == 3:
            lam2 = self._lambda2(_min_eig_sym3(A), cost) + mu
            return _solve_sym3(A, max(lam2, _FLOOR * (A[0][0] + A[1][1] + A[2][2]), _TINY), g)
        i, j = free  # two free joints: the 2x2 case in closed form
        a, b, d = A[i][i], A[i][j], A[j][j]
        half = 0.5 * (a - d)
        s2_min = 0.5 * (a + d) - math.sqrt(half * half + b * b)
        lam2 = max(self._lambda2(s2_min, cost) + mu, _FLOOR * (a + d), _TINY)
        a, d = a + lam2, d + lam2
        det = a * d - b * b
        return [(d * g[i] - b * g[j]) / det, (a * g[j] - b * g[i]) / det]

    def step(
        self, q: list[float], e: np.ndarray, Je: np.ndarray, cost: float, mu: float
    ) -> list[float]:
        """The projected, velocity-limited DLS step from q."""
        k = self.k
        A = (Je.T @ Je).tolist()
        g = (Je.T @ e).tolist()  # the descent direction of eq. 16 in joint space
        # A joint resting on a limit that the descent pushes out of Q would only be clamped
        # back, its share of the step lost: hold it and solve for the others (projected
        # Newton, Bertsekas 1982). The gradient decides, not the coupled step's sign, which
        # can point outward while the cost still falls inward.
        free = [
            i
            for i in range(k.dof)
            if not (g[i] < 0.0 and q[i] <= k.lo[i] + _AT_LIMIT_RAD)
            and not (g[i] > 0.0 and q[i] >= k.hi[i] - _AT_LIMIT_RAD)
        ]
        if not free:
            return [0.0] * k.dof
        dq = [0.0] * k.dof
        for i, v in zip(free, self._damped(A, g, free, cost, mu), strict=True):
            dq[i] = v
        biggest = max(abs(v) for v in dq)
        if biggest > self.max_step:
            s = self.max_step / biggest  # uniform scaling keeps the step's direction
            dq = [v * s for v in dq]
        return dq

    def run(self, seed: list[float], with_rotation: bool, trace: bool) -> _Start:
        """Levenberg-Marquardt-safeguarded DLS from one seed (the finger's joints)."""
        k = self.k
        lo, hi = k.lo, k.hi
        q = [min(max(v, a), b) for v, a, b in zip(seed, lo, hi, strict=True)]
        p, R, J = k.evaluate(self.base_full, q)
        e, Je, cost = self.residual(p, R, J, with_rotation)
        tol2 = self.tolerance_m**2
        mu, nu = 0.0, 2.0
        iterations = 0
        status = "iterations"
        rows = [q] if trace else []
        while True:
            if cost <= tol2:
                status = "converged"
                break
            if iterations >= self.max_iterations:
                break
            if self.expired():
                status = "budget"
                break
            dq = self.step(q, e, Je, cost, mu)
            if max(abs(v) for v in dq) < _MIN_STEP_RAD:
                status = "stationary"  # a (constrained) stationary point of eq. 16
                break
            q_new = [min(max(v + d, a), b) for v, d, a, b in zip(q, dq, lo, hi, strict=True)]
            p_new, R_new, J_new = k.evaluate(self.base_full, q_new)
            e_new, Je_new, cost_new = self.residual(p_new, R_new, J_new, with_rotation)
            iterations += 1
            if cost_new < cost:
                # Gain ratio: the actual decrease over the linear model's, for the step taken
                # (after the clamp). Near 1 the model is good and mu shrinks; near 0 it grows
                # (Nielsen's update), which keeps a large-residual solve from zigzagging.
                r = e - Je @ [x - y for x, y in zip(q_new, q, strict=True)]
                predicted = cost - float(r @ r)
                rho = (cost - cost_new) / predicted if predicted > 0.0 else 0.0
                gain = math.sqrt(cost) - math.sqrt(cost_new)
                q, p, R, e, Je, cost = q_new, p_new, R_new, e_new, Je_new, cost_new
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                if mu < self.damping2 * 1e-6:
                    mu = 0.0
                nu = 2.0
                if trace:
                    rows.append(q)
                if gain < max(_MIN_PROGRESS_M, _MIN_PROGRESS_REL * math.sqrt(cost)):
                    status = "stationary" if cost > tol2 else "converged"
                    break
            else:
                # The linear model overshot: damp harder and retry from the same q (the step
                # limit and the clamp keep every candidate inside Q).
                mu = max(mu * nu, self.damping2 * 1e-2)
                nu *= 2.0
                if mu > _MU_MAX:
                    status = "stationary"
                    break
        self.iterations += iterations
        return _Start(
            q=q,
            position_error_m=float(np.linalg.norm(self.target - p)),
            angle_rad=self.angle(R),
            cost=cost,
            iterations=iterations,
            status=status,
            trace=rows,
        )

    # --- global search over the table -------------------------------------------------------

    def table_d2(self) -> np.ndarray:
        """Squared fingertip distance from the target at every table entry."""
        d = self.k.table_p - self.target
        return np.einsum("ij,ij->i", d, d)

    def note_unreachable(self, d2: np.ndarray) -> None:
        """Whether the table proves the target out of reach: its nearest entry, less the bound
        on how much closer any configuration can be, still beyond the tolerance."""
        bound = math.sqrt(float(d2.min())) - self.k.table_slack_m
        self.proven_unreachable = bound > self.tolerance_m

    def table_cost(self) -> np.ndarray:
        """Eq. 16 at every table entry."""
        cost = self.table_d2()
        if self.rotation is not None and self.w_theta > 0.0:
            # angle = arccos((tr(R*^T R) - 1) / 2), over the whole table at once.
            tr = np.einsum("ij,nij->n", self.rotation, self.k.table_R)
            cost = cost + self.w_theta * np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)) ** 2
        return cost

    def scan_curl(self, trace: bool) -> _Start:
        """A curl finger's exact nearest point. Every local minimum of f(q) = |p(q) - t|^2 on
        the joint range lies in a table cell where g = f'/2 = J^T (p - t) turns from - to +,
        or on a limit; the two best are refined by a safeguarded secant search on g."""
        k = self.k
        d = k.table_p - self.target
        f = np.einsum("ij,ij->i", d, d)
        g = np.einsum("ij,ij->i", k.table_Jp[:, :, 0], d)
        last = len(f) - 1
        candidates = [
            (float(min(f[i], f[i + 1])), int(i), int(i) + 1)
            for i in np.flatnonzero((g[:-1] <= 0.0) & (g[1:] >= 0.0))
        ]
        if g[0] > 0.0:  # f rises from the lower limit: a minimum on it
            candidates.append((float(f[0]), 0, 0))
        if g[-1] < 0.0:  # f still falls at the upper limit: a minimum on it
            candidates.append((float(f[-1]), last, last))
        candidates.sort()
        best: _Start | None = None
        for _, i, j in candidates[:2]:
            start = self._secant(i, j, f, g, trace)
            if best is None or start.cost < best.cost:
                best = start
        assert best is not None, "a continuous f on a closed interval has a minimum"
        return best

    def _secant(
        self, i: int, j: int, f_table: np.ndarray, g_table: np.ndarray, trace: bool
    ) -> _Start:
        k = self.k
        a, b = float(k.table_q[i, 0]), float(k.table_q[j, 0])
        ga, gb = float(g_table[i]), float(g_table[j])
        seed = a if f_table[i] <= f_table[j] else b
        q = seed
        evaluations = 0
        side = 0
        # Illinois regula falsi on g: keeps the minimum bracketed, converges superlinearly.
        while b - a > 1e-9 and evaluations < _SECANT_MAX and not self.expired():
            q = b - gb * (b - a) / (gb - ga) if gb != ga else 0.5 * (a + b)
            p, _, J = k.evaluate(self.base_full, [q])
            gq = float(J[:3, 0] @ (p - self.target))
            evaluations += 1
            if gq == 0.0:
                break
            if gq < 0.0:
                a, ga = q, gq
                if side == -1:
                    gb *= 0.5
                side = -1
            else:
                b, gb = q, gq
                if side == 1:
                    ga *= 0.5
                side = 1
        p, R, _ = k.evaluate(self.base_full, [q])
        self.iterations += evaluations
        err = float(np.linalg.norm(self.target - p))
        return _Start(
            q=[q],
            position_error_m=err,
            angle_rad=self.angle(R),
            cost=err * err,
            iterations=evaluations,
            status="converged" if err <= self.tolerance_m else "stationary",
            trace=[[seed], [q]] if trace else [],
        )


# ----------------------------------------------------------------------------------------------
# The entry point.


def _vector(x: object, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {a}")
    return a


def _rotation(x: object) -> np.ndarray:
    R = np.asarray(x, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"target_rotation must be a finite 3x3 matrix, got shape {R.shape}")
    if np.abs(R.T @ R - np.eye(3)).max() > _ROT_TOL or np.linalg.det(R) < 0.0:
        raise ValueError("target_rotation must be a rotation matrix (orthonormal, det +1)")
    return R


def solve_finger(
    model: HandModel,
    finger: str,
    target_position_hand: np.ndarray,
    q_start_act: np.ndarray,
    settings: IKSettings,
    *,
    target_rotation: np.ndarray | None = None,
    w_theta: float = 0.0,
    tolerance_m: float | None = None,
    budget_ms: float | None = None,
    clock: Callable[[], int] = time.monotonic_ns,
    trace: bool = False,
) -> IKResult:
    """Joint angles that put one finger's tip on a target: eq. 16 by damped least squares.

    `target_position_hand` (3,) metres, hand frame; `q_start_act` (7,) radians, the current or
    previous configuration, where the DLS starts. `target_rotation` (3, 3, hand_R_tip) with
    `w_theta` > 0 (eq. 16's weight against squared metres, `settings.planning.scoring.w_theta`)
    adds the orientation term, which only the thumb can act on. `tolerance_m` overrides
    `settings.tolerance_m`. `budget_ms` bounds the solve's time (e.g. `settings.budgets.ik_ms`;
    checked once per iteration on `clock`, monotonic nanoseconds); without it only the
    iteration bound applies: `settings.max_iterations` per start, at most 5 starts for a
    position and 10 for a pose.
    `trace=True` records every start's iterates in `IKResult.trace`.

    Only the finger's own actuated joints change, and they end inside their limits (a start
    outside is clamped first). An unreachable target gives the nearest reachable fingertip
    found, `reached=False`, and the distance in `reason`. Raises ValueError for an unknown
    finger and for a malformed or non-finite input. Not thread-safe: it runs on the hand
    model's pinocchio Data, as HandModel's own methods do.
    """
    if finger not in model.fingers:
        raise ValueError(f"unknown finger {finger!r} (known: {', '.join(model.fingers)})")
    target = _vector(target_position_hand, 3, "target_position_hand")
    q0 = _vector(q_start_act, len(model.actuated_joint_names), "q_start_act")
    rotation = None if target_rotation is None else _rotation(target_rotation)
    if not (math.isfinite(w_theta) and w_theta >= 0.0):
        raise ValueError(f"w_theta must be finite and >= 0, got {w_theta}")
    tol = settings.tolerance_m if tolerance_m is None else float(tolerance_m)
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tolerance_m must be finite and > 0, got {tol}")
    if budget_ms is not None and not (math.isfinite(budget_ms) and budget_ms > 0.0):
        raise ValueError(f"budget_ms must be finite and > 0, got {budget_ms}")

    k = _kernel(model, finger)
    deadline = None if budget_ms is None else clock() + int(budget_ms * 1e6)
    q_other = q0.copy()
    q_other[k.index] = 0.0
    prob = _Problem(
        k, k.coupling @ q_other, target, rotation, w_theta, settings, tol, deadline, clock
    )
    seed = q0[k.index].tolist()
    weighted = rotation is not None and w_theta > 0.0 and k.dof > 1
    starts: list[_Start] = []
    if weighted:
        best = _solve_pose(prob, seed, trace, starts)
    else:
        best = _solve_position(prob, seed, trace, starts)

    q_out = q0.copy()
    q_out[k.index] = best.q
    q_out.setflags(write=False)
    reached = best.position_error_m <= tol
    return IKResult(
        q_act=q_out,
        finger=finger,
        position_error_m=best.position_error_m,
        orientation_error_rad=best.angle_rad,
        reached=reached,
        iterations=prob.iterations,
        reason=_reason(prob, best, reached, weighted),
        trace=tuple(_trace_rows(q0, k, s.trace) for s in starts) if trace else (),
    )


def _trace_rows(q0: np.ndarray, k: _Kernel, rows: list[list[float]]) -> np.ndarray:
    out = np.repeat(q0[None, :], len(rows), axis=0)
    out[:, k.index] = rows
    return out


def _solve_position(prob: _Problem, seed: list[float], trace: bool, starts: list[_Start]) -> _Start:
    """Position-only eq. 16: the DLS from the start; if that does not reach, the global search
    (a curl finger) or restarts from the table's best local minima (the thumb)."""
    k = prob.k
    d2 = prob.table_d2()
    # When even the table's lower bound on the nearest distance exceeds the tolerance, no
    # start can reach: skip the DLS from the start and go to the nearest-point search.
    prob.note_unreachable(d2)
    best: _Start | None = None
    if not prob.proven_unreachable:
        best = prob.run(seed, with_rotation=False, trace=trace)
        starts.append(best)
        if best.status in ("converged", "budget"):
            return best
    if k.dof == 1:
        other = prob.scan_curl(trace)
        starts.append(other)
        return other if best is None or other.cost < best.cost else best
    return _restarts(prob, d2, False, trace, starts, best)


def _restarts(
    prob: _Problem,
    table_cost: np.ndarray,
    with_rotation: bool,
    trace: bool,
    starts: list[_Start],
    best: _Start | None,
) -> _Start:
    """The thumb's multi-start: DLS from the table's lowest local minima of the cost, lowest
    first, until one converges. Its position map folds (several configurations put the tip on
    one point), so the nearest table entry alone may lie on a branch that ends at a limit."""
    k = prob.k
    for i in _table_minima(table_cost, _THUMB_RESTARTS):
        if prob.out_of_time:
            break
        if best is not None:
            if with_rotation:
                # A full pose is rarely attainable with three joints, and then every branch
                # ends at a similar cost: restart only where the table already does better.
                if table_cost[i] >= best.cost:
                    continue
            elif math.sqrt(table_cost[i]) - 2.0 * k.entry_slack_m[i] > math.sqrt(best.cost):
                # This minimum's cell cannot come near the best point found (twice the
                # first-order bound, for the curvature).
                continue
        start = prob.run(k.table_q[i].tolist(), with_rotation, trace)
        starts.append(start)
        if best is None or start.cost < best.cost:
            best = start
        if start.status == "converged":
            break
    assert best is not None, "the table has at least one local minimum"
    return best


def _table_minima(cost: np.ndarray, n: int) -> np.ndarray:
    """The table indices of the n lowest local minima of a cost over the thumb's grid (entries
    no higher than their face neighbours), lowest first."""
    c = cost.reshape(_THUMB_GRID)
    padded = np.pad(c, 1, constant_values=np.inf)
    is_min = np.ones(c.shape, dtype=bool)
    centre = (slice(1, -1),) * 3
    for axis in range(3):
        for lo, hi in ((0, -2), (2, None)):  # the neighbour below, then above, along axis
            window = list(centre)
            window[axis] = slice(lo, hi)
            is_min &= c <= padded[tuple(window)]
    flat = np.flatnonzero(is_min.ravel())
    return flat[np.argsort(cost[flat])][:n]


def _solve_pose(prob: _Problem, seed: list[float], trace: bool, starts: list[_Start]) -> _Start:
    """The thumb with an orientation: the weighted eq. 16 from the start and, unless that met
    the whole pose, from the table's best local minima of eq. 16; keep the lowest cost, then
    restore the position tolerance with a position-only pass (position has the priority)."""
    best = prob.run(seed, with_rotation=True, trace=trace)
    starts.append(best)
    if best.status not in ("converged", "budget"):
        best = _restarts(prob, prob.table_cost(), True, trace, starts, best)
    if best.position_error_m > prob.tolerance_m and not prob.out_of_time:
        # Start where the weighted optimum ended, on the branch its orientation chose.
        polish = prob.run(best.q, with_rotation=False, trace=trace)
        starts.append(polish)
        best = polish
        if polish.status not in ("converged", "budget"):
            # The position itself is out of reach: the nearest point wins over orientation.
            d2 = prob.table_d2()
            prob.note_unreachable(d2)
            best = _restarts(prob, d2, False, trace, starts, best)
    return best


def _reason(prob: _Problem, best: _Start, reached: bool, weighted: bool) -> str:
    where = (
        f"fingertip {best.position_error_m * 1e3:.3f} mm from the target"
        f" (tolerance {prob.tolerance_m * 1e3:.3f} mm)"
    )
    if best.angle_rad is not None:
        where += f", orientation {best.angle_rad:.3f} rad off"
        if not weighted:
            why = "a curl finger has one joint" if prob.k.dof == 1 else "w_theta is 0"
            where += f" (not solved for: {why})"
    late = f"time budget exhausted after {prob.iterations} iterations"
    if reached:
        return f"reached: {where}" + (f"; {late}" if prob.out_of_time else "")
    if prob.out_of_time:
        return f"{late}: {where}"
    if best.status == "iterations" and not prob.proven_unreachable:
        return f"not reached within {prob.max_iterations} iterations per start: {where}"
    return (
        f"unreachable: the nearest reachable fingertip found is"
        f" {best.position_error_m * 1e3:.3f} mm from the target"
        + where[where.index(" (tolerance") :]
    )
