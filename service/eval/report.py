"""DIR/report.md from a matrix run's trials (DIR/trials.jsonl) and detection frames
(DIR/detection.json): each table beside the paper's figures, a 95 % Wilson interval on every
rate of ours (the paper's rates are quoted as published: they are not proportions of its
trial counts), the failure reasons counted, and the plots (docs/evaluation.md)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from config import load_settings
from config.schema import EvalSettings
from planning.side_reach import TOO_LOW_FOR_THE_SIDE as TOO_LOW
from service.eval import pictures
from service.eval.stats import rate_text, wilson

# The paper's Table 1 (segmentation accuracy, grasp success rate; %), matched by placement
# name: its text and table disagree on which camera number is which.
PAPER_TABLE1 = {
    ("cylinder", "front"): (92.3, 90.0),
    ("cylinder", "wrist"): (85.7, 80.0),
    ("cylinder", "top"): (88.9, 83.3),
    ("block", "front"): (87.5, 82.0),
    ("block", "wrist"): (91.2, 88.0),
    ("block", "top"): (86.4, 80.0),
}
PAPER_TABLE2 = {
    "trials": "20",
    "segmentation": "90.8 %",
    "planning": "132 ms (worst 315 ms)",
    "ik": "21 ms per finger",
    "success": "90.00 %",
    "pose_error": "+/-0.13 cm",
    "detection_latency": "80 ms",
    "precision": "98.71 %",
    "recall": "99.10 %",
    "fps": "~12.5",
}


def _values(rows: Sequence[dict[str, Any]], *path: str) -> list[float]:
    out = []
    for r in rows:
        v: Any = r
        for key in path:
            v = v.get(key) if isinstance(v, dict) else None
            if v is None:
                break
        if isinstance(v, int | float) and math.isfinite(v):
            out.append(float(v))
    return out


def _med(values: Sequence[float], digits: int = 1, scale: float = 1.0) -> str:
    return f"{np.median(values) * scale:.{digits}f}" if len(values) else "-"


def _p(values: Sequence[float], q: float, digits: int = 1) -> str:
    return f"{np.percentile(values, q):.{digits}f}" if len(values) else "-"


def _rate(rows: Sequence[dict[str, Any]], key: str = "success") -> str:
    n = len(rows)
    return rate_text(sum(1 for r in rows if r.get(key)), n) if n else "-"


def _shake_rate(rows: Sequence[dict[str, Any]]) -> str:
    n = len(rows)
    return rate_text(sum(1 for r in rows if r.get("grade") == "shaken"), n) if n else "-"


def _failures(rows: Sequence[dict[str, Any]]) -> str:
    c = Counter(r.get("failure") for r in rows if not r.get("success"))
    return ", ".join(f"{k} {v}" for k, v in c.most_common()) or "none"


def _planned_on(row: dict[str, Any]) -> str:
    """What the executed plan stood on, for a failed trial's line: the target model's
    primitive and which touching fingers' contacts lay on perceived points. Empty without a
    plan, or for a record written before the trial kept it."""
    plan = row.get("plan") or {}
    if plan.get("model") is None or not plan.get("fingers"):
        return ""
    seen = [f for f in plan["fingers"] if f in plan.get("seen", [])]
    model = "the points alone" if plan["model"] == "none" else f"a {plan['model']}"
    return (
        f" (planned on {model}; contacts on seen points: "
        f"{', '.join(seen) if seen else 'none'} of {', '.join(plan['fingers'])})"
    )


def _by_cell(rows: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    cells: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(r["cell"], []).append(r)
    return cells


def _detection_rate(detection: dict[str, Any], k: str, n: str) -> str:
    return rate_text(detection[k], detection[n]) if detection.get(n) else "- (no frames)"


def build_report(
    rows: Sequence[dict[str, Any]],
    detection: dict[str, Any] | None,
    out_dir: Path,
    command: str,
    header: Sequence[str] = (),
    settings: EvalSettings | None = None,
) -> Path:
    """Write out_dir/report.md and its plots; return the report's path. `settings`: the
    evaluation settings the trials ran with (their figures are quoted)."""
    e = settings or load_settings(env={}).eval
    cells = _by_cell(rows)
    table_of = {r["cell"]: r.get("table", "") for r in rows}
    lines: list[str] = ["# graspd evaluation report", ""]
    lines += [f"Command: `{command}`", ""]
    lines += [*header, ""] if header else []
    peak = (2 * math.pi * e.shake_frequency_hz) ** 2 * e.shake_amplitude_m
    lines += [
        "Success (docs/evaluation.md): the hand closes with confirmed contact of the thumb and "
        "another finger on the target, never touching the table; the wrist then lifts the "
        f"object {e.lift_m * 100:g} cm and holds it {e.hold_s:g} s, the object moving less "
        f"than {e.slip_bound_m * 100:g} cm relative to the hand during the hold, and rising "
        "with the hand. The shake tier (a stricter grade) then moves the wrist "
        f"{e.shake_amplitude_m * 100:g} cm (1 - cos) at {e.shake_frequency_hz:g} Hz along x, y "
        f"and z in turn ({peak:.1f} m/s^2 peak). Intervals are 95 % Wilson score intervals.",
        "",
    ]

    # --- Table 1 -------------------------------------------------------------------------------
    lines += ["## Table 1: segmentation and grasp success per object and camera placement", ""]
    lines += [
        "The paper's figures beside ours. Its SA is the share of object points correctly "
        "segmented; ours are the pixel precision, recall and IoU of the planned frame against "
        "the rendered truth (valid-depth pixels), medians over the cell.",
        "",
        "| object | camera | paper SA % | paper GSR % | noise | trials | IoU | precision | recall"
        " | success | shake tier | failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (obj, cam), (sa, gsr) in PAPER_TABLE1.items():
        for noise in ("none", "realsense"):
            rs = cells.get(f"{obj}/{cam}/{noise}", [])
            if not rs:
                continue
            lines.append(
                f"| {obj} | {cam} | {sa} | {gsr} | {noise} | {len(rs)} | "
                f"{_med(_values(rs, 'segmentation', 'iou'), 4)} | "
                f"{_med(_values(rs, 'segmentation', 'precision'), 4)} | "
                f"{_med(_values(rs, 'segmentation', 'recall'), 4)} | {_rate(rs)} | "
                f"{_shake_rate(rs)} | {_failures(rs)} |"
            )
    lines.append("")

    # --- Table 2 -------------------------------------------------------------------------------
    t2_name = next((n for n in cells if table_of.get(n) == "table2" and "kg" not in n), None)
    heavy_name = next((n for n in cells if table_of.get(n) == "table2" and "kg" in n), None)
    if t2_name is not None:
        rs = cells[t2_name]
        heavy = cells.get(heavy_name or "", [])
        plan = _values(rs, "timings_ms", "planning")
        slowest = _values(rs, "timings_ms", "planning_slowest_attempt")
        e2e = _values(rs, "timings_ms", "first_frame_to_first_command")
        perc = _values(rs, "timings_ms", "perception")
        render = _values(rs, "timings_ms", "render")
        centre = _values(rs, "centre_error_mm")
        lines += [
            "## Table 2: the fixed camera, offsets within 0.12 m, the wrist planned, noise on",
            "",
            f"Cell `{t2_name}`"
            + (f"; the lift protocol's mass in `{heavy_name}`." if heavy_name else "."),
            "",
            "| metric | paper | ours |",
            "|---|---|---|",
            f"| trials | {PAPER_TABLE2['trials']} | {len(rs)} |",
            f"| segmentation (IoU; precision, recall), median | {PAPER_TABLE2['segmentation']} | "
            f"{_med(_values(rs, 'segmentation', 'iou'), 4)}; "
            f"{_med(_values(rs, 'segmentation', 'precision'), 4)}, "
            f"{_med(_values(rs, 'segmentation', 'recall'), 4)} |",
            f"| planning time, median / p95 of the executed plan; slowest attempt (ms) | "
            f"{PAPER_TABLE2['planning']} | {_med(plan)} / {_p(plan, 95)}; "
            f"{max(slowest) if slowest else float('nan'):.1f} |",
            f"| IK per finger, median (ms) | {PAPER_TABLE2['ik']} | "
            f"{_med(_values(rs, 'timings_ms', 'ik_per_finger'), 3)} |",
            f"| grasp success | {PAPER_TABLE2['success']} | {_rate(rs)} |",
            f"| shake tier | - | {_shake_rate(rs)} |",
            f"| lift of {e.heavy_mass_kg:g} kg for {e.hold_s:g} s | recorded, "
            f"not reported | {_rate(heavy) if heavy else '-'} |",
            f"| object centre error, median / p95 (mm) | {PAPER_TABLE2['pose_error']} | "
            f"{_med(centre, 2)} / {_p(centre, 95, 2)} |",
            f"| contact centring, median at first touch / settled (mm) | - | "
            f"{_med(_values(rs, 'contact_centring_mm'))} / "
            f"{_med(_values(rs, 'contact_centring_settled_mm'))} |",
            f"| detection latency (perception per frame), median / p95 (ms) | "
            f"{PAPER_TABLE2['detection_latency']} | {_med(perc)} / {_p(perc, 95)} |",
            f"| first frame to first joint command, median / p95 (ms) | - | {_med(e2e)} / "
            f"{_p(e2e, 95)} |",
        ]
        if detection:
            lines += [
                f"| detection precision | {PAPER_TABLE2['precision']} | "
                f"{_detection_rate(detection, 'correct_detections', 'detections')} |",
                f"| detection recall | {PAPER_TABLE2['recall']} | "
                f"{_detection_rate(detection, 'graspable_detected', 'graspable_frames')} |",
            ]
        fps = 1e3 / np.median(perc) if perc else float("nan")
        fps_r = 1e3 / (np.median(perc) + np.median(render)) if perc and render else float("nan")
        lines += [
            f"| frames per second (perception; with rendering) | {PAPER_TABLE2['fps']} | "
            f"{fps:.1f}; {fps_r:.1f} |",
            f"| failures | - | {_failures(rs)}; heavy: {_failures(heavy) if heavy else '-'} |",
            "",
        ]
    if detection:
        kinds = detection.get("by_kind", {})
        if t2_name is None:
            lines += [
                "## Detection",
                "",
                "| metric | paper | ours |",
                "|---|---|---|",
                f"| precision | {PAPER_TABLE2['precision']} | "
                f"{_detection_rate(detection, 'correct_detections', 'detections')} |",
                f"| recall | {PAPER_TABLE2['recall']} | "
                f"{_detection_rate(detection, 'graspable_detected', 'graspable_frames')} |",
                "",
            ]
        lines += [
            f"Detection frames: {detection['frames']} ({kinds.get('object', 0)} with an object "
            f"in the workspace, {kinds.get('empty', 0)} of the empty table, "
            f"{kinds.get('outside', 0)} with objects only outside the workspace), every "
            "camera placement, noise off and on. A detection is correct at IoU >= "
            f"{e.detection_iou:g} with a real object's mask in the workspace.",
            "",
        ]

    # --- extended and clutter -------------------------------------------------------------------
    for table, title in (("extended", "Extended set (noise on)"), ("clutter", "Clutter")):
        names = [n for n in cells if table_of.get(n) == table]
        if not names:
            continue
        all_rows = [r for n in names for r in cells[n]]
        lines += [
            f"## {title}",
            "",
            f"All: {_rate(all_rows)}; shake tier {_shake_rate(all_rows)}; {len(names)} cells.",
            "",
            "| cell | trials | IoU | centre mm | success | shake tier | failures |",
            "|---|---|---|---|---|---|---|",
        ]
        for n in names:
            rs = cells[n]
            lines.append(
                f"| {n} | {len(rs)} | {_med(_values(rs, 'segmentation', 'iou'), 4)} | "
                f"{_med(_values(rs, 'centre_error_mm'), 2)} | {_rate(rs)} | {_shake_rate(rs)} |"
                f" {_failures(rs)} |"
            )
        lines.append("")

    # --- whatever no table above showed ------------------------------------------------------
    shown = {f"{o}/{c}/{n}" for (o, c) in PAPER_TABLE1 for n in ("none", "realsense")}
    shown |= {n for n in cells if table_of.get(n) in ("table2", "extended", "clutter")}
    others = [n for n in cells if n not in shown]
    if others:
        lines += [
            "## Other cells",
            "",
            "| cell | trials | success | shake tier | failures |",
            "|---|---|---|---|---|",
        ]
        for n in others:
            rs = cells[n]
            lines.append(f"| {n} | {len(rs)} | {_rate(rs)} | {_shake_rate(rs)} | {_failures(rs)} |")
        lines.append("")

    # --- failures, plots ---------------------------------------------------------------------
    reasons = Counter(r.get("failure") for r in rows if not r.get("success"))
    lines += ["## Failure reasons, all trials", ""]
    if reasons:
        lines += ["| reason | trials |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in reasons.most_common()]
    else:
        lines.append("No trial failed.")
    lines.append("")
    too_low = [
        r for r in rows if r.get("failure") == "no_plan" and TOO_LOW in (r.get("detail") or "")
    ]
    if too_low:
        objects = sorted({r["cell"].rsplit("/", 2)[0] for r in too_low})  # OBJECT/camera/noise
        lines += [
            f"Of the {reasons['no_plan']} `no_plan` failures, {len(too_low)} ended on the answer "
            f'"{TOO_LOW}" (at most two fingers reach below the top from where the hand was): '
            f"{', '.join(objects)}.",
            "",
        ]
    knocked = [r for r in rows if r.get("knocked_over")]
    if knocked:
        held = sum(1 for r in knocked if r.get("success"))
        lines += [
            f"The hand knocked the target over (tipped past {e.knocked_over_deg:g} deg) before "
            f"holding it in {len(knocked)} trial(s); {held} of them ended held all the same.",
            "",
        ]
    lost = [r for r in rows if r.get("failure") in ("dropped", "slipped", "not_lifted")]
    if lost:
        told = sum(any(e.startswith("grip_lost") for e in r.get("events", ())) for r in lost)
        lines += [
            f"Of the {len(lost)} trial(s) whose object the lift or the hold left behind "
            f"(dropped, slipped, not lifted), the hand said so itself (its `grip_lost` event: "
            f"the thumb's contact or every other finger's gone) in {told}.",
            "",
        ]
    failed = [r for r in rows if not r.get("success")]
    if failed:
        lines += ["Each failed trial:", ""]
        for r in failed:
            lines.append(
                f"- `{r['key']}`: {r.get('failure')}: {r.get('detail', '')}{_planned_on(r)}"
            )
        lines.append("")

    guided = [r for r in rows if r.get("guided_moves_mm") or r.get("guided_reasks")]
    lines += ["## Trials in which the person moved the hand as told", ""]
    lines.append(
        "A fixed wrist is the person's arm: told `out_of_reach`, the seeded person moves the "
        f"hand by the offset the answer names (at most {e.guided_max_move_m * 100:g} cm, up to "
        f"{e.guided_moves} time(s)) and asks again; an answer given with the fingers on the "
        f"object is first asked again from the open hand (up to {e.guided_reasks} time(s); "
        f"docs/evaluation.md). {len(guided)} of {len(rows)} trials did"
        + (f"; {sum(1 for r in guided if r.get('success'))} of them succeeded." if guided else ".")
    )
    lines.append("")
    for r in guided:
        moves = "; ".join(
            "(" + ", ".join(f"{v:+.0f}" for v in m) + ") mm" for m in r["guided_moves_mm"]
        )
        asked = r.get("guided_reasks") or 0
        did = ([f"asked again open-handed {asked}x"] if asked else []) + (
            [f"moved {moves} (world)"] if moves else []
        )
        verdict = "ok" if r.get("success") else r.get("failure")
        lines.append(f"- `{r['key']}`: {'; '.join(did)}; {verdict}")
    if guided:
        lines.append("")

    summary = [(n, sum(1 for r in rs if r.get("success")), len(rs)) for n, rs in cells.items()]
    if summary:
        pictures.success_per_cell(
            summary, out_dir / "success_per_cell.png", "grasp success per cell"
        )
    latency = {
        "perception (ms)": _values(rows, "timings_ms", "perception"),
        "planning (ms)": _values(rows, "timings_ms", "planning"),
        "first frame -> first command (ms)": _values(
            rows, "timings_ms", "first_frame_to_first_command"
        ),
    }
    pictures.histograms(latency, out_dir / "latency.png", "ms")
    lines += [
        "## Plots",
        "",
        "![success per cell](success_per_cell.png)",
        "",
        "![latency histograms](latency.png)",
        "",
        "Example frames (the first trial of each cell: segmentation in green over the true "
        "outline in white, the planned contacts as dots):",
        "",
    ]
    for n, rs in cells.items():
        pic = next((r.get("example_frame") for r in rs if r.get("example_frame")), None)
        if pic:
            lines.append(f"- {n}: ![{n}]({pic})")
    lines.append("")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def cell_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell: trials, successes, the rate and its interval (for --json)."""
    out = []
    for name, rs in _by_cell(rows).items():
        k, n = sum(1 for r in rs if r.get("success")), len(rs)
        lo, hi = wilson(k, n)
        out.append(
            {
                "cell": name,
                "trials": n,
                "successes": k,
                "rate": k / n,
                "wilson95": [lo, hi],
                "shaken": sum(1 for r in rs if r.get("grade") == "shaken"),
                "guided": sum(1 for r in rs if r.get("guided_moves_mm")),
                "failures": dict(Counter(r.get("failure") for r in rs if not r.get("success"))),
            }
        )
    return out
