"""`graspd`: one entry point, one subcommand per job. `graspd <command> --help` tells more."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.cli_common import EXIT_CONFIG, add_config_args, dispatch, settings_of


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def cmd_config(args: argparse.Namespace) -> int:
    settings = settings_of(args)
    if args.action == "check":
        print(f"ok: {settings.source}")
        if not settings.actuators.measured:
            print("note: actuator limits are assumptions (actuators.measured = false)")
        return 0
    data = _jsonable(settings)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        _print_tree(data)
    return 0


def _print_tree(data: dict[str, Any], prefix: str = "") -> None:
    for k, v in data.items():
        if isinstance(v, dict):
            _print_tree(v, f"{prefix}{k}.")
        else:
            print(f"{prefix}{k} = {json.dumps(v)}")


def cmd_urdf(args: argparse.Namespace) -> int:
    from config.paths import urdf_path
    from config.urdf_build import build_urdf, write_urdfs

    settings = settings_of(args)
    a, h = settings.actuators, settings.hand
    if args.action == "write":
        for path in write_urdfs(
            a.max_velocity_rad_s, a.max_effort_nm, h.fingertip_radius_m, args.out
        ):
            print(path)
        return 0
    stale = [
        side
        for side in ("left", "right")
        if urdf_path(side).read_text()
        != build_urdf(side, a.max_velocity_rad_s, a.max_effort_nm, h.fingertip_radius_m)
    ]
    if stale:
        print(f"stale URDF ({', '.join(stale)}): run `graspd urdf write`", file=sys.stderr)
        return 1
    print("URDFs match the fact sheet and the config")
    return 0


def cmd_model(args: argparse.Namespace) -> int:
    import numpy as np

    from config.o7 import ACTUATED_JOINTS, FINGERS
    from drivers.o7_units import CAN_ORDER, PositionMap
    from planning.hand_model import HandModel

    settings = settings_of(args)
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    q = model.neutral()
    for item in args.q:
        name, sep, value = item.partition("=")
        if not sep or name not in ACTUATED_JOINTS:
            print(
                f"--q {item}: expected NAME=RADIANS with NAME one of {', '.join(ACTUATED_JOINTS)}",
                file=sys.stderr,
            )
            return EXIT_CONFIG
        try:
            q[ACTUATED_JOINTS.index(name)] = float(value)
        except ValueError:
            print(f"--q {item}: {value!r} is not a number", file=sys.stderr)
            return EXIT_CONFIG
    if not np.all(np.isfinite(q)) or not model.within_limits(q):
        bad = [
            n
            for n, v, lo, hi in zip(
                ACTUATED_JOINTS, q, model.lower_act, model.upper_act, strict=True
            )
            if not lo <= v <= hi
        ]
        print(f"joint angles outside their limits: {', '.join(bad)}", file=sys.stderr)
        return EXIT_CONFIG
    tips = model.fingertip_positions(q)
    raw = PositionMap.from_urdf(settings.hand.urdf).to_raw(q)
    out = {
        "side": model.side,
        "urdf": str(model.urdf_path),
        "q_act_rad": model.q_to_names(q),
        "fingertips_m": {f: tips[i].round(6).tolist() for i, f in enumerate(FINGERS)},
        "raw_can": dict(zip(CAN_ORDER, raw, strict=True)),
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{model.side} hand, {model.urdf_path.name}")
        for f in FINGERS:
            x, y, z = out["fingertips_m"][f]
            print(f"  {f + '_tip':<11} x {x:+.4f}  y {y:+.4f}  z {z:+.4f} m")
        print("  raw (CAN order): " + " ".join(f"{n}={v}" for n, v in out["raw_can"].items()))
    return 0


def cmd_trial(args: argparse.Namespace) -> int:
    from service.eval import trial_cli

    return trial_cli.run(args, settings_of(args))


def cmd_bench(args: argparse.Namespace) -> int:
    from service.bench.stats import table

    settings = settings_of(args)
    notes: list[str] = []
    if args.target == "perception":
        return _bench_perception(args, settings)
    if args.target == "grasp":
        from service.eval import bench_cli

        return bench_cli.run(args, settings)
    if args.target == "control":
        from service.bench import control_bench

        latency: list = []
        if args.daemon:
            from service.bench import daemon_bench

            rows_c, latency, notes = daemon_bench.run(
                settings, args.seconds, args.grasps, args.overrides, args.kill_pool_worker
            )
        else:
            rows_c, notes = control_bench.run(settings, args.seconds)
        if args.json:
            out = {
                "bench": "control",
                "daemon": bool(args.daemon),
                "rows": [{"case": n, **s.as_dict()} for n, s in rows_c],
                "latency": [
                    {
                        (k[:-3] + "_ms" if k.endswith("_us") else k): (
                            v / 1e3 if k.endswith("_us") else v
                        )
                        for k, v in r.as_dict().items()
                    }
                    for r in latency
                ],
                "notes": notes,
            }
            print(json.dumps(out, indent=2))
        else:
            print(control_bench.table(rows_c))
            if latency:
                print()
                print(table(latency, "ms"))
            for note in notes:
                print(note)
        return 0
    if args.target == "model":
        from service.bench import model_bench

        rows, unit = model_bench.run(settings, args.n, args.seed), "us"
    elif args.target == "sim":
        from service.bench import sim_bench

        rows, notes = sim_bench.run(settings, args.frames, args.n)
        unit = "ms"
    elif args.target == "bvh":
        from service.bench import bvh_bench

        rows, unit = bvh_bench.run([500, 3000, 20000], seed=args.seed), "ms"
        notes = [f"{name}: {ratio:.2f}x" for name, ratio in bvh_bench.ratios(rows).items()]
    elif args.target == "ik":
        from service.bench import ik_bench

        rows, unit = ik_bench.run(settings, min(args.n, 2000), args.seed), "us"
    elif args.target == "planning":
        from service.bench import planning_bench

        rows, notes = planning_bench.run(settings, args.reps, args.offsets, args.seed)
        unit = "ms"
        try:
            from service.bench import ompl_compare

            more, more_notes = ompl_compare.run(settings, args.ompl_trials, args.seed)
            rows, notes = rows + more, notes + more_notes
        except RuntimeError as exc:  # OMPL is a benchmark-only extra
            notes.append(f"OMPL side-by-side skipped: {exc}")
    elif args.target == "rrt":
        from service.bench import rrt_bench

        rows, unit = rrt_bench.run(args.seed), "ms"
        notes = [f"{name}: {value:.3f}" for name, value in rrt_bench.excess(rows).items()]
    else:
        from service.bench import trajectory_bench

        rows, unit = trajectory_bench.run(settings, min(args.n, 5000), args.seed), "us"
    if args.json:
        out = {"bench": args.target, "rows": [r.as_dict() for r in rows], "notes": notes}
        print(json.dumps(out, indent=2))
    else:
        print(table(rows, unit))
        for note in notes:
            print(note)
    return 0


def _bench_perception(args: argparse.Namespace, settings) -> int:
    from service.bench import perception_bench as pb
    from service.bench.stats import table

    rows, cells = pb.run(settings, args.frames, extended=not args.paper_only)
    total = next(r for r in rows if r.name == "total")
    fps = 1e6 / total.median_us
    if args.json:
        out = {
            "bench": "perception",
            "stages": [r.as_dict() for r in rows],
            "fps_median": fps,
            "cells": [c.as_dict() for c in cells],
        }
        print(json.dumps(out, indent=2))
    else:
        print(table(rows, "ms"))
        print(f"frames per second at the median total: {fps:.1f}")
        print()
        print(pb.cell_table(cells))
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from service import sim_cli

    return sim_cli.run(args, settings_of(args))


def cmd_perceive(args: argparse.Namespace) -> int:
    from service import perceive_cli

    return perceive_cli.run(args, settings_of(args))


def cmd_plan(args: argparse.Namespace) -> int:
    from service import plan_cli

    return plan_cli.run(args, settings_of(args))


def cmd_run(args: argparse.Namespace) -> int:
    from service.daemon import run_cli

    return run_cli.run(args, settings_of(args))


def cmd_demo(args: argparse.Namespace) -> int:
    from service import demo

    return demo.run(settings_of(args), args.out, args.steps)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspd",
        description="graspd: real-time per-finger grasp controller for the LinkerHand O7. "
        "Settings come from the shipped graspd.toml, a site file (--config), GRASPD_* "
        "environment variables and --set overrides, in that order.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "config",
        help="show or check the merged, validated settings",
        description="Show the settings graspd would run with, or check a file. "
        "Errors name the key's dotted path and the reason; exit code 2.",
    )
    p.add_argument("action", choices=["show", "check"])
    p.add_argument("--json", action="store_true", help="print JSON")
    add_config_args(p)
    p.set_defaults(func=cmd_config)

    p = sub.add_parser(
        "urdf",
        help="write or check the project's O7 URDFs",
        description="The O7 URDFs are generated from the fact sheet and the "
        "[actuators] and [hand] settings. `write` regenerates them; `check` "
        "exits 1 when they are stale.",
    )
    p.add_argument("action", choices=["write", "check"])
    p.add_argument("--out", type=Path, help="write into this folder instead of the package")
    add_config_args(p)
    p.set_defaults(func=cmd_urdf)

    p = sub.add_parser(
        "model",
        help="fingertip positions and raw CAN values at a configuration",
        description="Forward kinematics of the configured hand at the given "
        "actuated joint angles (others at their open limit).",
    )
    p.add_argument(
        "--q",
        metavar="NAME=RAD",
        action="append",
        default=[],
        help="an actuated joint angle, e.g. --q index_mcp_pitch=0.8; repeatable",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    add_config_args(p)
    p.set_defaults(func=cmd_model)

    p = sub.add_parser(
        "bench",
        help="benchmarks: tables of median, p95, p99 (and --json)",
        description="Time a part of graspd. Results belong in docs/benchmarks.md "
        "with the exact command.",
    )
    p.add_argument(
        "target",
        choices=[
            "model",
            "sim",
            "perception",
            "bvh",
            "ik",
            "rrt",
            "trajectory",
            "planning",
            "control",
            "grasp",
        ],
        help="model: FK and Jacobian call times; sim: render time per frame (EGL "
        "and tiny, each camera) and lock-step physics step time; perception: the pipeline "
        "on simulated frames, per stage, scored against ground truth; bvh: BVH queries "
        "against scipy's cKDTree; ik: DLS IK per finger; rrt: the project's RRT* (time to "
        "first solution, cost at budgets); trajectory: Ruckig segments and the online tracker; "
        "planning: the grasp planner on the paper's scenes (wrist fixed) and offset scenes "
        "(wrist planned), pool and inline, judged by the simulator's truth; control: the control "
        "loop's period error and overruns, idle and beside perception and planning; grasp: the "
        "evaluation matrix of simulated grasp trials (Table 1, Table 2, extended set, clutter), "
        "detection precision and recall, and DIR/report.md",
    )
    p.add_argument(
        "--n",
        type=int,
        default=20000,
        help="calls per case (model) or physics steps per case (sim); default 20000",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=30,
        help="sim: frames per camera; perception: frames per cell (default 30)",
    )
    p.add_argument(
        "--paper-only", action="store_true", help="perception: only the paper's six cells"
    )
    p.add_argument("--reps", type=int, default=10, help="planning: plans per scene (default 10)")
    p.add_argument("--offsets", type=int, default=10, help="planning: offset scenes (default 10)")
    p.add_argument(
        "--ompl-trials",
        type=int,
        default=20,
        help="planning: seeds per problem in the OMPL side-by-side (default 20)",
    )
    p.add_argument(
        "--seconds", type=float, default=20.0, help="control: seconds per case (default 20)"
    )
    p.add_argument(
        "--daemon",
        action="store_true",
        help="control: measure inside `graspd run --sim` (idle, then grasp cycles) and the "
        "grasp request -> first joint command latency; --set overrides go to the daemon",
    )
    p.add_argument(
        "--grasps", type=int, default=20, help="control --daemon: at least this many grasps"
    )
    p.add_argument(
        "--kill-pool-worker",
        action="store_true",
        help="control --daemon: SIGKILL a planning pool worker before each grasp",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    from service.eval import bench_cli

    bench_cli.add_arguments(p)
    add_config_args(p)
    p.set_defaults(func=cmd_bench)

    from service import sim_cli

    sim_cli.add_parser(sub, add_config_args, cmd_sim)

    from service import perceive_cli

    perceive_cli.add_parser(sub, add_config_args, cmd_perceive)

    from service import plan_cli

    plan_cli.add_parser(sub, add_config_args, cmd_plan)

    from service.daemon import run_cli

    run_cli.add_parser(sub, add_config_args, cmd_run)

    from service.eval import trial_cli

    trial_cli.add_parser(sub, add_config_args, cmd_trial)

    p = sub.add_parser(
        "demo",
        help="what `make demo` runs",
        description="The kinematic model closing the hand (fingertip positions, raw O7 "
        "frames, a picture), then the real-time simulator over zenoh: a camera frame, "
        "perception and a planned grasp, lift and hold of the cylinder, judged by the "
        "simulator's truth.",
    )
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for the picture")
    p.add_argument("--steps", type=int, default=6, help="steps from open to closed")
    add_config_args(p)
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
