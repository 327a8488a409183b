"""Segmentation and pose metrics against ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentationScore:
    precision: float
    recall: float
    iou: float
    predicted: int
    truth: int


def segmentation_score(
    predicted: np.ndarray, truth: np.ndarray, valid: np.ndarray
) -> SegmentationScore:
    """Pixel precision, recall and IoU of a predicted mask against the true one, both
    restricted to pixels with a valid depth reading (no method can segment the others)."""
    p = np.asarray(predicted, bool) & valid
    t = np.asarray(truth, bool) & valid
    tp = int(np.count_nonzero(p & t))
    n_p, n_t = int(np.count_nonzero(p)), int(np.count_nonzero(t))
    union = n_p + n_t - tp
    return SegmentationScore(
        precision=tp / n_p if n_p else 0.0,
        recall=tp / n_t if n_t else 0.0,
        iou=tp / union if union else 0.0,
        predicted=n_p,
        truth=n_t,
    )
