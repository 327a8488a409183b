"""`graspd bench ik`: solve times of the per-finger DLS IK (eq. 16; design budget 1 ms a finger).

Targets are reachable: each is the fingertip of a random configuration, and each solve starts
from another random configuration, so the DLS has a real distance to cover. One row per finger
solves the position; one more solves the thumb's full pose (position and orientation, the
configured w_theta).
"""

from __future__ import annotations

import numpy as np

from config import GraspdSettings
from config.o7 import FINGERS
from planning.hand_model import HandModel
from planning.ik import solve_finger
from service.bench.stats import Summary, summarize, time_calls


def run(settings: GraspdSettings, n: int, seed: int = 0) -> list[Summary]:
    """Per-finger solve_finger times over n random reachable targets each (after a warm-up
    that also builds the solver's per-finger tables)."""
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    ik = settings.planning.ik
    w_theta = settings.planning.scoring.w_theta
    rng = np.random.default_rng(seed)
    m = n + 64  # time_calls warms up on 50 cases first; wrap around rather than run out

    def cases(finger: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        frame = model.fingers[finger].tip_frame
        out = []
        for _ in range(m):
            pose = model.frame_pose(rng.uniform(model.lower_act, model.upper_act), frame)
            start = rng.uniform(model.lower_act, model.upper_act)
            out.append((pose[:3, 3].copy(), pose[:3, :3].copy(), start))
        return out

    rows = []
    for finger in FINGERS:
        data = cases(finger)
        it = iter(range(10**12))

        def position(finger: str = finger, data: list = data, it=it) -> object:
            t, _, q0 = data[next(it) % len(data)]
            return solve_finger(model, finger, t, q0, ik)

        rows.append(summarize(f"ik: {finger} position", time_calls(position, n)))

    data = cases("thumb")
    it = iter(range(10**12))

    def pose() -> object:
        t, R, q0 = data[next(it) % len(data)]
        return solve_finger(model, "thumb", t, q0, ik, target_rotation=R, w_theta=w_theta)

    rows.append(summarize("ik: thumb pose (w_theta)", time_calls(pose, n)))
    return rows
