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

from typing import TYPE_CHECKING

import numpy as np

from sim.transforms import palm_down

if TYPE_CHECKING:
    from config import GraspdSettings
    from sim.world import SceneObject, SimWorld

APPROACHES = ("side", "above")
# Lowering the hand onto its measured gap converges from above (a straight move down shrinks
# the gap by at most its length); this close is close enough. It took 3-7 lowerings over the
# catalogue and the short meshes; more means the geometry is not what the loop assumes.
_GAP_TOLERANCE_M = 2e-4
_MAX_LOWERINGS = 12
_HORIZON_M = 1.0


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
        gap = world.hand_gap_m(target.body, _HORIZON_M)
        if gap >= _HORIZON_M:
            raise ValueError("approach above: the object is not under the hand")
        if abs(gap - e.above_clearance_m) < _GAP_TOLERANCE_M:
            break
        pose[2, 3] -= gap - e.above_clearance_m
        world.place_hand(pose)
    else:
        raise ValueError(
            f"approach above: the hand did not settle {e.above_clearance_m * 1e3:.0f} mm over "
            f"the object in {_MAX_LOWERINGS} lowerings (last gap {gap * 1e3:.1f} mm)"
        )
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
