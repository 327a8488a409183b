"""`graspd bench sim`: render time per frame (EGL and tiny renderer, each camera) and lock-step
physics step time (hand idle, and hand closing on an object)."""

from __future__ import annotations

from config import GraspdSettings
from service.bench.stats import Summary, summarize, time_calls
from sim.cameras import render
from sim.scene import SceneRequest, build_scene

CAMERAS = ("front", "wrist", "top", "fixed")


def run(settings: GraspdSettings, frames: int, steps: int) -> tuple[list[Summary], list[str]]:
    rows: list[Summary] = []
    notes: list[str] = []
    for renderer in ("egl", "tiny"):
        world, _ = build_scene(settings, SceneRequest(), renderer)
        with world:
            if world.renderer != renderer:
                notes.append(f"{renderer} renderer unavailable here: not measured")
                continue
            for camera in CAMERAS:
                samples = time_calls(lambda w=world, c=camera: render(w, c), frames, warmup=2)
                rows.append(
                    summarize(
                        f"render {renderer} {camera} "
                        f"{settings.camera.width}x{settings.camera.height}",
                        samples,
                    )
                )
    world, _ = build_scene(settings, SceneRequest(), "tiny")
    with world:
        rows.append(summarize("physics step, hand idle", time_calls(world.step, steps)))
        closed = world.lower_act + 0.9 * (world.upper_act - world.lower_act)
        closed[:3] = world.lower_act[:3]
        world.command_hand(closed)
        rows.append(
            summarize("physics step, fingers closing on object", time_calls(world.step, steps))
        )
    for r in rows[-2:]:
        notes.append(
            f"{r.name}: {1e6 / r.median_us:.0f} steps/s at the median, "
            f"{1e6 / r.mean_us:.0f} on average"
        )
    return rows, notes
