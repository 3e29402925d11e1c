"""Which proposals hit one of the target's ground-truth grasps: the labels of the grasp loss.

Two rules (the recipe's `loss.match`):
- "stand-in": a cheap torch test on the grasps' own axes (centre within 0.4 of the grasp's
  opening and jaw, angle < 30°, opening within 2×), conservative: on the shipped model's
  rankings (benchmark v1 val) 99.6% of its hits succeed by the metric, but it finds only ~79%
  of the proposals that do;
- "official": the benchmark's own criterion (maskgrasp.metrics.grasp_match_matrix: angle ≤ 30°
  and rotated IoU > 0.25), on the detached rectangles in numpy; the labels carry no gradient.

Both return (positive [B,M] bool, matched [B,M] index of the hit grasp nearest to the
proposal's centre in units of the grasp's size), so the regression loss pulls a positive
toward the grasp it hit.

    python -m pytest tests/test_losses.py
"""

from __future__ import annotations

import math

import numpy as np
import torch

from maskgrasp import geometry
from maskgrasp.metrics import grasp_match_matrix

MAX_ANGLE_ERROR = math.radians(30.0)
MATCH_RULES = ("stand-in", "official")


def check_match_rule(rule: str) -> None:
    """The one check of a `loss.match` value: the recipe runs it when it loads (not an hour into
    a run, after the pool is built), the loss on every call."""
    if rule not in MATCH_RULES:
        raise ValueError(f"loss.match must be one of {MATCH_RULES}, got {rule!r}")


def _angle_difference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a - b| modulo π (grasps are symmetric under a half turn), in [0, π/2]; the torch twin of
    maskgrasp.geometry.angle_difference for the stand-in's batched test."""
    difference = torch.remainder(a - b, math.pi)
    return torch.minimum(difference, math.pi - difference)


def match_proposals(
    pred_rects: torch.Tensor,
    gt_grasps: torch.Tensor,
    gt_grasps_valid: torch.Tensor,
    rule: str = "stand-in",
    centre_tolerance: float = 0.4,
    size_ratio: float = 2.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Proposals [B,M,5] vs target grasps [B,G,5] -> (positive [B,M] bool, matched gt [B,M])."""
    check_match_rule(rule)
    batch, proposals = pred_rects.shape[:2]
    if gt_grasps.shape[1] == 0:
        positive = torch.zeros(batch, proposals, dtype=torch.bool, device=pred_rects.device)
        return positive, torch.zeros(batch, proposals, dtype=torch.long, device=pred_rects.device)
    rects = pred_rects.detach()
    gt = gt_grasps[:, None, :, :]  # [B,1,G,5]
    dx = rects[:, :, None, 0] - gt[..., 0]  # [B,M,G]
    dy = rects[:, :, None, 1] - gt[..., 1]  # [B,M,G]
    cos, sin = torch.cos(gt[..., 4]), torch.sin(gt[..., 4])
    along_w = (dx * cos - dy * sin).abs() / gt[..., 2].clamp(min=1.0)
    along_h = (dx * sin + dy * cos).abs() / gt[..., 3].clamp(min=1.0)
    if rule == "official":
        hits = official_hits(rects, gt_grasps, gt_grasps_valid)
    else:
        opening = rects[:, :, None, 2] / gt[..., 2].clamp(min=1.0)
        angle_ok = _angle_difference(rects[:, :, None, 4], gt[..., 4]) < MAX_ANGLE_ERROR
        hits = (
            (along_w <= centre_tolerance)
            & (along_h <= centre_tolerance)
            & angle_ok
            & (opening <= size_ratio)
            & (opening >= 1.0 / size_ratio)
            & gt_grasps_valid[:, None, :]
        )  # [B,M,G]
    distance = (along_w**2 + along_h**2).masked_fill(~hits, float("inf"))
    return hits.any(-1), distance.argmin(-1)


def official_hits(
    rects: torch.Tensor, gt_grasps: torch.Tensor, gt_grasps_valid: torch.Tensor
) -> torch.Tensor:
    """[B,M,G] bool: proposal m succeeds on grasp g by the benchmark's criterion. One
    `grasp_match_matrix` call a row: batching the rows into one call measured no faster (the
    rotated IoU of the angle-close, touching pairs is the cost, not the calls)."""
    hits = np.zeros((*rects.shape[:2], gt_grasps.shape[1]), dtype=bool)
    rects_np = rects.detach().float().cpu().numpy()
    gt_np = gt_grasps.detach().float().cpu().numpy()
    valid_np = gt_grasps_valid.cpu().numpy()
    for row in range(rects.shape[0]):
        (columns,) = np.nonzero(valid_np[row])
        if len(columns):
            hits[row][:, columns] = grasp_match_matrix(
                geometry.to_grasp_anything(rects_np[row]),
                geometry.to_grasp_anything(gt_np[row, columns]),
            )
    return torch.from_numpy(hits).to(rects.device)
