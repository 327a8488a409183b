"""`graspd bench perception`: the perception pipeline on simulated frames, timed per stage and
scored against the simulator's ground truth (segmentation precision, recall and IoU on
valid-depth pixels; the estimated centre against `centre_hand` for primitives)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from config import GraspdSettings
from service.bench.stats import Summary, summarize
from service.eval.metrics import segmentation_score
from service.perceive_cli import hand_shape_for

PAPER_CELLS = [(obj, cam) for obj in ("cylinder", "block") for cam in ("front", "wrist", "top")]
EXTENDED_CELLS = [("cylinder", "fixed"), ("block", "fixed")] + [
    (obj, cam)
    for obj in (
        "sphere",
        "cube",
        "duck_vhacd.urdf",
        "teddy_vhacd.urdf",
        "random_urdfs/017/017.urdf",
        "random_urdfs/256/256.urdf",
    )
    for cam in ("front", "fixed")
]
PRIMITIVES = ("cylinder", "box", "sphere")


@dataclass
class CellResult:
    object: str
    camera: str
    noise: str
    frames: int = 0
    found: int = 0
    precision: list[float] = field(default_factory=list)
    recall: list[float] = field(default_factory=list)
    iou: list[float] = field(default_factory=list)
    centre_error_mm: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        def med(a: list[float]) -> float | None:
            return float(np.median(a)) if a else None

        return {
            "object": self.object,
            "camera": self.camera,
            "noise": self.noise,
            "frames": self.frames,
            "found": self.found,
            "precision": med(self.precision),
            "recall": med(self.recall),
            "iou": med(self.iou),
            "centre_error_mm": med(self.centre_error_mm),
        }


def _frames(settings: GraspdSettings, obj: str, camera: str, noise: bool, n: int):
    from sim import snapshot
    from sim.scene import SceneRequest, build_scene

    world, _ = build_scene(settings, SceneRequest(objects=(obj,)))
    with world:
        return [snapshot.take(world, camera, noise=noise, seed=seed) for seed in range(n)]


def run(
    settings: GraspdSettings, frames_per_cell: int, extended: bool = True
) -> tuple[list[Summary], list[CellResult]]:
    from perception.pipeline import perceive

    psettings = settings.for_perception()
    stage_samples: dict[str, list[float]] = {}
    cells: list[CellResult] = []
    for obj, camera in PAPER_CELLS + (EXTENDED_CELLS if extended else []):
        for noise in (False, True):
            shots = _frames(settings, obj, camera, noise, frames_per_cell)
            cell = CellResult(obj, camera, "realsense" if noise else "none")
            for shot in shots:
                hand = hand_shape_for(settings, shot.hand_positions_rad)
                perceive(shot.frame, psettings, hand)  # warm caches; timed run below
                result = perceive(shot.frame, psettings, hand)
                for stage, ms in result.scene.timings_ms.items():
                    stage_samples.setdefault(stage, []).append(ms / 1e3)
                cell.frames += 1
                target = shot.truth["objects"][0]
                k = shot.frame.intrinsics
                if not result.scene.found:
                    cell.precision.append(0.0)
                    cell.recall.append(0.0)
                    cell.iou.append(0.0)
                    continue
                cell.found += 1
                score = segmentation_score(
                    result.target_mask(k.width, k.height),
                    shot.mask == target["label"],
                    shot.frame.depth_m > 0,
                )
                cell.precision.append(score.precision)
                cell.recall.append(score.recall)
                cell.iou.append(score.iou)
                if target["shape"]["kind"] in PRIMITIVES:
                    est = result.scene.target.centre_hand
                    err = np.linalg.norm(est - np.asarray(target["centre_hand"])) * 1e3
                    cell.centre_error_mm.append(float(err))
            cells.append(cell)
    order = [
        "crop_image",
        "bilateral",
        "deproject_crop",
        "voxelize",
        "hand_mask",
        "outliers",
        "support_plane",
        "region_growing",
        "clusters",
        "bvh",
        "normals",
        "shape",
        "total",
    ]
    rows = [summarize(stage, stage_samples[stage]) for stage in order if stage in stage_samples]
    return rows, cells


def cell_table(cells: list[CellResult]) -> str:
    head = (
        f"{'object':<28} {'camera':<7} {'noise':<9} {'found':>7} {'precision':>9} "
        f"{'recall':>7} {'IoU':>7} {'centre mm':>9}"
    )
    lines = [head, "-" * len(head)]
    for c in cells:
        d = c.as_dict()

        def f(v: object, fmt: str) -> str:
            return format(v, fmt) if isinstance(v, float) else "-"

        lines.append(
            f"{c.object:<28} {c.camera:<7} {c.noise:<9} {c.found:>3}/{c.frames:<3} "
            f"{f(d['precision'], '9.4f')} {f(d['recall'], '7.4f')} "
            f"{f(d['iou'], '7.4f')} {f(d['centre_error_mm'], '9.2f')}"
        )
    return "\n".join(lines)
