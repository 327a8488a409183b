"""The wrist approach: where the hand base goes for a grasp, and a collision-free way there.

Everything is in the CURRENT hand frame (`hand_base_link` where the scene was perceived): a
base pose `hand_T_X` maps points from the moved hand's frame into it, p_current = hand_T_X @
p_X, and the collision scene stays the scene as perceived (`CollisionScene` poses the hand
at `base_T`).

Grasp pose (`grasp_pose`). The planner's finger searches assume the object sits in the grasp
region, so the base moves until it does: in the grasp frame the object's centre lies on the
nominal grasp centre's y and z, and on its x too, unless the object is so deep that its near
face (its extent along the grasp frame's x, the palm normal) would then come closer than
`palm_gap_m` to the palm's front surface (read from the URDF's palm box): then the near face
sits palm_gap_m in front of the palm. (The nominal depth is where the thumb can still reach
round the far side of a palm-sized object; a smaller object pulled in to the palm gap would
leave the thumb nothing to oppose.)
The only rotation is a yaw about the support plane's normal (about hand y without a plane):
tilting the hand about a horizontal axis would tip the fingers into the table or over the
object. A box is yawed so that its nearest vertical face (horizontal face normal) squarely
faces the palm (|yaw| <= 45 deg, the face normals repeat every 90 deg); round shapes need no
yaw. The pre-grasp is the grasp pose moved back `approach_clearance_m` along its palm normal,
so the last stretch is a straight push of the open hand onto the object.

Yaw axis sign. A plane normal and its opposite describe the same axis; `yaw_axis` flips it so
its hand-y component is >= 0, so a yaw means the same turn whichever way perception oriented
the plane, and without a plane the axis is +y.

Path (`plan_wrist_path`). RRT* (`planning.rrt_star`) over s = (x, y, z, yaw): the base's
translation and its yaw about the same axis, with metric weights (1, 1, 1, yaw_weight^2) so
costs and the steering step are in metres. The search box is spanned by the start (the
identity) and the pre-grasp, grown by `search_margin_m`, with yaw from 0 to the goal's yaw
plus 0.3 rad either side. A state is valid when the hand at the pre-shape q_hand, posed
there, touches nothing in the scene (target leaves, primitive, obstacles, support plane).

Edge checks bound how far any point of the hand moves, not the metric: a yaw of dpsi moves a
point at radius rho from the origin by rho dpsi (the fingertips are about 0.22 m out), while
the metric charges it only yaw_weight dpsi (5 cm per radian). So an edge is checked at states
no more than `edge_resolution_m` of hand-point travel apart, |dt| + rho_max |dpsi| per piece.
For pure translations (every round object) this is exactly the configured resolution. The
problem gives RRT* the single-edge form (`edge_valid`), checked coarse to fine and stopped at
the first contact: RRT* then tries neighbours cheapest first and checks a rewire only where it
pays, instead of every one of the k neighbours' edges each iteration (measured on the offset
cylinder: about 12 nodes in 150 ms with the batch form, 150 with this one).

The straight approach pre-grasp -> grasp is checked the same way, and the grasp pose itself
must be free with q_hand: the pre-shape is opened so that it is. These deterministic checks
run before the search, so an unreachable grasp costs no budget.

Pure apart from the injected clock: arrays in, frozen dataclasses out; no I/O.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from config.schema import RRTStarSettings, WorkspaceSettings, WristSettings
from config.urdf_read import read_collisions
from perception.types import ObjectModel, Plane
from planning.collision import PALM, CollisionScene
from planning.hand_model import HandModel
from planning.rrt_star import EdgeValid, RRTStarProblem, StateValid, plan

# Yaw search range beyond [0, goal yaw] on either side (rad): room to turn past an obstacle.
YAW_MARGIN_RAD = 0.3
# A cylinder's round side faces the palm when its axis is within this of perpendicular to the
# palm normal (|axis . x| <= sin 30 deg); otherwise its extent is taken from the AABB.
_CYLINDER_SIDE_ON = math.sin(math.radians(30.0))
_HAND_Y = np.array([0.0, 1.0, 0.0])
_HAND_X = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class WristGoal:
    """Where the hand base goes, as poses in the current hand frame (p_current = hand_T_X @
    p_X). `offset_m` is hand_T_grasp's translation; `yaw_rad` its rotation about
    `yaw_axis_hand` (module docstring: the support normal, sign-normalised)."""

    hand_T_grasp: np.ndarray  # (4, 4)
    hand_T_pregrasp: np.ndarray  # (4, 4)
    yaw_rad: float
    offset_m: np.ndarray  # (3,)
    yaw_axis_hand: np.ndarray  # (3,) unit


@dataclass(frozen=True, eq=False)
class WristPlan:
    """A base path: `poses` (k, 4, 4) from the identity through the pre-grasp to the grasp
    (empty when unsolved). `rrt_cost` is the searched part's metric length (identity to
    pre-grasp, inf when unsolved); `time_to_first_solution_s` is on the given clock, from the
    search's start (None when it found none). `reason` says what happened, and when unsolved
    what to change."""

    poses: np.ndarray
    solved: bool
    reason: str
    rrt_cost: float
    time_to_first_solution_s: float | None


# --- geometry ---------------------------------------------------------------------------


def yaw_axis(plane_hand: Plane | None) -> np.ndarray:
    """The unit yaw axis: the support normal flipped to hand y's side, or +y without a plane."""
    if plane_hand is None:
        return _HAND_Y.copy()
    n = np.asarray(plane_hand.normal, dtype=float)
    norm = float(np.linalg.norm(n))
    if not (np.all(np.isfinite(n)) and norm > 0.0):
        raise ValueError(f"the support plane's normal must be finite and non-zero, got {n}")
    n = n / norm
    return -n if n[1] < 0.0 else n


