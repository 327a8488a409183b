"""`graspd perceive DIR`: the perception pipeline on one frame directory."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

from config import GraspdSettings
from service.cli_common import EXIT_CONFIG


def add_parser(sub: argparse._SubParsersAction, add_config_args, func) -> None:
    p = sub.add_parser(
        "perceive",
        help="segment the object in a frame directory and print its scene model",
        description="Run perception (the paper's BVH-AABB module) on a frame directory "
        "(color.png, depth.png, camera.json; hand.json, when present, masks the fingers a "
        "hand-mounted camera sees). Exit 0 when an object is found, 1 when not (the JSON "
        "says why), 2 on unreadable input.",
    )
    p.add_argument("dir", type=Path, help="the frame directory")
    p.add_argument(
        "--seed-pixel",
        type=int,
        nargs=2,
        metavar=("U", "V"),
        help="a pixel on the object to grasp (default: the cluster nearest the "
        "nominal grasp centre)",
    )
    p.add_argument(
        "--save-mask",
        type=Path,
        metavar="FILE",
        help="write the target's pixels as a 16-bit PNG (non-zero = target)",
    )
    p.add_argument("--json", action="store_true", help="print JSON (default: a summary)")
    add_config_args(p)
    p.set_defaults(func=func)


@functools.lru_cache(maxsize=4)
def _cached_model(urdf: Path, side: str):
    from planning.hand_model import HandModel

    return HandModel.from_urdf(urdf, side)


def hand_model(settings: GraspdSettings):
    """The configured hand's model, loaded once per process."""
    return _cached_model(settings.hand.urdf, settings.hand.side)


def finger_pool(settings: GraspdSettings, start_timeout_s: float):
    """The planner's pool of finger workers as configured (`planning.pool_*`), spawned and not
    yet warm: the caller waits with `warm_up()` and closes it."""
    from planning.finger_jobs import warm_worker
    from planning.pool import WorkerPool

    p = settings.planning
    return WorkerPool(
        p.pool_workers,
        warm_worker,
        (settings.hand.urdf, settings.hand.side, settings.workspace.nominal_grasp_centre_m),
        start_timeout_s=start_timeout_s,
        hang_grace_s=p.pool_hang_s,
        respawn_nice=p.pool_respawn_nice,
    )


def recorded_joints(model, positions: dict[str, float] | None) -> np.ndarray:
    """The 7 actuated joints of a frame's recorded hand state (names missing: their open
    limit), clamped to the limits; the open hand when nothing was recorded."""
    if positions is None:
        return model.neutral()
    q = np.array(
        [
            positions.get(n, lo)
            for n, lo in zip(model.actuated_joint_names, model.lower_act, strict=True)
        ]
    )
    return model.clamp(q)


def hand_shape_for(settings: GraspdSettings, positions: dict[str, float] | None):
    """The hand's geometry at the recorded joint state (None when the frame has none)."""
    if positions is None:
        return None
    model = hand_model(settings)
    return model.hand_shape(recorded_joints(model, positions))


def summary(result, frame) -> dict[str, object]:
    scene = result.scene
    out: dict[str, object] = {"found": scene.found}
    if not scene.found:
        out.update(failure=scene.failure.value if scene.failure else None, reason=scene.reason)
    else:
        t = scene.target
        out.update(
            points=len(t.cluster.points_cam),
            pixels=len(result.target_pixels),
            aabb_cam={
                "min": t.cluster.aabb_cam.min.tolist(),
                "max": t.cluster.aabb_cam.max.tolist(),
            },
            aabb_hand={
                "min": t.cluster.aabb_hand.min.tolist(),
                "max": t.cluster.aabb_hand.max.tolist(),
            },
            position_cam=t.centre_cam.tolist(),
            position_hand=t.centre_hand.tolist(),
            axes_cam=t.axes_cam.tolist(),
            shape=t.primitive_hand.as_dict(),
            eta_empty=t.eta_empty,
            hull_volume_m3=t.hull_volume_m3,
        )
    out["obstacles"] = len(scene.obstacles)
    out["support_plane"] = scene.support_plane_cam is not None
    out["timings_ms"] = {k: round(v, 3) for k, v in scene.timings_ms.items()}
    out["renderer"] = frame.meta.get("renderer")
    return out


def run(args: argparse.Namespace, settings: GraspdSettings) -> int:
    from drivers.frame_dir import FrameDirError, read_frame_dir
    from perception.pipeline import perceive

    try:
        record = read_frame_dir(args.dir)
    except FrameDirError as exc:
        print(f"graspd perceive: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    hand = hand_shape_for(settings, record.hand_positions_rad)
    result = perceive(
        record.frame,
        settings.for_perception(),
        hand,
        tuple(args.seed_pixel) if args.seed_pixel else None,
    )
    out = summary(result, record.frame)
    out["hand_mask"] = "hand.json" if hand is not None else "none (no hand.json)"
    if args.save_mask:
        from PIL import Image

        k = record.frame.intrinsics
        mask = result.target_mask(k.width, k.height).astype(np.uint16)
        args.save_mask.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(mask).save(args.save_mask)
        out["mask"] = str(args.save_mask)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for key, value in out.items():
            print(f"{key}: {json.dumps(value)}")
    return 0 if result.scene.found else 1
