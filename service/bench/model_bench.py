"""`graspd bench model`: call times of the hand model's forward kinematics and Jacobians."""

from __future__ import annotations

import numpy as np

from config import GraspdSettings
from planning.hand_model import HandModel
from service.bench.stats import Summary, summarize, time_calls


def run(settings: GraspdSettings, n: int, seed: int = 0) -> list[Summary]:
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    rng = np.random.default_rng(seed)
    qs = rng.uniform(model.lower_act, model.upper_act, size=(n + 64, 7))
    it = iter(range(10**12))

    def fresh_q() -> np.ndarray:
        # A new configuration every call, so the FK cache never hides the work.
        return qs[next(it) % len(qs)]

    cases = {
        "fk: one frame (fresh q)": lambda: model.frame_pose(fresh_q(), "index_tip"),
        "fk: 5 fingertips (fresh q)": lambda: model.fingertip_positions(fresh_q()),
        "fk: all 23 frames (fresh q)": lambda: model.frame_poses(fresh_q()),
        "jacobian: fingertip 3x7": lambda: model.fingertip_jacobian(fresh_q(), "thumb"),
        "jacobian: finger 3xdof (index)": lambda: model.finger_jacobian(fresh_q(), "index"),
    }
    return [summarize(name, time_calls(fn, n)) for name, fn in cases.items()]
