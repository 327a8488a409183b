"""Detection precision and recall, as the paper's Table 2 means them (docs/evaluation.md).

Frames of three kinds, rendered from every camera placement, with and without depth noise:
- "object": a catalogue object set down in the workspace (within 3 cm of the nominal grasp
  centre, any yaw): a graspable object is there;
- "empty": the table alone;
- "outside": an object on the table beyond the workspace's crop box (past the fingertips, or
  too far in front of the palm): nothing graspable is there.

Perception reports a target or none. A detection is correct when its pixels match a real
object lying in the workspace (IoU >= `eval.detection_iou` with that object's true mask, on
valid-depth pixels). Precision: correct detections over all detections; recall: frames with a
graspable object whose object was correctly detected, over those frames.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from config import GraspdSettings
from service.eval.metrics import segmentation_score

CAMERAS = ("front", "wrist", "top", "fixed")
OBJECTS = ("cylinder", "block", "sphere", "cube")
# Beyond the crop box (world axes, from the nominal grasp centre, left hand's handshake pose):
# 20 cm further along the fingers (hand z 0.34 > 0.28), 20 cm further from the palm (hand x
# 0.25 > 0.20).
OUTSIDE_OFFSETS_M = ((0.20, 0.0), (0.0, -0.20))


@dataclass(frozen=True)
class FrameOutcome:
    kind: str  # object | empty | outside
    objects: tuple[str, ...]
    camera: str
    noise: str
    seed: int
    graspable: bool  # a real object lies in the workspace (by truth)
    detected: bool
    correct: bool
    iou: float | None
    perceive_ms: float
    failure: str | None


def _in_workspace(settings: GraspdSettings, centre_hand: np.ndarray) -> bool:
    ws = settings.workspace
    lo, hi = np.asarray(ws.crop_min_m), np.asarray(ws.crop_max_m)
    return bool(np.all(centre_hand >= lo) and np.all(centre_hand <= hi))


def _frame(settings, world, camera: str, noise: bool, seed: int):
    from sim import snapshot

    world.step(1)
    return snapshot.take(world, camera, noise=noise, seed=seed)


def judge_frame(
    settings: GraspdSettings, shot, result, kind: str, camera: str, noise: str, seed: int, ms: float
) -> FrameOutcome:
    """One frame's outcome against its truth (pure given the snapshot and the perception)."""
    valid = shot.frame.depth_m > 0
    in_ws = [
        o
        for o in shot.truth["objects"]
        if _in_workspace(settings, np.asarray(o["centre_hand"])) and o["visible_pixels"] > 0
    ]
    scene = result.scene
    detected = bool(scene.found)
    best: float | None = None
    if detected:
        k = shot.frame.intrinsics
        predicted = result.target_mask(k.width, k.height)
        for o in in_ws:
            iou = segmentation_score(predicted, shot.mask == o["label"], valid).iou
            best = iou if best is None else max(best, iou)
    correct = detected and best is not None and best >= settings.eval.detection_iou
    return FrameOutcome(
        kind=kind,
        objects=tuple(o["name"] for o in shot.truth["objects"]),
        camera=camera,
        noise=noise,
        seed=seed,
        graspable=bool(in_ws),
        detected=detected,
        correct=bool(correct),
        iou=best,
        perceive_ms=ms,
        failure=None if scene.failure is None else scene.failure.value,
    )


def run_detection(settings: GraspdSettings, seeds: int = 3, progress=None) -> dict[str, Any]:
    """Every frame's outcome and the totals: precision, recall and the perception times."""
    from perception.pipeline import perceive
    from service.perceive_cli import hand_shape_for
    from sim.scene import SceneRequest, build_scene
    from sim.world import SimWorld, settle_steps

    psettings = settings.for_perception()
    rows: list[FrameOutcome] = []

    def shoot(world, kind: str, seed: int) -> None:
        for camera in CAMERAS:
            for noise in ("none", "realsense"):
                shot = _frame(settings, world, camera, noise == "realsense", seed)
                hand = hand_shape_for(settings, shot.hand_positions_rad)
                t0 = time.perf_counter()
                result = perceive(shot.frame, psettings, hand)
                ms = (time.perf_counter() - t0) * 1e3
                rows.append(judge_frame(settings, shot, result, kind, camera, noise, seed, ms))
                if progress is not None:
                    progress(rows[-1])

    # The left hand's world; the right hand's palm faces +y (its world is mirrored).
    mirror = -1.0 if settings.hand.side == "right" else 1.0
    for seed in range(seeds):
        rng = np.random.default_rng([seed, 4242])
        for obj in OBJECTS:
            r, a = 0.03 * np.sqrt(rng.uniform()), mirror * rng.uniform(-np.pi, 0.0)
            request = SceneRequest(
                objects=(obj,),
                offset_m=(float(r * np.cos(a)), float(r * np.sin(a)), 0.0),
                yaw_rad=float(rng.uniform(-np.pi, np.pi)),
                seed=seed,
            )
            world, _ = build_scene(settings, request)
            with world:
                shoot(world, "object", seed)
        with SimWorld(settings) as world:
            world.step(settle_steps(world.dt))
            shoot(world, "empty", seed)
        for obj in OBJECTS[:2]:
            dx, dy = OUTSIDE_OFFSETS_M[seed % len(OUTSIDE_OFFSETS_M)]
            request = SceneRequest(
                objects=(obj,),
                offset_m=(dx, mirror * dy, 0.0),
                yaw_rad=float(rng.uniform(-np.pi, np.pi)),
            )
            world, _ = build_scene(settings, request)
            with world:
                shoot(world, "outside", seed)
    return summarize(rows)


def summarize(rows: list[FrameOutcome]) -> dict[str, Any]:
    detections = [r for r in rows if r.detected]
    correct = [r for r in detections if r.correct]
    graspable = [r for r in rows if r.graspable]
    found = [r for r in graspable if r.correct]
    times = np.array([r.perceive_ms for r in rows]) if rows else np.zeros(0)
    return {
        "frames": len(rows),
        "by_kind": {k: sum(1 for r in rows if r.kind == k) for k in ("object", "empty", "outside")},
        "detections": len(detections),
        "correct_detections": len(correct),
        "graspable_frames": len(graspable),
        "graspable_detected": len(found),
        "precision": len(correct) / len(detections) if detections else None,
        "recall": len(found) / len(graspable) if graspable else None,
        "perceive_ms_median": float(np.median(times)) if len(times) else None,
        "perceive_ms_p95": float(np.percentile(times, 95)) if len(times) else None,
        "rows": [asdict(r) for r in rows],
    }
