"""The evaluation's pictures (PNG, matplotlib's Agg backend): an example frame per cell with
its segmentation and the planned contacts, success per cell with Wilson intervals, and
latency histograms."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.eval.stats import wilson

_FINGER_COLOURS = {
    "thumb": "#e41a1c",
    "index": "#377eb8",
    "middle": "#4daf4a",
    "ring": "#984ea3",
    "pinky": "#ff7f00",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def project(points_hand: np.ndarray, hand_T_cam: np.ndarray, k) -> np.ndarray:
    """(n, 2) pixel coordinates (u, v) of hand-frame points in a pinhole camera (OpenCV
    convention, the frames' intrinsics); points behind the camera come out as NaN."""
    p = np.atleast_2d(np.asarray(points_hand, dtype=float))
    cam_T_hand = np.linalg.inv(np.asarray(hand_T_cam, dtype=float))
    pc = p @ cam_T_hand[:3, :3].T + cam_T_hand[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k.fx * pc[:, 0] / pc[:, 2] + k.cx
        v = k.fy * pc[:, 1] / pc[:, 2] + k.cy
    out = np.stack([u, v], axis=1)
    out[pc[:, 2] <= 0] = np.nan
    return out


def example_frame(record, row: dict[str, Any], path: Path) -> None:
    """The perceived frame of a trial: colour with the predicted target (green) over the true
    mask's outline (white), and the planned contact of each finger."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.2, 5.6))
    ax.imshow(record.color)
    overlay = np.zeros((*record.predicted.shape, 4))
    overlay[record.predicted] = (0.1, 0.9, 0.2, 0.45)
    ax.imshow(overlay)
    ax.contour(record.truth.astype(float), levels=[0.5], colors="white", linewidths=0.8)
    contacts = row.get("plan", {}).get("contacts_hand", {})
    for finger, point in contacts.items():
        uv = project(np.asarray(point), record.hand_T_cam, record.intrinsics)[0]
        if np.all(np.isfinite(uv)):
            colour = _FINGER_COLOURS.get(finger, "red")
            ax.plot(uv[0], uv[1], "o", ms=8, mfc=colour, mec="black", label=finger)
    seg = row.get("segmentation") or {}
    verdict = "success" if row.get("success") else f"failure: {row.get('failure')}"
    ax.set_title(
        f"{row.get('cell')} seed {row.get('spec', {}).get('seed')}: {verdict}\n"
        f"IoU {seg.get('iou', float('nan')):.4f}; green: segmented, white: true outline, "
        "dots: planned contacts",
        fontsize=9,
    )
    if contacts:
        ax.legend(loc="lower right", fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def success_per_cell(cells: Sequence[tuple[str, int, int]], path: Path, title: str) -> None:
    """Bars of the success rate per (name, successes, trials), with 95 % Wilson intervals."""
    plt = _plt()
    names = [c[0] for c in cells]
    rates = np.array([c[1] / c[2] for c in cells])
    ci = np.array([wilson(c[1], c[2]) for c in cells])
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(cells) + 2), 4.8))
    x = np.arange(len(cells))
    ax.bar(x, 100 * rates, color="#4a90d9")
    ax.errorbar(
        x,
        100 * rates,
        yerr=[100 * (rates - ci[:, 0]), 100 * (ci[:, 1] - rates)],
        fmt="none",
        ecolor="black",
        capsize=3,
    )
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("success (%), 95 % Wilson interval")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def histograms(series: dict[str, Sequence[float]], path: Path, xlabel: str) -> None:
    """One histogram per named series (ms), side by side."""
    plt = _plt()
    series = {k: v for k, v in series.items() if len(v)}
    if not series:
        return
    fig, axes = plt.subplots(1, len(series), figsize=(4.2 * len(series), 3.6), squeeze=False)
    for ax, (name, values) in zip(axes[0], series.items(), strict=True):
        v = np.asarray(values, dtype=float)
        ax.hist(v, bins=30, color="#6a9f58")
        ax.axvline(float(np.median(v)), color="black", ls="--", lw=1, label="median")
        ax.axvline(float(np.percentile(v, 95)), color="red", ls=":", lw=1, label="p95")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(xlabel)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
