"""`graspd sim view`: a picture of the scene for people: an overview of the hand and objects
from beside the table, and what the chosen camera sees (colour, depth, ground-truth labels)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from config.schema import CameraMount
from sim.cameras import render
from sim.world import SimWorld

# The overview looks at the grasp region from the front-left, above the table.
_OVERVIEW = CameraMount("world", (0.45, -0.45, 0.35), (0.12, -0.03, 0.0), (0.0, 0.0, 1.0))


def save_view(world: SimWorld, camera: str, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = world.settings
    overview_settings = replace(
        s.camera,
        width=800,
        height=600,
        mounts={**s.camera.mounts, "overview": _OVERVIEW},
    )
    overview = render(world, "overview", overview_settings)
    view = render(world, camera)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    axes[0, 0].imshow(overview.frame.color)
    axes[0, 0].set_title(
        f"scene: {', '.join(o.spec.name for o in world.objects)}, "
        f"{s.hand.side} O7 ({world.renderer} renderer)",
        fontsize=10,
    )
    axes[0, 1].imshow(view.frame.color)
    axes[0, 1].set_title(f"camera '{camera}': colour", fontsize=10)
    depth = np.where(view.frame.depth_m > 0, view.frame.depth_m, np.nan)
    im = axes[1, 0].imshow(depth, cmap="viridis")
    fig.colorbar(im, ax=axes[1, 0], label="depth (m)", fraction=0.046)
    axes[1, 0].set_title("depth (0 = no reading, blank)", fontsize=10)
    axes[1, 1].imshow(view.mask, cmap="tab10", vmin=0, vmax=9, interpolation="nearest")
    labels = ["1 hand"] + [f"{o.label} {o.spec.name}" for o in world.objects]
    axes[1, 1].set_title("ground-truth labels: " + ", ".join(labels), fontsize=10)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
