"""`graspd plan DIR`: perception and grasp planning on one frame directory."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from config import GraspdSettings
from service.cli_common import EXIT_CONFIG


def add_parser(sub: argparse._SubParsersAction, add_config_args, func) -> None:
    p = sub.add_parser(
        "plan",
        help="perceive the object in a frame directory and plan a grasp of it",
        description="Run perception and the grasp planner on a frame directory (color.png, "
        "depth.png, camera.json; hand.json, when present, is the hand's joint state, else "
        "the hand is taken as open). Points are in the hand frame the frame was taken in. "
        "Exit 0 with a plan, 1 with a typed failure (the JSON says why), 2 on unreadable "
        "input.",
    )
    p.add_argument("dir", type=Path, help="the frame directory")
    p.add_argument(
        "--wrist",
        choices=["fixed", "planned"],
        default="fixed",
        help="fixed (default, a worn prosthesis): plan the fingers from where the hand is; "
        "planned: also plan the wrist's approach",
    )
    p.add_argument(
        "--relaxation",
        type=int,
        choices=[0, 1, 2],
        default=0,
        help="0 as configured, 1 wider tolerances, 2 the shape-based fallback first",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the randomised searches")
    p.add_argument(
        "--seed-pixel", type=int, nargs=2, metavar=("U", "V"), help="a pixel on the object"
    )
    p.add_argument(
        "--pool",
        action="store_true",
        help="plan the fingers in the pool of spawned workers (as the daemon does) instead "
        "of inline; the workers' start-up is not counted in the timings",
    )
    p.add_argument("--json", action="store_true", help="print JSON (default: a summary)")
    add_config_args(p)
    p.set_defaults(func=func)


def _vec(a) -> list[float] | None:
    return None if a is None else [round(float(x), 6) for x in np.asarray(a).ravel()]


def plan_json(result) -> dict[str, object]:
    """The documented JSON view of a GraspPlan or PlanFailure."""
    out: dict[str, object] = {"ok": bool(result.ok)}
    if not result.ok:
        out["failure"] = {"code": result.code, "reason": result.reason, **result.details()}
        out["timings_ms"] = dict(result.timings_ms)
        return out
    out["failure"] = None
    out["mode"] = result.mode
    out["wrist"] = result.wrist
    out["actuated_rad"] = {k: round(v, 6) for k, v in result.actuated_rad.items()}
    out["preshape_rad"] = {k: round(v, 6) for k, v in result.preshape_rad.items()}
    out["hand_T_grasp"] = np.round(np.asarray(result.hand_T_grasp), 6).tolist()
    out["hand_T_pregrasp"] = np.round(np.asarray(result.hand_T_pregrasp), 6).tolist()
    out["wrist_path_poses"] = len(result.wrist_path)
    out["fingers"] = {
        f: {
            "source": fp.source,
            "touching": fp.touching,
            "seen": fp.seen,
            "link": fp.link,
            "contact_hand": _vec(fp.contact_hand),
            "normal_hand": _vec(fp.normal_hand),
            "tip_hand": _vec(fp.tip_hand),
            "gap_m": round(float(fp.gap_m), 6) if np.isfinite(fp.gap_m) else None,
            "score": round(float(fp.score), 6) if np.isfinite(fp.score) else None,
        }
        for f, fp in result.fingers.items()
    }
    out["trajectory_s"] = {
        "preshape": round(result.preshape_trajectory.duration_s, 4),
        "close": round(result.close_trajectory.duration_s, 4),
    }
    out["notes"] = list(result.notes)
    out["timings_ms"] = dict(result.timings_ms)
    return out


def run(args: argparse.Namespace, settings: GraspdSettings) -> int:
    from drivers.frame_dir import FrameDirError, read_frame_dir
    from perception.pipeline import perceive
    from planning.grasp_types import PlanRequest
    from planning.planner import GraspPlanner
    from planning.pool import PoolStartError
    from service.perceive_cli import finger_pool, hand_model, hand_shape_for, recorded_joints

    try:
        record = read_frame_dir(args.dir)
    except FrameDirError as exc:
        print(f"graspd plan: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    model = hand_model(settings)
    q0 = recorded_joints(model, record.hand_positions_rad)
    perception = perceive(
        record.frame,
        settings.for_perception(),
        hand_shape_for(settings, record.hand_positions_rad),
        tuple(args.seed_pixel) if args.seed_pixel else None,
    )
    ps = settings.for_planning()
    with contextlib.ExitStack() as stack:
        pool = None
        if args.pool:
            try:
                pool = stack.enter_context(finger_pool(settings, start_timeout_s=60.0))
                pool.warm_up()
            except PoolStartError as exc:
                print(f"graspd plan: the planning pool did not start: {exc}", file=sys.stderr)
                return 1
        planner = GraspPlanner(
            ps,
            model=model,
            pool=pool,
            leaf_size=settings.perception.bvh_leaf_size,
            point_radius_m=settings.perception.voxel_size_m / 2,
        )
        t0 = time.perf_counter()
        result = planner.plan(
            perception.scene,
            q0,
            PlanRequest(wrist=args.wrist, relaxation=args.relaxation, seed=args.seed),
        )
        wall_ms = (time.perf_counter() - t0) * 1e3
    out = plan_json(result)
    out["perception_ms"] = {k: round(v, 3) for k, v in perception.scene.timings_ms.items()}
    out["plan_wall_ms"] = round(wall_ms, 3)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        _summary(out)
    return 0 if result.ok else 1


def _summary(out: dict) -> None:
    if not out["ok"]:
        f = out["failure"]
        print(f"no plan: {f['code']}: {f['reason']}")
        return
    print(f"plan: {out['mode']} (wrist {out['wrist']}), {out['timings_ms']['total']:.1f} ms")
    for f, d in out["fingers"].items():
        where = (
            "open"
            if d["contact_hand"] is None
            else (
                f"{d['link']} at ({', '.join(f'{v * 1e3:.1f}' for v in d['contact_hand'])}) mm"
                + ("" if d["seen"] else " (unseen side)")
            )
        )
        print(f"  {f:<7} {d['source']:<8} {where}")
    print("  joints: " + " ".join(f"{k}={v:.3f}" for k, v in out["actuated_rad"].items()))
    for note in out["notes"]:
        print(f"  note: {note}")
