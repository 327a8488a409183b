"""Where the person holds the hand before asking for the grasp (`TrialSpec.approach`).

- "side": the handshake pose at the simulator's nominal place, the object set down in front
  of the palm: the paper's protocol, and every cell of the matrix.
- "above": the hand turned palm down (90 deg about the forearm) over the object, its nominal
  grasp centre over the middle of the object's bounding box, lowered until the open hand is
  `eval.above_clearance_m` from the object (the palm over its top, or the open thumb, which
  hangs down, beside it), as a person reaches for an object too short for the grasp from the
  side (`planning.side_reach`). A camera mounted on the hand turns with
  it and must stay `eval.camera_table_clearance_m` above the table; the front camera, 24 cm
  along the palm normal, would be under it, and the trial refuses it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from config import GraspdSettings
    from sim.world import SceneObject, SimWorld

APPROACHES = ("side", "above")
# Lowering the hand onto its measured gap converges from above (a straight move down shrinks
# the gap by at most its length); this close is close enough.
_GAP_TOLERANCE_M = 2e-4
_MAX_LOWERINGS = 12


def palm_down(world_R_hand_side: np.ndarray, side: str) -> np.ndarray:
    """The handshake pose's rotation turned 90 deg about the forearm (world x, the fingers'
    direction) so that the palm faces down: the left hand's palm faces -y in the handshake
    pose, the right's +y."""
    a = math.pi / 2 if side == "left" else -math.pi / 2
    c, s = math.cos(a), math.sin(a)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return rx @ np.asarray(world_R_hand_side, dtype=float)


def hand_object_gap_m(world: SimWorld, body: int, horizon_m: float = 1.0) -> float:
    """The shortest distance between the hand and a body, by the simulator's geometry."""
    import pybullet as pb

    points = pb.getClosestPoints(world.hand, body, horizon_m, physicsClientId=world.client)
    return min((p[8] for p in points), default=horizon_m)


def place_above(
    world: SimWorld, target: SceneObject, settings: GraspdSettings, camera: str
) -> np.ndarray:
    """Hold the hand palm down over `target` (see the module docstring) and return
    world_T_hand. Raises ValueError when the hand or its camera would not keep clear of the
    table there."""
    import pybullet as pb

    from sim.cameras import world_T_camera

    e = settings.eval
    lo, hi = (np.asarray(v) for v in pb.getAABB(target.body, physicsClientId=world.client))
    centre = (lo + hi) / 2
    R = palm_down(world.world_T_hand_nominal[:3, :3], settings.hand.side)
    gc = np.asarray(settings.workspace.nominal_grasp_centre_m, dtype=float)
    pose = np.eye(4)
    pose[:3, :3] = R
    # Start well clear of the object, then lower onto the clearance.
    pose[:3, 3] = np.array([centre[0], centre[1], hi[2] + 0.3]) - R @ gc
    world.place_hand(pose)
    for _ in range(_MAX_LOWERINGS):
        gap = hand_object_gap_m(world, target.body)
        if abs(gap - e.above_clearance_m) < _GAP_TOLERANCE_M:
            break
        pose[2, 3] -= gap - e.above_clearance_m
        world.place_hand(pose)
    table_gap = world.hand_table_gap_m()
    if table_gap < e.guided_table_clearance_m:
        raise ValueError(
            f"approach above: the hand held {e.above_clearance_m * 1e3:.0f} mm over the "
            f"object would be {table_gap * 1e3:.1f} mm from the table (at least "
            f"{e.guided_table_clearance_m * 1e3:.0f} mm)"
        )
    mount = settings.camera.mounts[camera]
    if mount.frame == "hand":
        table_top = pb.getAABB(world.table, physicsClientId=world.client)[1][2]
        height = float(world_T_camera(world, camera)[2, 3] - table_top)
        if height < e.camera_table_clearance_m:
            where = f"{-height * 1e3:.0f} mm under" if height < 0 else f"{height * 1e3:.0f} mm over"
            raise ValueError(
                f"approach above: the {camera} camera turns with the hand and would stand "
                f"{where} the table top with the palm down over the object (it must stay "
                f"{e.camera_table_clearance_m * 1e3:.0f} mm above it); use another camera"
            )
    return pose
