"""`graspd trial`: one grasp trial in the simulator, judged (docs/evaluation.md)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from service.cli_common import EXIT_CONFIG
from service.eval.approach import APPROACHES


def add_parser(sub: argparse._SubParsersAction, add_config_args, func) -> None:
    p = sub.add_parser(
        "trial",
        help="one simulated grasp trial: perceive, plan, execute, lift, hold, shake, judge",
        description="Build a scene, then run the daemon's supervisor, control loop and grip "
        "control lock-step against the simulator: perceive the object, plan, execute, lift "
        "it eval.lift_m, hold eval.hold_s, shake it; judge by the simulator's truth. Exit 0 "
        "when the trial succeeded, 1 when it failed (the output says why), 2 on bad input.",
    )
    p.add_argument(
        "--object",
        default="cylinder",
        metavar="SPEC",
        help="a catalogue name (cylinder, block, sphere, cube), a URDF path (pybullet_data's "
        "included, e.g. duck_vhacd.urdf or random_urdfs/017/017.urdf) or a mesh (.obj/.stl, "
        "scaled with @S)",
    )
    p.add_argument("--camera", choices=["front", "wrist", "top", "fixed"], default="front")
    p.add_argument("--seed", type=int, default=0, help="seeds the layout, noise and searches")
    p.add_argument(
        "--offset-range",
        type=float,
        default=0.0,
        metavar="METRES",
        help="set the object down at a seeded random offset within this of the nominal grasp "
        "centre, away from the palm (Table 2's protocol: 0.12 with --wrist planned)",
    )
    p.add_argument(
        "--yaw-range",
        type=float,
        default=0.0,
        metavar="DEG",
        help="and at a seeded random yaw within +/- this",
    )
    p.add_argument("--noise", choices=["none", "realsense"], default="none")
    p.add_argument(
        "--wrist",
        choices=["fixed", "planned"],
        default="fixed",
        help="fixed: the fingers only, from where the hand is; planned: the wrist moves too",
    )
    p.add_argument(
        "--approach",
        choices=APPROACHES,
        default="side",
        help="side: the handshake pose in front of the object; above: the hand held palm down "
        "over it (refused where a camera on the hand would meet the table)",
    )
    p.add_argument("--clutter", type=int, default=0, metavar="K", help="K objects around it")
    p.add_argument("--mass", type=float, default=None, metavar="KG", help="the target's mass")
    p.add_argument(
        "--force", default=None, help="grip level (light, medium, firm) or newtons per finger"
    )
    p.add_argument("--no-shake", action="store_true", help="skip the shake tier")
    p.add_argument("--renderer", choices=["egl", "tiny"], default=None)
    p.add_argument("--json", action="store_true", help="print the whole result as JSON")
    add_config_args(p)
    p.set_defaults(func=func)


def _force(text: str | None) -> str | float | None:
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        return text


def spec_of(args: argparse.Namespace):
    from service.eval.trial import TrialSpec

    return TrialSpec(
        object=args.object,
        camera=args.camera,
        seed=args.seed,
        offset_range_m=args.offset_range,
        yaw_range_deg=args.yaw_range,
        noise=args.noise,
        wrist=args.wrist,
        clutter=args.clutter,
        mass_kg=args.mass,
        force=_force(args.force),
        shake=not args.no_shake,
        approach=args.approach,
    )


def _fmt(value, unit: str = "", digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def run(args: argparse.Namespace, settings) -> int:
    from service.eval.trial import run_trial

    try:
        spec = spec_of(args)
        result, _ = run_trial(settings, spec, renderer=args.renderer)
    except ValueError as exc:
        print(f"graspd trial: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    d = result.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0 if result.success else 1
    verdict = "SUCCESS" if result.success else f"FAILURE: {result.failure}"
    print(
        f"{spec.object} / {spec.camera} / noise {spec.noise} / wrist {spec.wrist} / approach "
        f"{spec.approach}: {verdict}"
    )
    print(f"  {result.detail}")
    print(
        f"  grade {result.grade}; offset {_fmt(result.offset_m[0] * 1e3, ' mm', 1)}, "
        f"{_fmt(result.offset_m[1] * 1e3, ' mm', 1)}"
    )
    seg = result.segmentation or {}
    print(
        f"  segmentation precision {_fmt(seg.get('precision'), '', 4)} recall "
        f"{_fmt(seg.get('recall'), '', 4)} IoU {_fmt(seg.get('iou'), '', 4)}; centre error "
        f"{_fmt(result.centre_error_mm, ' mm')}; eta_empty {_fmt(result.eta_empty, '', 3)}"
    )
    print(
        f"  contact centring {_fmt(result.contact_centring_mm, ' mm', 1)} at first touch, "
        f"{_fmt(result.contact_centring_settled_mm, ' mm', 1)} settled; slip "
        f"{_fmt(result.slip_mm, ' mm', 1)}; shake slip {_fmt(result.shake_slip_mm, ' mm', 1)}"
    )
    t = result.timings_ms
    print(
        f"  perception {_fmt(t.get('perception'), ' ms', 1)}, planning "
        f"{_fmt(t.get('planning'), ' ms', 1)}, IK per finger {_fmt(t.get('ik_per_finger'), ' ms')}"
        f", first frame -> first command {_fmt(t.get('first_frame_to_first_command'), ' ms', 1)}"
    )
    print(f"  plan: {result.plan}")
    print(f"  {result.sim_s:.1f} s simulated in {result.wall_s:.1f} s")
    return 0 if result.success else 1
