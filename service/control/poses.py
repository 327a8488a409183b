"""When a commanded wrist pose counts as reached: shared by the daemon's wrist follower and
the lock-step trials (`service.eval.trial`), so both judge the wrist alike."""

from __future__ import annotations

import numpy as np


def pose_reached(pose: np.ndarray | None, target: np.ndarray, tol_m: float, tol_rad: float) -> bool:
    """Within tol_m in position and tol_rad in rotation angle (None: no pose, not reached)."""
    if pose is None:
        return False
    if np.linalg.norm(pose[:3, 3] - target[:3, 3]) > tol_m:
        return False
    r = pose[:3, :3].T @ target[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
    return angle <= tol_rad
