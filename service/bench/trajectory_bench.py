"""Call times of the Ruckig trajectory stage: offline `plan_segments` (pre-shape, then grasp) and
the control loop's `OnlineTracker.step()`, with and without a new target every tick."""

from __future__ import annotations

import numpy as np

from config import GraspdSettings
from planning.hand_model import HandModel
from planning.trajectory import OnlineTracker, TrackerStatus, plan_segments
from service.bench.stats import Summary, summarize, time_calls


def run(settings: GraspdSettings, n: int, seed: int = 0) -> list[Summary]:
    """One `Summary` per case, `n` timed calls each (after `time_calls`' warm-up). Prints
    nothing."""
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    lo, hi = model.lower_act, model.upper_act
    limits = settings.actuators
    dt = 1.0 / settings.control.rate_hz
    rng = np.random.default_rng(seed)
    # Fresh random configurations per call, so nothing is timed on one lucky problem.
    pool = rng.uniform(lo, hi, size=(3 * (n + 64), lo.size))
    it = iter(range(10**12))

    def fresh() -> np.ndarray:
        return pool[next(it) % len(pool)]

    def plan() -> None:
        plan_segments(fresh(), np.zeros(lo.size), [fresh(), fresh()], limits, lo, hi)

    tracker = OnlineTracker(limits, dt, lo, hi)
    tracker.reset(fresh())
    tracker.set_target(fresh())

    def step() -> None:
        # The steady tick: the loop steps, and only when a motion ends does it get a new target
        # (about once per few hundred ticks, so the retarget barely reaches the p99).
        if tracker.step() == TrackerStatus.FINISHED:
            tracker.set_target(fresh())

    retargeter = OnlineTracker(limits, dt, lo, hi)
    retargeter.reset(fresh())

    def retarget_and_step() -> None:
        # The worst case: a new target every tick, so Ruckig re-plans every tick, after
        # set_target has vetted the whole new trajectory against the joint limits.
        retargeter.set_target(fresh())
        retargeter.step()

    cases = {
        "plan_segments: 2 waypoints (7 DoF)": plan,
        "OnlineTracker.step (tracking)": step,
        "OnlineTracker.set_target+step, every tick": retarget_and_step,
    }
    return [summarize(name, time_calls(fn, n)) for name, fn in cases.items()]
