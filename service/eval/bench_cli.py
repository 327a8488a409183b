"""`graspd bench grasp`: the evaluation matrix, detection precision and recall, the report."""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from fnmatch import fnmatch
from pathlib import Path

from config import GraspdSettings

PARTS = ("table1", "table2", "extended", "clutter", "detection")


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("grasp (the evaluation matrix)")
    g.add_argument(
        "--trials", type=int, default=50, help="grasp: trials per Table 1 cell (default 50)"
    )
    g.add_argument(
        "--noisy-trials",
        type=int,
        default=None,
        help="grasp: trials per Table 1 cell with the noise model (default: --trials)",
    )
    g.add_argument("--table2-trials", type=int, default=20, help="grasp: Table 2 trials (20)")
    g.add_argument(
        "--extended-trials", type=int, default=5, help="grasp: trials per extended object (5)"
    )
    g.add_argument("--clutter-trials", type=int, default=10, help="grasp: per clutter cell (10)")
    g.add_argument(
        "--detection-seeds",
        type=int,
        default=3,
        help="grasp: detection frames per kind, object and camera (3)",
    )
    g.add_argument(
        "--parts",
        default=",".join(PARTS),
        help=f"grasp: which parts, comma-separated (default all: {','.join(PARTS)})",
    )
    g.add_argument(
        "--cells",
        default="",
        help="grasp: only the cells whose names match these shell patterns, comma-separated "
        "(say 'block/front/*,*/clutter*'; the names are in docs/evaluation.md)",
    )
    g.add_argument("--out", type=Path, default=Path("out/eval"), help="grasp: output folder")
    g.add_argument("--workers", type=int, default=None, help="grasp: parallel trials (cores)")
    g.add_argument(
        "--report-only",
        action="store_true",
        help="grasp: run no trial; write the report from the trials DIR/trials.jsonl holds "
        "(an interrupted run's, say)",
    )


def _git() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run(args: argparse.Namespace, settings: GraspdSettings) -> int:
    from service.eval import matrix, report

    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        print(
            f"graspd bench grasp: unknown parts {unknown} (known: {', '.join(PARTS)})",
            file=sys.stderr,
        )
        return 2
    counts = ("trials", "noisy_trials", "table2_trials", "extended_trials", "clutter_trials")
    for name in (*counts, "detection_seeds"):
        value = getattr(args, name)
        if value is not None and value < 1:
            print(f"graspd bench grasp: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    patterns = [g.strip() for g in args.cells.split(",") if g.strip()]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    cells = [
        c
        for c in matrix.cells(
            settings,
            table1_trials=args.trials,
            table2_trials=args.table2_trials,
            noisy_trials=args.noisy_trials,
            extended_trials=args.extended_trials,
            clutter_trials=args.clutter_trials,
        )
        if c.table in parts and (not patterns or any(fnmatch(c.name, g) for g in patterns))
    ]
    if patterns and not cells:
        print(
            f"graspd bench grasp: no cell of {', '.join(parts)} matches {args.cells!r}",
            file=sys.stderr,
        )
        return 2
    if args.report_only:
        done = matrix.load_done(out / "trials.jsonl")
        keys = [matrix.trial_key(c.name, s.seed) for c in cells for s in c.specs()]
        rows = [done[k] for k in keys if k in done]
        if not args.json:
            print(f"report only: {len(rows)} of {len(keys)} trials finished", file=sys.stderr)
    else:
        rows = matrix.run_matrix(
            settings,
            cells,
            out,
            config=None if args.config is None else str(args.config),
            overrides=args.overrides,
            workers=args.workers,
            progress=not args.json,
        )
    detection = None
    det_path = out / "detection.json"
    if "detection" in parts:
        made_with = {"seeds": args.detection_seeds, "settings": matrix.settings_digest(settings)}
        if det_path.is_file():
            detection = json.loads(det_path.read_text())
        if detection is None or detection.get("made_with") != made_with:
            from service.eval.detection import run_detection

            if not args.json:
                print("detection frames ...", file=sys.stderr)
            detection = run_detection(settings, seeds=args.detection_seeds)
            detection["made_with"] = made_with
            det_path.write_text(json.dumps(detection))
    command = "graspd bench grasp " + shlex.join(
        sys.argv[3:] if sys.argv[1:3] == ["bench", "grasp"] else []
    )
    total = sum(c.trials for c in cells)
    header = [
        f"Commit {_git()}, {time.strftime('%Y-%m-%d')}; {len(rows)} of {total} trials finished; "
        f"this run {(time.monotonic() - t0) / 60:.1f} min (trials finished earlier are kept "
        "and not re-run).",
    ]
    path = report.build_report(rows, detection, out, command.strip(), header, settings.eval)
    summary = report.cell_summary(rows)
    if args.json:
        doc = {"bench": "grasp", "report": str(path), "cells": summary}
        if detection is not None:
            doc["detection"] = {k: v for k, v in detection.items() if k != "rows"}
        print(json.dumps(doc, indent=2))
    else:
        width = max((len(c["cell"]) for c in summary), default=10)
        print(f"{'cell':<{width}} {'trials':>6} {'success':>8} {'95 % interval':>16} {'shaken':>6}")
        for c in summary:
            lo, hi = c["wilson95"]
            print(
                f"{c['cell']:<{width}} {c['trials']:>6} {100 * c['rate']:>7.1f}% "
                f"[{100 * lo:5.1f}, {100 * hi:5.1f}] {c['shaken']:>6}"
            )
        if detection is not None:
            print(
                f"detection: precision {detection['precision']}, recall {detection['recall']} "
                f"over {detection['frames']} frames"
            )
        print(f"report: {path}")
    return 0
