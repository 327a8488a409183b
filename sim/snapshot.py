"""One rendered frame of a scene with its ground truth, written as a frame directory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS
from drivers.frame_dir import write_frame_dir
from drivers.types import RGBDFrame
from sim.cameras import RenderedView, render, with_depth_noise
from sim.transforms import invert
from sim.world import HAND_LABEL, SimWorld


@dataclass(frozen=True, eq=False)
class Snapshot:
    frame: RGBDFrame
    mask: np.ndarray
    truth: dict[str, Any]
    hand_positions_rad: dict[str, float]


def truth_of(world: SimWorld, view: RenderedView) -> dict[str, Any]:
    """truth.json: every object's label, pose and bounding-box centre in the hand frame."""
    hand_T_world = invert(world.wrist_pose())
    objects = []
    for obj in world.objects:
        hand_T_obj = hand_T_world @ world.object_pose(obj)
        centre = hand_T_obj @ np.append(obj.local_centre, 1.0)
        objects.append(
            {
                "name": obj.spec.name,
                "label": obj.label,
                "hand_T_obj": hand_T_obj.tolist(),
                "centre_hand": centre[:3].tolist(),
                "visible_pixels": int(np.count_nonzero(view.mask == obj.label)),
                "shape": obj.spec.shape_truth(),
                "mass_kg": obj.spec.mass_kg,
            }
        )
    return {
        "objects": objects,
        "hand": {"label": HAND_LABEL, "side": world.settings.hand.side},
        "world_T_hand": world.wrist_pose().tolist(),
        "world_T_cam": view.world_T_cam.tolist(),
        "camera": view.frame.meta.get("camera"),
        "renderer": world.renderer,
        "table_top_z_world": 0.0,
    }


def take(world: SimWorld, camera: str, noise: bool = False, seed: int = 0) -> Snapshot:
    """Render `camera` now; with `noise`, the configured depth noise model, seeded."""
    view = render(world, camera)
    frame = view.frame
    truth = truth_of(world, view)
    truth["noise"] = "realsense" if noise else "none"
    truth["seed"] = seed
    if noise:
        frame = with_depth_noise(frame, world.settings, np.random.default_rng(seed))
    state = world.hand_state()
    hand = dict(zip(ACTUATED_JOINTS, state.positions_rad.tolist(), strict=True))
    return Snapshot(frame, view.mask, truth, hand)


def write(snapshot: Snapshot, out_dir: Path, settings: GraspdSettings) -> Path:
    return write_frame_dir(
        out_dir,
        snapshot.frame,
        depth_scale=settings.camera.depth_scale_m,
        mask=snapshot.mask,
        truth=snapshot.truth,
        hand_positions_rad=snapshot.hand_positions_rad,
    )
