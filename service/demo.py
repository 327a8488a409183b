"""`make demo` until the daemon exists: the configured O7 closes from open to a power grasp in
its kinematic model; each step prints the fingertip positions and the raw position values the
O7 would receive, and a picture of the hand (side and front views) is saved."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from config import GraspdSettings
from config.o7 import FINGERS
from drivers.o7_units import CAN_ORDER, PositionMap
from planning.hand_model import HandModel

# Fraction of each actuated joint's range at the end of the demo's closing motion (a power
# grasp: thumb rotated into opposition, fingers curled). Demo choreography, not a tunable.
_CLOSED_FRACTION = np.array([0.85, 0.35, 0.9, 0.8, 0.8, 0.8, 0.8])


def _skeleton(model: HandModel, q: np.ndarray) -> dict[str, np.ndarray]:
    """Polyline of joint origins from the palm to the tip, per finger."""
    poses = model.frame_poses(q)
    lines = {}
    for f in FINGERS:
        chain = model.fingers[f]
        pts = [poses[link][:3, 3] for link in chain.links] + [poses[chain.tip_frame][:3, 3]]
        lines[f] = np.array(pts)
    return lines


def _picture(model: HandModel, settings: GraspdSettings, qs: list[np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 6))
    views = [
        (0, 2, "side view (x out of the palm, z along the fingers)"),
        (1, 2, "palm view (y across the palm, z along the fingers)"),
    ]
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, len(qs)))
    ws = settings.workspace
    centre = np.asarray(ws.nominal_grasp_centre_m)
    for ax, (i, j, title) in zip(axes, views, strict=True):
        for q, colour in zip(qs, colours, strict=True):
            for line in _skeleton(model, q).values():
                ax.plot(line[:, i], line[:, j], "-o", color=colour, ms=2.5, lw=1.6)
        lo, hi = np.asarray(ws.crop_min_m), np.asarray(ws.crop_max_m)
        ax.add_patch(
            plt.Rectangle(
                (lo[i], lo[j]),
                hi[i] - lo[i],
                hi[j] - lo[j],
                fill=False,
                ls="--",
                color="0.6",
                label="workspace crop",
            )
        )
        ax.plot(centre[i], centre[j], "r+", ms=14, mew=2, label="nominal grasp centre")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(
        f"LinkerHand O7 ({model.side}) closing from open (purple) to a power grasp "
        "(yellow), hand frame",
        fontsize=11,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(settings: GraspdSettings, out_dir: Path, steps: int) -> int:
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    raw_map = PositionMap.from_urdf(settings.hand.urdf)
    closed = model.lower_act + _CLOSED_FRACTION * (model.upper_act - model.lower_act)
    qs = [model.neutral() + s * (closed - model.neutral()) for s in np.linspace(0, 1, steps)]

    print(
        f"graspd demo: {model.side} O7 from {model.urdf_path.name}, "
        f"{len(model.joint_names)} joints ({len(model.actuated_joint_names)} actuated)"
    )
    print(
        f"{'step':>4}  "
        + "  ".join(f"{f + ' tip (mm)':>20}" for f in FINGERS)
        + "  raw position frame (CAN order)"
    )
    for k, q in enumerate(qs):
        tips = model.fingertip_positions(q) * 1000.0
        cells = "  ".join(f"{t[0]:6.1f} {t[1]:6.1f} {t[2]:6.1f}" for t in tips)
        print(f"{k:>4}  {cells}  {list(raw_map.to_raw(q))}")
    print(f"raw order: {', '.join(CAN_ORDER)} (255 = open, 0 = closed)")
    picture = out_dir / "hand_closing.png"
    _picture(model, settings, qs, picture)
    print(f"picture: {picture}")
    return 0
