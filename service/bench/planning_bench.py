"""`graspd bench planning`: the grasp planner on simulated scenes, timed, and judged by truth.

Scenes (rendered and perceived once each; perception is not timed here):
- "paper": the cylinder and the block from the front, wrist, top and fixed cameras at the
  nominal grasp centre, planned with the wrist fixed;
- "offset": the cylinder and the block seen by the fixed camera, moved by seeded random
  lateral and depth offsets (up to 0.12 m from the nominal centre, away from the palm),
  planned with the wrist planned (Table 2's protocol).

Each scene is planned `reps` times with the pool of spawned workers the daemon uses (warmed
up first) and once more inline. Rows: whole-plan wall time per mode, the stages (fingers,
selection, wrist), each finger's job, and DLS IK per finger (the planned fingertip positions
solved back from the pre-shape). Success: a plan whose touching contacts on seen geometry lie
within 3 mm of the true surface and whose hand nowhere enters the object by more than 1 mm.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from config import GraspdSettings
from service.bench.stats import Summary, summarize

PAPER_OBJECTS = ("cylinder", "block")
CAMERAS = ("front", "wrist", "top", "fixed")
SEEN_TOL_M = 0.003
PENETRATION_TOL_M = 0.001


@dataclass(frozen=True)
class Scene:
    name: str
    scene: object
    truth: dict
    wrist: str


def build_scenes(settings: GraspdSettings, offsets: int, seed: int) -> list[Scene]:
    from perception.pipeline import perceive
    from service.perceive_cli import hand_shape_for
    from sim import snapshot
    from sim.scene import SceneRequest, build_scene

    def shoot(obj: str, camera: str, offset=(0.0, 0.0, 0.0)):
        world, _ = build_scene(settings, SceneRequest(objects=(obj,), offset_m=offset), None)
        with world:
            shot = snapshot.take(world, camera)
        hand = hand_shape_for(settings, shot.hand_positions_rad)
        return perceive(shot.frame, settings.for_perception(), hand).scene, shot.truth

    out = []
    for obj in PAPER_OBJECTS:
        for camera in CAMERAS:
            scene, truth = shoot(obj, camera)
            out.append(Scene(f"{obj}/{camera}", scene, truth, "fixed"))
    rng = np.random.default_rng(seed)
    for i in range(offsets):
        obj = PAPER_OBJECTS[i % len(PAPER_OBJECTS)]
        # World x runs along the fingers, world -y away from the palm (the handshake pose).
        r, a = 0.12 * np.sqrt(rng.uniform()), rng.uniform(-np.pi, 0.0)
        offset = (float(r * np.cos(a)), float(r * np.sin(a)), 0.0)
        scene, truth = shoot(obj, "fixed", offset)
        out.append(
            Scene(f"{obj}/fixed+({offset[0]:+.3f},{offset[1]:+.3f})", scene, truth, "planned")
        )
    return out


def judge(plan, truth: dict, model) -> str:
    """ "ok", or why the plan misses the truth (or its failure code)."""
    from service.eval.truth import hand_penetration, object_sdf

    if not plan.ok:
        return plan.code
    obj = truth["objects"][0]
    for fp in plan.fingers.values():
        if fp.touching and fp.seen and abs(float(object_sdf(fp.contact_hand, obj)[0])) > SEEN_TOL_M:
            return f"{fp.finger} contact off the surface"
    for q in (plan.q_grasp, plan.q_preshape):
        if hand_penetration(model, q, plan.hand_T_grasp, obj) < -PENETRATION_TOL_M:
            return "hand inside the object"
    return "ok"


def run(
    settings: GraspdSettings, reps: int, offsets: int, seed: int
) -> tuple[list[Summary], list[str]]:
    from planning import ik
    from planning.grasp_types import PlanRequest
    from planning.planner import GraspPlanner
    from service.perceive_cli import finger_pool

    scenes = build_scenes(settings, offsets, seed)
    ps = settings.for_planning()
    kw = dict(
        leaf_size=settings.perception.bvh_leaf_size,
        point_radius_m=settings.perception.voxel_size_m / 2,
    )
    samples: dict[str, list[float]] = {}
    verdicts: Counter[str] = Counter()
    modes: Counter[str] = Counter()

    def add(name: str, ms: float) -> None:
        samples.setdefault(name, []).append(ms / 1e3)

    with finger_pool(settings, start_timeout_s=120.0) as pool:
        pool.warm_up()
        pooled = GraspPlanner(ps, pool=pool, **kw)
        inline = GraspPlanner(ps, model=pooled.model, **kw)
        model = pooled.model
        ik.prepare(model)
        for sc in scenes:
            request = PlanRequest(wrist=sc.wrist)  # type: ignore[arg-type]
            for rep in range(reps + 1):
                planner = inline if rep == reps else pooled
                where = "inline" if planner is inline else "pool"
                t0 = time.perf_counter()
                plan = planner.plan(sc.scene, model.neutral(), request)
                add(f"plan, wrist {sc.wrist} ({where})", (time.perf_counter() - t0) * 1e3)
                if where == "inline":
                    continue
                verdicts[f"{sc.wrist}: {judge(plan, sc.truth, model)}"] += 1
                if not plan.ok:
                    continue
                modes[f"{sc.wrist}: {plan.mode}"] += 1
                for stage in ("fingers", "selection", "wrist", "fallback"):
                    if stage in plan.timings_ms:
                        add(f"  stage {stage} ({sc.wrist})", plan.timings_ms[stage])
                for f in ("thumb", "index"):
                    if f"finger_{f}" in plan.timings_ms:
                        add(f"  job {f} (in its worker)", plan.timings_ms[f"finger_{f}"])
                _time_ik(model, plan, ps, add)
    rows = [summarize(name, s) for name, s in samples.items()]
    notes = [f"{k}: {v}" for k, v in sorted(verdicts.items())]
    notes += [f"mode {k}: {v}" for k, v in sorted(modes.items())]
    notes.append(f"{len(scenes)} scenes x {reps} pooled plans (+1 inline each), seed {seed}")
    return rows, notes


def ik_solve_ms(model, plan, ps) -> dict[str, float]:
    """Per touching finger, the time (ms) of DLS IK re-solved from the pre-shape to the
    plan's fingertip (eq. 16): the paper's "IK solve time per finger" (the planner's own IK
    runs inside its finger jobs, untimed on its own)."""
    from planning import ik

    out = {}
    for f, fp in plan.fingers.items():
        if not fp.touching:
            continue
        tip = np.asarray(model.frame_position(plan.q_grasp, model.fingers[f].tip_frame))
        t0 = time.perf_counter()
        ik.solve_finger(model, f, tip, plan.q_preshape, ps.params.ik, budget_ms=ps.budgets.ik_ms)
        out[f] = (time.perf_counter() - t0) * 1e3
    return out


def _time_ik(model, plan, ps, add) -> None:
    for f, ms in ik_solve_ms(model, plan, ps).items():
        kind = "thumb" if f == "thumb" else "curl finger"
        add(f"IK per finger ({kind})", ms)
