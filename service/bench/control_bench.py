"""`graspd bench control`: the control loop's timing on this machine.

The loop (`service.control.loop.ControlLoop`) runs on its own thread at the configured rate
against an in-process hand whose state follows its commands (so only the loop's own work and
the machine are measured, no wire), moving between two poses, for `seconds`:

- "idle": nothing else running;
- "loaded": two spawned processes (the two cores) perceiving a simulated frame and planning a
  grasp of it, over and over, as the daemon's perception worker and planning pool would.

Rows are the ticks' lateness after their deadlines (p50, p99, max) and the overruns (ticks
more than a period late). Nothing is printed here.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Sequence

import numpy as np

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS
from drivers.interfaces import Hand
from drivers.types import HandState
from service.control.timing import TimingSummary


class LoopbackHand(Hand):
    """A hand whose joints are where they were last commanded, stamped now."""

    def __init__(self, q0: np.ndarray) -> None:
        self.q = np.array(q0, dtype=float)
        self.commands = 0

    def command(self, positions_rad: np.ndarray) -> None:
        self.q = np.array(positions_rad, dtype=float)
        self.commands += 1

    def state(self) -> HandState:
        return HandState(
            stamp_ns=time.monotonic_ns(),
            positions_rad=self.q.copy(),
            velocities_rad_s=np.zeros(7),
            joint_names=ACTUATED_JOINTS,
            full_positions_rad=self.q.copy(),
            full_velocities_rad_s=np.zeros(7),
            contact_n=np.zeros(5),
        )

    def set_force_limits(self, force_n: Sequence[float]) -> None:
        del force_n


def _load(stop, ready) -> None:
    """Perceive and plan on one simulated frame until told to stop (a spawned process)."""
    from config import load_settings
    from perception.pipeline import perceive
    from planning.planner import GraspPlanner
    from service.perceive_cli import hand_shape_for
    from sim import snapshot
    from sim.scene import SceneRequest, build_scene

    settings = load_settings(env={})
    world, _ = build_scene(settings, SceneRequest(), "tiny")
    with world:
        shot = snapshot.take(world, "front")
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    planner = GraspPlanner(
        settings.for_planning(), point_radius_m=settings.perception.voxel_size_m / 2
    )
    ready.set()
    while not stop.is_set():
        scene = perceive(shot.frame, settings.for_perception(), hand).scene
        planner.plan(scene, planner.model.neutral())


def _measure(settings: GraspdSettings, seconds: float) -> tuple[TimingSummary, int]:
    from planning.hand_model import HandModel
    from service.control.loop import ControlLoop

    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    lo, hi = model.lower_act, model.upper_act
    hand = LoopbackHand(lo + 0.2 * (hi - lo))
    loop = ControlLoop(hand, settings, lo, hi)
    loop.start()
    try:
        t_end = time.monotonic() + seconds
        a, b = lo + 0.2 * (hi - lo), lo + 0.8 * (hi - lo)
        k = 0
        while time.monotonic() < t_end:
            loop.set_target(b if k % 2 == 0 else a)  # keep Ruckig busy, as a grasp would
            k += 1
            time.sleep(0.5)
    finally:
        loop.stop()
    return loop.stats.summary(), hand.commands


def run(
    settings: GraspdSettings, seconds: float
) -> tuple[list[tuple[str, TimingSummary]], list[str]]:
    """(case, summary) rows for idle and loaded, and notes."""
    rows: list[tuple[str, TimingSummary]] = []
    notes: list[str] = []
    idle, commands = _measure(settings, seconds)
    rows.append(("idle", idle))
    notes.append(
        f"{settings.control.rate_hz:.0f} Hz loop, {commands} hand commands in {seconds:.0f} s "
        f"(at {settings.control.hand_command_rate_hz:.0f} Hz); spin {settings.control.spin_us:.0f}"
        f" us; SCHED_FIFO {'on' if settings.control.sched_fifo else 'off'}"
    )
    ctx = multiprocessing.get_context("spawn")
    stop, readies = ctx.Event(), [ctx.Event() for _ in range(2)]
    workers = [ctx.Process(target=_load, args=(stop, r), daemon=True) for r in readies]
    for w in workers:
        w.start()
    try:
        for r in readies:
            r.wait(120.0)
        loaded, _ = _measure(settings, seconds)
        rows.append(("loaded (2 processes perceiving and planning)", loaded))
    finally:
        stop.set()
        for w in workers:
            w.join(10.0)
            if w.is_alive():
                w.kill()
                w.join(5.0)
    return rows, notes


def table(rows: list[tuple[str, TimingSummary]]) -> str:
    head = f"{'case':<46} {'ticks':>7} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'overruns':>9}"
    lines = [head, "-" * len(head)]
    for name, s in rows:
        lines.append(
            f"{name:<46} {s.ticks:>7} {s.p50_us:>8.1f} {s.p99_us:>8.1f} {s.max_us:>9.1f}"
            f" {s.overruns:>9}"
        )
    return "\n".join(lines)
