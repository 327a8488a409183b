"""The shape-based fallback grasp: when the per-finger search finds no consistent set of
contacts in its budget (or a finger's job died), the hand grasps the fitted primitive instead
(without one, a free-form mesh: its measured points and their mirror image, `shape_problem`).

The primitive (cylinder, box or sphere, which covers the object's unseen back) becomes the
whole object: its surface is sampled densely with its analytic outward normals
(`primitive_surface`), and a `GraspProblem` over those points replaces the perceived one.
Then:

- power grasp (objects wider than `precision_max_extent_m`): every curl finger closes onto the
  primitive (the same closing sweeps as the planner), and the thumb takes the posture whose
  touch is most nearly opposite the fingers' contacts (the largest -n_thumb . mean(n_fingers)),
  not the best eq. 17 score: with no perceived geometry to trust, opposition is what holds;
- precision grasp (small objects): index and middle close onto the primitive, ring and pinky
  stay open, and the thumb's tip is put by DLS IK (`planning.ik.solve_finger`, eq. 16) on the
  primitive's far side, through its centre from the two fingers' contacts.

Pure: arrays in, frozen dataclasses out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from config.schema import IKSettings
from perception.bvh import BVH
from perception.types import Primitive
from planning import ik
from planning.closing import Stop
from planning.completion import mirrored_completion
from planning.finger_jobs import (
    OPEN_BLOCKED,
    THUMB,
    THUMB_CLOSING_JOINT,
    Candidate,
    FingerJob,
    WorkerState,
    run_finger_job,
    thumb_path,
)
from planning.grasp_problem import GraspProblem
from planning.grasp_types import readonly

# Surface samples of the primitive are about this far apart (m).
SURFACE_SPACING_M = 0.004


def primitive_surface(primitive: Primitive, spacing_m: float = SURFACE_SPACING_M):
    """(points (N, 3), outward unit normals (N, 3)) on the primitive's whole surface, about
    `spacing_m` apart, in the primitive's frame of reference (its centre and axes)."""
    R = np.asarray(primitive.axes, dtype=np.float64)
    c = np.asarray(primitive.centre, dtype=np.float64)
    dims = primitive.dims
    if primitive.kind == "cylinder":
        r, h = float(dims["radius_m"]), float(dims["height_m"])  # type: ignore[arg-type]
        n_a = max(8, int(np.ceil(2 * np.pi * r / spacing_m)))
        n_z = max(2, int(np.ceil(h / spacing_m)) + 1)
        a, z = np.meshgrid(
            np.linspace(0, 2 * np.pi, n_a, endpoint=False), np.linspace(-h / 2, h / 2, n_z)
        )
        radial = np.stack([np.cos(a.ravel()), np.sin(a.ravel()), np.zeros(a.size)], axis=1)
        side = r * radial + np.outer(z.ravel(), [0.0, 0.0, 1.0])
        pts, nrm = [side], [radial]
        for sign in (-1.0, 1.0):  # caps: concentric rings
            for rho in np.arange(spacing_m, r, spacing_m):
                k = max(6, int(np.ceil(2 * np.pi * rho / spacing_m)))
                t = np.linspace(0, 2 * np.pi, k, endpoint=False)
                ring = np.stack([rho * np.cos(t), rho * np.sin(t), np.full(k, sign * h / 2)], 1)
                pts.append(ring)
                nrm.append(np.tile([0.0, 0.0, sign], (k, 1)))
        local, normals = np.vstack(pts), np.vstack(nrm)
    elif primitive.kind == "box":
        half = np.asarray(dims["size_m"], dtype=np.float64) / 2
        pts, nrm = [], []
        for axis in range(3):
            u, v = [i for i in range(3) if i != axis]
            gu = np.linspace(-half[u], half[u], max(2, int(np.ceil(2 * half[u] / spacing_m)) + 1))
            gv = np.linspace(-half[v], half[v], max(2, int(np.ceil(2 * half[v] / spacing_m)) + 1))
            uu, vv = np.meshgrid(gu, gv)
            for sign in (-1.0, 1.0):
                face = np.zeros((uu.size, 3))
                face[:, u], face[:, v], face[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
                n = np.zeros(3)
                n[axis] = sign
                pts.append(face)
                nrm.append(np.tile(n, (len(face), 1)))
        local, normals = np.vstack(pts), np.vstack(nrm)
    elif primitive.kind == "sphere":
        r = float(dims["radius_m"])  # type: ignore[arg-type]
        n = max(32, int(np.ceil(4 * np.pi * r * r / spacing_m**2)))
        i = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * i / n)
        theta = np.pi * (1 + 5**0.5) * i
        normals = np.stack(
            [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1
        )
        local = r * normals
    else:
        raise ValueError(f"no surface for a primitive of kind {primitive.kind!r}")
    return local @ R.T + c, normals @ R.T


def completed_problem(problem: GraspProblem) -> GraspProblem:
    """A problem with no primitive (a free-form mesh) with its target completed by mirror
    symmetry (`planning.completion`); the problem itself when no mirror plane can be placed."""
    done = mirrored_completion(
        problem.points, problem.normals, problem.camera_origin, problem.plane, problem.palm_limit_x
    )
    return problem if done is None else _with_target(problem, "completed", *done)


def primitive_problem(problem: GraspProblem) -> GraspProblem:
    """The problem with the target replaced by its primitive's sampled surface."""
    return _with_target(problem, "primitive", *primitive_surface(problem.primitive))


def shape_problem(problem: GraspProblem) -> GraspProblem:
    """What the shape-based fallback plans against: the primitive's surface, or, when no
    primitive fits (a free-form mesh, an object the fingers hide), the measured points and
    their mirror image, which stands for the unseen back."""
    if problem.primitive.kind == "none":
        return completed_problem(problem)
    return primitive_problem(problem)


def _with_target(
    problem: GraspProblem, kind: str, points: np.ndarray, normals: np.ndarray
) -> GraspProblem:
    return dataclasses.replace(
        problem,
        key=f"{problem.key}/{kind}",
        points=readonly(points),
        normals=readonly(normals),
        bvh=BVH.build(points, problem.leaf_size),
    )


@dataclass(frozen=True, eq=False)
class FallbackGrasp:
    """Per finger the chosen candidate (None: the finger stays open), the kind, and why.
    `thumbs`: the thumb's alternatives, most opposed first, `chosen`'s thumb among them
    (a power grasp has every opposed touch; the precision grasp its one IK solution).
    `surface`: the problem the fingers were planned against (the primitive's sampled surface,
    or a mesh's completed points), in which a thumb path still to plan must be planned.
    `open_blocked`: the curl fingers whose links meet something at their open pose."""

    kind: str  # "fallback_power" | "fallback_precision"
    chosen: dict[str, Candidate | None]
    notes: tuple[str, ...]
    thumbs: tuple[Candidate, ...]
    surface: GraspProblem
    open_blocked: frozenset[str] = frozenset()


def object_extent(primitive: Primitive) -> float:
    """The primitive's smallest width across: what a grasp must span."""
    d = primitive.dims
    if primitive.kind == "cylinder":
        return 2 * float(d["radius_m"])  # type: ignore[arg-type]
    if primitive.kind == "box":
        return float(np.min(d["size_m"]))  # type: ignore[arg-type]
    if primitive.kind == "sphere":
        return 2 * float(d["radius_m"])  # type: ignore[arg-type]
    return float("inf")


def fallback_grasp(
    state: WorkerState,
    base_job: FingerJob,
    problem: GraspProblem,
    precision_max_extent_m: float,
    ik_settings: IKSettings,
    ik_budget_ms: float,
    fingertip_radius_m: float,
    opposition_cos: float = -1.0,
) -> FallbackGrasp:
    """The shape-based grasp for `problem` (module docstring). base_job supplies q_start, the
    parameters and the budget; each finger runs the ordinary job against the primitive. A
    power grasp's thumb must be opposed by some finger's contact normal to `opposition_cos`
    (`most_opposed`; -1: any touch will do)."""
    prim = shape_problem(problem)
    precision = object_extent(problem.primitive) <= precision_max_extent_m
    curl = ("index", "middle") if precision else ("index", "middle", "ring", "pinky")
    chosen: dict[str, Candidate | None] = {f: None for f in ("ring", "pinky")}
    notes: list[str] = []
    blocked: set[str] = set()
    for f in curl:
        out = run_finger_job(state, dataclasses.replace(base_job, finger=f, problem=prim))
        chosen[f] = out.candidates[0] if out.candidates else None
        if not out.candidates:
            notes.append(f"{f}: {out.note}")
            if out.note == OPEN_BLOCKED:
                blocked.add(f)
    contacts = [c.stop for c in chosen.values() if c is not None]
    if precision:
        chosen[THUMB] = _precision_thumb(
            state, base_job, prim, contacts, ik_settings, ik_budget_ms, fingertip_radius_m, notes
        )
        thumbs: tuple[Candidate, ...] = () if chosen[THUMB] is None else (chosen[THUMB],)
    else:
        out = run_finger_job(state, dataclasses.replace(base_job, finger=THUMB, problem=prim))
        thumbs = tuple(most_opposed(list(out.candidates), contacts, opposition_cos))
        chosen[THUMB] = thumbs[0] if thumbs else None
        if not out.candidates:
            notes.append(f"thumb: {out.note}")
        elif not thumbs:
            notes.append("thumb: no touch opposes the fingers' contacts")
    kind = "fallback_precision" if precision else "fallback_power"
    return FallbackGrasp(kind, chosen, tuple(notes), thumbs, prim, frozenset(blocked))


def most_opposed(cands: list[Candidate], finger_stops, opposition_cos: float) -> list[Candidate]:
    """The thumb candidates whose contact normal is opposed, to at least `opposition_cos`, by
    some finger's contact normal, most opposed first (all of them, in order, with no finger
    to oppose). A thumb pressing on the top of an object the fingers hold at its side pins it
    to the table, where it feels like a grip, and drops it the moment the hand lifts. The
    best single finger counts, not the fingers' mean normal: the fallback's fingers often
    land on two faces of a box (index on its back, the others on its end), and the thumb
    pinching the back against the front is a grip the mean normal would not show."""
    if not finger_stops:
        return list(cands)
    normals = np.array([s.normal_hand for s in finger_stops], dtype=np.float64)
    scored = [(float(np.max(-normals @ c.stop.normal_hand)), c) for c in cands]
    ranked = sorted((x for x in scored if x[0] >= opposition_cos), key=lambda x: -x[0])
    return [c for _, c in ranked]


def _precision_thumb(
    state: WorkerState,
    job: FingerJob,
    prim: GraspProblem,
    finger_stops,
    ik_settings: IKSettings,
    ik_budget_ms: float,
    tip_r: float,
    notes: list[str],
) -> Candidate | None:
    """The thumb's tip by IK on the primitive's far side from the fingers' contacts."""
    model = state.model
    if not finger_stops:
        notes.append("thumb: no finger contact to oppose")
        return None
    centre = np.asarray(prim.primitive.centre)
    f_mean = np.mean([s.contact_hand for s in finger_stops], axis=0)
    direction = centre - f_mean
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        notes.append("thumb: the fingers' contacts are at the object's centre")
        return None
    direction /= norm
    # The surface point of the primitive farthest along the direction, then the tip's centre
    # one fingertip radius outside it.
    k = int(np.argmax(prim.points @ direction))
    contact, normal = prim.points[k], prim.normals[k]
    result = ik.solve_finger(
        model, THUMB, contact + tip_r * normal, job.q_start, ik_settings, budget_ms=ik_budget_ms
    )
    if not result.reached and result.position_error_m > job.params.touch_tolerance_m:
        notes.append(f"thumb: IK could not reach the far side ({result.reason})")
        return None
    q = np.array(result.q_act)
    q_pre = q.copy()
    q_pre[THUMB_CLOSING_JOINT] = max(
        float(model.lower_act[THUMB_CLOSING_JOINT]),
        q[THUMB_CLOSING_JOINT] - job.params.preshape_backoff_rad,
    )
    world = state.world_for(prim)
    path, why = thumb_path(
        model,
        state.probes[THUMB],
        world,
        job.q_start,
        q_pre,
        job.params.rrt,
        job.budget_s,
        job.seed,
        clear_m=job.params.touch_tolerance_m,
    )
    if path is None:
        notes.append(f"thumb: {why}")
        return None
    tip = np.asarray(model.frame_position(q, model.fingers[THUMB].tip_frame), dtype=np.float64)
    stop = Stop(
        finger=THUMB,
        q_act=readonly(q),
        closing_joint=THUMB_CLOSING_JOINT,
        touched=True,
        blocked_by="target",
        contact_hand=readonly(contact),
        normal_hand=readonly(normal),
        probe_hand=readonly(tip - tip_r * normal),
        approach_hand=readonly(-normal),
        gap_m=float(result.position_error_m),
        link=model.fingers[THUMB].links[-1],
        env_gap_m=float("inf"),
    )
    return Candidate(THUMB, readonly(q), readonly(q_pre), stop, float("nan"), {}, readonly(path))