def rotation_about(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(m, 3, 3) rotations by `angles` (m,) about the unit `axis` (Rodrigues)."""
    a = np.atleast_1d(np.asarray(angles, dtype=float))
    k = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    s, c = np.sin(a)[:, None, None], np.cos(a)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def poses_from_states(states: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(m, 4, 4) base poses from wrist states (m, 4) = (x, y, z, yaw about `axis`)."""
    s = np.atleast_2d(np.asarray(states, dtype=float))
    T = np.zeros((len(s), 4, 4))
    T[:, :3, :3] = rotation_about(axis, s[:, 3])
    T[:, :3, 3] = s[:, :3]
    T[:, 3, 3] = 1.0
    return T


def palm_front_x(model: HandModel) -> float:
    """The palm's front surface: the largest x of the palm link's collision boxes at the
    origin pose (the palm link is the base, so no joint moves it)."""
    return _palm_front_x(str(model.urdf_path))


@functools.lru_cache(maxsize=8)
def _palm_front_x(urdf: str) -> float:
    fronts = []
    for shape in read_collisions(urdf):
        if shape.link == PALM and shape.kind == "box":
            R = _rpy(shape.rpy)
            fronts.append(shape.xyz[0] + float(np.abs(R[0]) @ (np.asarray(shape.size) / 2)))
    if not fronts:
        raise ValueError(f"{urdf}: no collision box on the palm link {PALM!r}")
    return float(max(fronts))


def _rpy(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF roll-pitch-yaw as a rotation, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    return (
        rotation_about(np.array([0.0, 0.0, 1.0]), np.array([y]))[0]
        @ rotation_about(_HAND_Y, np.array([p]))[0]
        @ rotation_about(_HAND_X, np.array([r]))[0]
    )


def box_yaw(box_axes: np.ndarray, axis: np.ndarray) -> float:
    """The yaw about `axis` that turns the hand's x onto the box's nearest horizontal face
    normal, in [-pi/4, pi/4]. The box column most aligned with the axis is its vertical one;
    the other two are the horizontal face normals (each with its opposite)."""
    A = np.asarray(box_axes, dtype=float)
    k = np.asarray(axis, dtype=float)
    vertical = int(np.argmax(np.abs(k @ A)))
    u = _HAND_X - (_HAND_X @ k) * k  # the hand's x seen in the horizontal plane
    best = math.inf
    for j in range(3):
        if j == vertical:
            continue
        a = A[:, j] - (A[:, j] @ k) * k
        s, c = float(k @ np.cross(u, a)), float(u @ a)
        if c < 0.0:  # the opposite face: the same plane, half a turn away
            s, c = -s, -c
        angle = math.atan2(s, c)
        if abs(angle) < abs(best):
            best = angle
    return 0.0 if not math.isfinite(best) else best


def near_extent(target: ObjectModel, x_dir: np.ndarray) -> float:
    """How far the object reaches from its centre toward the palm, along the grasp frame's
    x (unit, hand frame): a side-on cylinder's radius, the half-size of the box face whose
    normal is nearest x, a sphere's radius; otherwise the hand-frame AABB's half-width."""
    prim = target.primitive_hand
    A = np.asarray(prim.axes, dtype=float)
    if prim.kind == "sphere":
        return float(prim.dims["radius_m"])  # type: ignore[arg-type]
    if prim.kind == "cylinder" and abs(float(A[:, 2] @ x_dir)) <= _CYLINDER_SIDE_ON:
        return float(prim.dims["radius_m"])  # type: ignore[arg-type]
    if prim.kind == "box":
        j = int(np.argmax(np.abs(x_dir @ A)))
        return float(np.asarray(prim.dims["size_m"], dtype=float)[j]) / 2
    half = np.asarray(target.cluster.aabb_hand.half_extents, dtype=float)
    return float(np.abs(x_dir) @ half)


def _clear_of_the_table(
    model: HandModel, R: np.ndarray, t: np.ndarray, plane: Plane, clearance_m: float
) -> np.ndarray:
    """t moved along the support normal, if need be, so that the hand at (R, t), open or
    with its four fingers curled, keeps `clearance_m` from the plane: an object shorter than
    the nominal grasp height would otherwise pull the hand down into the table (the centre
    wants the nominal y; the pinky is 26 mm above the table there)."""
    n = np.asarray(plane.normal, dtype=float)
    norm = float(np.linalg.norm(n))
    n, d = n / norm, float(plane.offset) / norm
    lowest = np.inf
    curled = model.neutral()
    curled[3:] = model.upper_act[3:]
    for q in (model.neutral(), curled):
        shape = model.hand_shape(q)
        ends = np.vstack([shape.seg_a, shape.seg_b]) @ R.T
        radii = np.concatenate([shape.radii, shape.radii])
        lowest = min(lowest, float((ends @ n - radii).min()))
        for box_T, half in zip(shape.box_T, shape.box_half, strict=True):
            reach = np.abs((R @ box_T[:3, :3]).T @ n) @ half
            lowest = min(lowest, float((R @ box_T[:3, 3]) @ n - reach))
    need = clearance_m - (lowest + float(n @ t) + d)
    return t + need * n if need > 0.0 else t


def grasp_pose(
    target: ObjectModel,
    plane_hand: Plane | None,
    model: HandModel,
    workspace: WorkspaceSettings,
    wrist: WristSettings,
) -> WristGoal:
    """The base pose that puts the target in the grasp region (module docstring). With R the
    yaw rotation and c the object's centre, the grasp frame wants the centre at
    g = (max(x_nominal, palm_front + palm_gap + near extent), y_nominal, z_nominal), so
    c = R g + t and t = c - R g; then t moves up off the support plane if the hand would come
    closer than `table_clearance_m` to it (a short object sits below the nominal y)."""
    c = np.asarray(target.centre_hand, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"target.centre_hand must be a finite 3-vector, got {c}")
    axis = yaw_axis(plane_hand)
    prim = target.primitive_hand
    yaw = box_yaw(prim.axes, axis) if prim.kind == "box" else 0.0
    R = rotation_about(axis, np.array([yaw]))[0]
    nominal = np.asarray(workspace.nominal_grasp_centre_m, dtype=float)
    # The nominal depth is where the thumb can wrap the far side of a palm-sized object;
    # only an object too deep for it (its near face inside the palm gap) sits farther out.
    depth = max(
        float(nominal[0]), palm_front_x(model) + wrist.palm_gap_m + near_extent(target, R[:, 0])
    )
    g = np.array([depth, nominal[1], nominal[2]])
    t = c - R @ g
    if plane_hand is not None:
        t = _clear_of_the_table(model, R, t, plane_hand, wrist.table_clearance_m)
    grasp = np.eye(4)
    grasp[:3, :3] = R
    grasp[:3, 3] = t
    back = np.eye(4)
    back[0, 3] = -wrist.approach_clearance_m
    pregrasp = grasp @ back
    offset = grasp[:3, 3].copy()
    for a in (grasp, pregrasp, offset, axis):
        a.setflags(write=False)
    return WristGoal(grasp, pregrasp, float(yaw), offset, axis)


# --- the search -------------------------------------------------------------------------


def _state_of(T: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(x, y, z, yaw) of a base pose, or ValueError if its rotation is not a yaw about axis."""
    R = T[:3, :3]
    u = _HAND_X - (_HAND_X @ axis) * axis
    v = R @ u
    yaw = math.atan2(float(axis @ np.cross(u, v)), float(u @ v))
    if not np.allclose(rotation_about(axis, np.array([yaw]))[0], R, atol=1e-6):
        raise ValueError("the goal's rotation is not a yaw about this plane's normal")
    return np.array([*T[:3, 3], yaw])


def _hand_reach(model: HandModel, q_hand: np.ndarray) -> float:
    """The largest distance of any collision geometry of the hand at q_hand from the base
    origin: an upper bound on any hand point's distance from the yaw axis."""
    shape = model.hand_shape(q_hand)
    caps = np.maximum(np.linalg.norm(shape.seg_a, axis=1), np.linalg.norm(shape.seg_b, axis=1))
    reach = float(np.max(caps + shape.radii, initial=0.0))
    boxes = np.linalg.norm(shape.box_T[:, :3, 3], axis=1) + np.linalg.norm(shape.box_half, axis=1)
    return max(reach, float(np.max(boxes, initial=0.0)))


def wrist_state_valid(
    collision: CollisionScene, q_hand: np.ndarray, axis: np.ndarray
) -> StateValid:
    """(m, 4) wrist states -> (m,) True where the hand at q_hand, based there, touches
    nothing in the scene."""
    q = np.array(q_hand, dtype=float)

    def valid(states: np.ndarray) -> np.ndarray:
        T = poses_from_states(states, axis)
        return np.array(
            [not collision.hand_collides(q, distance=False, base_T=t).collides for t in T],
            dtype=bool,
        )

    return valid


def _bisection_order(pieces: int) -> np.ndarray:
    """Interior sample indices 1..pieces-1 of an edge, coarse to fine (midpoint first, then
    the quarter points, ...), then the two ends: a blocked edge is usually refuted within the
    first few checks instead of after a walk from one end."""
    order: list[int] = []
    seen = {0, pieces}
    level = 2
    while len(order) < pieces - 1:
        for k in range(1, level, 2):
            i = round(k * pieces / level)
            if i not in seen:
                seen.add(i)
                order.append(i)
        level *= 2
    return np.array([*order, 0, pieces], dtype=np.intp)


def wrist_edge_valid(
    collision: CollisionScene,
    q_hand: np.ndarray,
    axis: np.ndarray,
    resolution_m: float,
    reach_m: float,
) -> EdgeValid:
    """A straight-edge check in wrist space: True when every state on the segment, sampled
    at most `resolution_m` of hand-point travel apart (|dt| + reach |dyaw|, module
    docstring), is free. It stops at the first contact, so RRT*'s lazy single-edge form
    (cheapest neighbour first, rewires only where they pay) checks far fewer states than a
    batch of all k neighbours would."""
    q = np.array(q_hand, dtype=float)

    def edge_valid(a: np.ndarray, b: np.ndarray) -> bool:
        a = np.asarray(a, dtype=float)
        d = np.asarray(b, dtype=float) - a
        travel = float(np.linalg.norm(d[:3])) + reach_m * abs(float(d[3]))
        pieces = max(1, math.ceil(travel / resolution_m))
        t = _bisection_order(pieces)[:, None] / pieces
        for T in poses_from_states(a + t * d, axis):
            if collision.hand_collides(q, distance=False, base_T=T).collides:
                return False
        return True

    return edge_valid


def wrist_problem(
    collision: CollisionScene,
    q_hand: np.ndarray,
    goal: WristGoal,
    plane_hand: Plane | None,
    wrist: WristSettings,
) -> RRTStarProblem:
    """The RRT* query `plan_wrist_path` solves: identity -> pre-grasp in (x, y, z, yaw), for
    handing the identical problem to another planner (e.g. OMPL in a benchmark)."""
    q = _checked_q(collision, q_hand)
    axis = yaw_axis(plane_hand)
    target = _state_of(np.asarray(goal.hand_T_pregrasp, dtype=float), axis)
    start = np.zeros(4)
    margin = np.array([wrist.search_margin_m] * 3 + [YAW_MARGIN_RAD])
    reach = _hand_reach(collision.model, q)
    return RRTStarProblem(
        start=start,
        lower=np.minimum(start, target) - margin,
        upper=np.maximum(start, target) + margin,
        state_valid=wrist_state_valid(collision, q, axis),
        goal=target,
        edge_valid=wrist_edge_valid(collision, q, axis, wrist.edge_resolution_m, reach),
        metric_weights=np.array([1.0, 1.0, 1.0, wrist.yaw_weight_m_per_rad**2]),
    )


def _checked_q(collision: CollisionScene, q_hand: np.ndarray) -> np.ndarray:
    q = np.array(q_hand, dtype=float)
    if q.shape != collision.model.lower_act.shape or not np.all(np.isfinite(q)):
        raise ValueError(f"q_hand must be {collision.model.lower_act.size} finite joint angles")
    return q


def _contacts(collision: CollisionScene, q: np.ndarray, T: np.ndarray | None) -> str:
    """The (link, part) pairs in contact, as text for a reason ("" when free)."""
    pairs = collision.hand_collides(q, distance=False, base_T=T).pairs
    return ", ".join(f"{link}/{part}" for link, part in pairs)


def _first_contact_on_approach(
    collision: CollisionScene, q: np.ndarray, goal: WristGoal, resolution_m: float
) -> tuple[float, str] | None:
    """The first blocked point of the straight push pre-grasp -> grasp (distance from the
    pre-grasp, contacts), sampled every <= resolution_m, or None when it is free."""
    a = np.asarray(goal.hand_T_pregrasp, dtype=float)
    b = np.asarray(goal.hand_T_grasp, dtype=float)
    length = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    pieces = max(1, math.ceil(length / resolution_m))
    for i in range(pieces + 1):
        T = a.copy()
        T[:3, 3] = a[:3, 3] + (i / pieces) * (b[:3, 3] - a[:3, 3])
        hit = _contacts(collision, q, T)
        if hit:
            return i / pieces * length, hit
    return None


def _unsolved(reason: str) -> WristPlan:
    poses = np.empty((0, 4, 4))
    poses.setflags(write=False)
    return WristPlan(poses, False, reason, math.inf, None)


def _blocked_goal(
    collision: CollisionScene, q: np.ndarray, goal: WristGoal, wrist: WristSettings
) -> str | None:
    """Why the grasp end of the plan cannot work, checked before any search, or None."""
    hit = _contacts(collision, q, np.asarray(goal.hand_T_grasp))
    if hit:
        return (
            f"the hand at the grasp pose collides with the pre-shape ({hit}): open the "
            "pre-shape further, or pick another grasp"
        )
    hit = _contacts(collision, q, np.asarray(goal.hand_T_pregrasp))
    if hit:
        return (
            f"the pre-grasp pose, {wrist.approach_clearance_m} m back from the grasp, collides "
            f"({hit}): something stands behind the approach; shorten approach_clearance_m or "
            "clear the way"
        )
    blocked = _first_contact_on_approach(collision, q, goal, wrist.edge_resolution_m)
    if blocked is not None:
        return (
            f"the straight approach to the grasp is blocked {blocked[0]:.3f} m past the "
            f"pre-grasp ({blocked[1]}): open the pre-shape further, or pick another grasp"
        )
    return None


def plan_wrist_path(
    collision: CollisionScene,
    q_hand: np.ndarray,
    goal: WristGoal,
    plane_hand: Plane | None,
    wrist: WristSettings,
    rrt: RRTStarSettings,
    *,
    budget_s: float,
    seed: int = 0,
    clock: Callable[[], float] = time.perf_counter,
) -> WristPlan:
    """A collision-free base path identity -> pre-grasp (RRT*, `wrist_problem`) -> grasp
    (straight). The steering step is `wrist.step_m` (rrt's step is sized for fingertips) and
    `seed` replaces rrt.seed. The start, the grasp, the pre-grasp and the straight approach
    are checked before the search; any of them blocked, or no path within `budget_s` on
    `clock` (or rrt.max_nodes), is an unsolved plan whose reason names the contacts and what
    to change. Raises ValueError for bad inputs (NaN, wrong shapes, a goal made for another
    plane)."""
    q = _checked_q(collision, q_hand)
    hit = _contacts(collision, q, None)
    if hit:
        return _unsolved(
            f"the hand already collides at its current pose with the pre-shape ({hit}): "
            "move the hand away or open the pre-shape, then plan again"
        )
    blocked = _blocked_goal(collision, q, goal, wrist)
    if blocked is not None:
        return _unsolved(blocked)
    problem = wrist_problem(collision, q, goal, plane_hand, wrist)
    assert problem.edge_valid is not None and problem.goal is not None
    if problem.edge_valid(problem.start, problem.goal):
        # The straight move is free: it is the optimum RRT* would converge to, so the search
        # (anytime, it would spend the whole budget improving) is skipped.
        poses = np.stack([np.eye(4), goal.hand_T_pregrasp, goal.hand_T_grasp])
        poses.setflags(write=False)
        cost = float(problem.distance(problem.start, problem.goal))
        return WristPlan(poses, True, "direct", cost, 0.0)
    settings = dataclasses.replace(rrt, step_m=wrist.step_m, seed=int(seed))
    # Anytime, but a grasp waits on it: improve for `improve_ms` after the first path.
    result = plan(problem, settings, budget_s=budget_s, clock=clock, improve_s=rrt.improve_ms / 1e3)
    if not result.solved or result.path is None:
        return _unsolved(
            f"no collision-free wrist path to the pre-grasp ({result.reason}, "
            f"{result.nodes} nodes in {budget_s:.3f} s): give the search more time or nodes, "
            "or widen search_margin_m"
        )
    path = poses_from_states(result.path, yaw_axis(plane_hand))
    path[0] = np.eye(4)  # the start state is exactly the identity; keep it bit-exact
    path[-1] = np.asarray(goal.hand_T_pregrasp)
    poses = np.concatenate([path, np.asarray(goal.hand_T_grasp)[None]])
    poses.setflags(write=False)
    return WristPlan(
        poses, True, str(result.reason), float(result.cost), result.time_to_first_solution_s
    )
