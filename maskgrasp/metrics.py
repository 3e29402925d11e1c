"""The success metric of the grasp-detection literature, and the statistics around it.

A predicted grasp succeeds when, for at least one ground-truth grasp of the target, the angle
difference taken modulo 180° is at most 30° and the IoU of the two rectangles is strictly greater
than 0.25 (GR-ConvNet / GG-CNN evaluation). Grasps here are in the Grasp-Anything label convention
(x, y, w, h, θ°) without the quality column; see maskgrasp.geometry for what that means.

Numpy only (no torch): evaluation and the benchmarks share it. Run
``python -m maskgrasp.metrics`` for a timing of the metric on random grasps.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maskgrasp.geometry import rotated_iou, rotated_iou_pairs

__all__ = [
    "bootstrap_interval",
    "grasp_iou",
    "grasp_match_matrix",
    "grasp_matches",
    "grasp_success",
    "harmonic_mean",
    "top_k_success",
]


def _labels(array_like: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(array_like, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.size == 0:
        return np.zeros((0, 5))
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError(f"grasps must be (5,) or (N, 5) as (x, y, w, h, θ°), got {array.shape}")
    return array


def _as_ours(labels: NDArray[np.float64]) -> NDArray[np.float64]:
    # IoU does not care which way the angle turns as long as both sides agree,
    # but we keep the documented convention so the corners are the real ones.
    ours = labels.copy()
    ours[:, 4] = np.deg2rad(-labels[:, 4])
    return ours


def grasp_iou(pred: ArrayLike, gts: ArrayLike) -> NDArray[np.float64]:
    """IoU (N,) of one predicted grasp (5,) with ground-truth grasps (N, 5), label convention."""
    pred_labels, gt_labels = _labels(pred), _labels(gts)
    return rotated_iou(_as_ours(pred_labels)[0], _as_ours(gt_labels))


def grasp_match_matrix(
    preds: ArrayLike,
    gts: ArrayLike,
    iou_threshold: float = 0.25,
    angle_threshold_deg: float = 30.0,
) -> NDArray[np.bool_]:
    """Which of `gts` (G, 5) each of `preds` (P, 5) matches: angle ≤ 30° and IoU > 0.25 →
    (P, G), every angle-close pair's IoU in one vectorised call."""
    pred_labels, gt_labels = _labels(preds), _labels(gts)
    result = np.zeros((len(pred_labels), len(gt_labels)), dtype=bool)
    if result.size == 0:
        return result
    # Angles in degrees, compared modulo 180°: exact at the 30° boundary for integer labels.
    turn = gt_labels[None, :, 4] - pred_labels[:, None, 4]  # (P, G)
    difference = np.abs(np.mod(turn + 90.0, 180.0) - 90.0)
    rows, columns = np.nonzero(difference <= angle_threshold_deg)
    if len(rows):
        overlaps = rotated_iou_pairs(_as_ours(pred_labels[rows]), _as_ours(gt_labels[columns]))
        result[rows, columns] = overlaps > iou_threshold
    return result


def grasp_matches(
    pred: ArrayLike,
    gts: ArrayLike,
    iou_threshold: float = 0.25,
    angle_threshold_deg: float = 30.0,
) -> NDArray[np.bool_]:
    """Which of `gts` (N, 5) `pred` (5,) matches: angle ≤ 30° and IoU > 0.25 → (N,)."""
    pred_labels = _labels(pred)
    if len(pred_labels) == 0:
        return np.zeros(len(_labels(gts)), dtype=bool)
    return grasp_match_matrix(pred_labels[:1], gts, iou_threshold, angle_threshold_deg)[0]


def grasp_success(
    pred: ArrayLike,
    gts: ArrayLike,
    iou_threshold: float = 0.25,
    angle_threshold_deg: float = 30.0,
) -> bool:
    """Whether `pred` (5,) matches at least one of `gts` (N, 5): angle ≤ 30° and IoU > 0.25."""
    return bool(grasp_matches(pred, gts, iou_threshold, angle_threshold_deg).any())


def top_k_success(
    preds: ArrayLike,
    gts: ArrayLike,
    k: int = 1,
    iou_threshold: float = 0.25,
    angle_threshold_deg: float = 30.0,
) -> bool:
    """Whether any of the first `k` ranked predictions (K, 5) succeeds."""
    first = _labels(preds)[:k]
    return bool(grasp_match_matrix(first, gts, iou_threshold, angle_threshold_deg).any())


def harmonic_mean(seen: float, unseen: float) -> float:
    """H = 2SU / (S + U), the paper's summary of Seen and Unseen success rates."""
    return 0.0 if seen + unseen <= 0 else 2 * seen * unseen / (seen + unseen)


def bootstrap_interval(
    outcomes: ArrayLike, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of 0/1 `outcomes`."""
    values = np.asarray(outcomes, dtype=np.float64).reshape(-1)
    if len(values) == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    # Resampling counts from a binomial is the same bootstrap as resampling the outcomes.
    means = rng.binomial(len(values), values.mean(), size=resamples) / len(values)
    tail = (1 - confidence) / 2
    return float(np.quantile(means, tail)), float(np.quantile(means, 1 - tail))


def auroc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """Area under the ROC curve (Mann-Whitney U, ties counted half)."""
    positive, negative = scores[labels >= 0.5], scores[labels < 0.5]
    if len(positive) == 0 or len(negative) == 0:
        return None
    greater = (positive[:, None] > negative[None, :]).mean()
    ties = (positive[:, None] == negative[None, :]).mean()
    return float(greater + 0.5 * ties)


if __name__ == "__main__":
    import time

    rng = np.random.default_rng(0)
    samples = 2000
    gts = np.column_stack(
        [
            rng.uniform(0, 416, (samples * 8, 2)),
            rng.uniform(10, 60, (samples * 8, 2)),
            rng.uniform(-90, 90, samples * 8),
        ]
    ).reshape(samples, 8, 5)
    preds = gts[:, 0] + rng.normal(0, 5, (samples, 5))
    start = time.perf_counter()
    rate = np.mean([grasp_success(p, g) for p, g in zip(preds, gts, strict=True)])
    elapsed = time.perf_counter() - start
    print(
        f"{samples} samples scored in {elapsed:.3f} s ({samples / elapsed:.0f}/s), success {rate:.3f}"
    )
