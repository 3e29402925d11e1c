"""MaskGrasp losses, as free functions on raw head outputs (pred_*) and batch targets (gt_*).

- `segmentation_loss`: foreground BCE + pull/push instance-embedding loss (pre-training stage);
- `proposal_loss`: dense graspability (focal BCE on a Gaussian heat of every grasp centre)
  plus rectangle regression at the cells next to a centre (text-agnostic: all objects);
- the grasp loss's labels, which proposals hit one of the target's ground-truth grasps, come
  from maskgrasp.matching (`loss.match`: a conservative stand-in or the benchmark's criterion);
- `grasp_loss`: the paper's L_grasp (graspable / ungraspable cross-entropy on the matched
  proposals + β·smoothL1 on the positives, β = 1.4), plus a listwise term for the top-1;
- `correspondence_loss`: the paper's triplet L_cor between L2-normalised z^vis_m and z^seg_m
  with hardest negatives, margin α = 0.1;
- `presence_loss`: BCE of the presence logit against gt_present;
- `quality_loss`: BCE of the prompt-free grasp-quality logit against every object's grasps.

Every loss is finite on empty cases (no ground-truth grasps, absent targets).

    python -m pytest tests/test_losses.py
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F

from maskgrasp.losses_names import name_contrast_loss
from maskgrasp.matching import match_proposals
from maskgrasp.model.proposal_head import (
    COS_2T,
    GRASPABILITY,
    LOG_H,
    LOG_W,
    OFFSET_X,
    OFFSET_Y,
    SIN_2T,
    cell_centres,
)


# ------------------------------------------------------------------ segmentation pre-training
def downsample_masks(masks: torch.Tensor, size: int) -> torch.Tensor:
    """Masks [B,I,S,S] -> area fractions [B,I,size,size]."""
    if masks.shape[1] == 0:
        return masks.new_zeros(masks.shape[0], 0, size, size)
    return F.adaptive_avg_pool2d(masks, size)


def segmentation_loss(
    pred_foreground: torch.Tensor,
    pred_instance_embedding: torch.Tensor,
    gt_instance_masks: torch.Tensor,
    gt_instance_masks_valid: torch.Tensor,
    pull_margin: float = 0.5,
    push_margin: float = 1.5,
) -> dict[str, torch.Tensor]:
    """Foreground BCE + discriminative (pull/push) embedding loss at the feature resolution."""
    size = pred_foreground.shape[-1]
    fractions = downsample_masks(gt_instance_masks, size)  # [B,I,Hf,Wf]
    fractions = fractions * gt_instance_masks_valid[:, :, None, None].to(fractions.dtype)
    foreground = fractions.sum(1).clamp(0.0, 1.0)  # [B,Hf,Wf]
    loss_foreground = F.binary_cross_entropy_with_logits(pred_foreground, foreground)

    pulls, pushes = [], []
    for embedding, image_fractions in zip(pred_instance_embedding, fractions, strict=True):
        members = image_fractions > 0.5  # [I,Hf,Wf]
        members = members[members.flatten(1).any(1)]
        if members.shape[0] == 0:
            continue
        pixels = embedding.flatten(1).t()  # [Hf*Wf,E]
        weights = members.flatten(1).to(pixels.dtype)  # [I,Hf*Wf]
        centres = weights @ pixels / weights.sum(1, keepdim=True)  # [I,E]
        distance = torch.cdist(centres, pixels)  # [I,Hf*Wf]
        pull = (F.relu(distance - pull_margin) ** 2 * weights).sum(1) / weights.sum(1)
        pulls.append(pull.mean())
        if centres.shape[0] > 1:
            between = torch.cdist(centres, centres)  # [I,I]
            off_diagonal = ~torch.eye(centres.shape[0], dtype=torch.bool, device=between.device)
            pushes.append((F.relu(2 * push_margin - between[off_diagonal]) ** 2).mean())
    zero = pred_foreground.sum() * 0.0
    loss_pull = torch.stack(pulls).mean() if pulls else zero
    loss_push = torch.stack(pushes).mean() if pushes else zero
    total = loss_foreground + loss_pull + loss_push
    return {
        "loss": total,
        "foreground": loss_foreground,
        "pull": loss_pull,
        "push": loss_push,
    }


# ------------------------------------------------------------------ proposal head
def _rect_regression_targets(
    gt: torch.Tensor, centres: torch.Tensor, stride: int, size_reference: float
) -> torch.Tensor:
    """Ground-truth rects [...,5] at cells with pixel centres [...,2] -> dense targets [...,6]."""
    return torch.stack(
        [
            (gt[..., 0] - centres[..., 0]) / stride,
            (gt[..., 1] - centres[..., 1]) / stride,
            torch.log(gt[..., 2].clamp(min=1.0) / size_reference),
            torch.log(gt[..., 3].clamp(min=1.0) / size_reference),
            torch.sin(2.0 * gt[..., 4]),
            torch.cos(2.0 * gt[..., 4]),
        ],
        dim=-1,
    )


def proposal_loss(
    pred_dense: torch.Tensor,
    gt_all_grasps: torch.Tensor,
    gt_all_grasps_valid: torch.Tensor,
    stride: int,
    size_reference: float,
    sigma_cells: float = 1.0,
    focal_gamma: float = 2.0,
) -> dict[str, torch.Tensor]:
    """Dense graspability + regression against every grasp of every object in the scene."""
    batch, _, height, width = pred_dense.shape
    centres = cell_centres(height, width, stride, pred_dense).reshape(2, -1).t()  # [HW,2]
    if gt_all_grasps.shape[1] == 0:
        gt_all_grasps = pred_dense.new_zeros(batch, 1, 5)
        gt_all_grasps_valid = torch.zeros(batch, 1, dtype=torch.bool, device=pred_dense.device)
    offsets = centres[None, :, None, :] - gt_all_grasps[:, None, :, :2]  # [B,HW,A,2]
    squared = (offsets**2).sum(-1) / float(stride * stride)  # [B,HW,A] in cells²
    squared = squared.masked_fill(~gt_all_grasps_valid[:, None, :], float("inf"))
    nearest_squared, nearest = squared.min(-1)  # [B,HW]
    heat = torch.exp(-nearest_squared / (2.0 * sigma_cells**2))  # [B,HW]

    logits = pred_dense[:, GRASPABILITY].reshape(batch, -1)  # [B,HW]
    probability = torch.sigmoid(logits)
    focal = F.binary_cross_entropy_with_logits(logits, heat, reduction="none")
    focal = focal * (probability - heat).abs().pow(focal_gamma)
    regressed = heat > math.exp(-0.5)  # within one cell of a grasp centre
    normaliser = regressed.sum().clamp(min=1).to(focal.dtype)
    loss_heat = focal.sum() / normaliser

    gt_nearest = torch.gather(gt_all_grasps, 1, nearest.unsqueeze(-1).expand(-1, -1, 5))  # [B,HW,5]
    targets = _rect_regression_targets(gt_nearest, centres[None], stride, size_reference)
    channels = [OFFSET_X, OFFSET_Y, LOG_W, LOG_H, SIN_2T, COS_2T]
    predicted = pred_dense[:, channels].flatten(2).transpose(1, 2)  # [B,HW,6]
    regression = F.smooth_l1_loss(predicted, targets, reduction="none").sum(-1)  # [B,HW]
    loss_regression = (regression * regressed).sum() / normaliser
    return {"loss": loss_heat + loss_regression, "heat": loss_heat, "box": loss_regression}


# ------------------------------------------------------------------ language-conditioned grasp
def listwise_shares(
    target: torch.Tensor,
    pred_rects: torch.Tensor,
    gt_grasps: torch.Tensor,
    gt_grasps_valid: torch.Tensor | None,
    centre_focus: float,
) -> torch.Tensor:
    """[B,M] weights summing to 1 over each row's positives (`target` [B,M] 0/1).

    Even shares make every positive an equally right top-1, so the scorer learns near-ties
    among them and a resampled frame flips its answer. With `centre_focus` > 0 a positive
    weighs exp(-f·r²): r = the distance of its centre from the mean centre of the target's
    valid grasps, over their RMS spread (+ 2 px), a place a rescaled frame maps onto itself.
    """
    if centre_focus > 0 and gt_grasps_valid is not None and gt_grasps.shape[1] > 0:
        valid = gt_grasps_valid.to(target.dtype)  # [B,G]
        count = valid.sum(1).clamp(min=1.0)  # [B]
        centre = (gt_grasps[..., :2] * valid[..., None]).sum(1) / count[:, None]  # [B,2]
        spread_sq = ((gt_grasps[..., :2] - centre[:, None]) ** 2).sum(-1)  # [B,G]
        spread = ((spread_sq * valid).sum(1) / count).sqrt() + 2.0  # [B]
        offset = pred_rects[..., :2].detach() - centre[:, None]  # [B,M,2]
        radius_sq = (offset**2).sum(-1) / spread[:, None] ** 2  # [B,M]
        # In log space, so a row whose positives all lie far out keeps finite shares.
        log_weights = (-centre_focus * radius_sq).masked_fill(target <= 0, float("-inf"))
        shares = torch.softmax(log_weights, dim=1)
        return torch.nan_to_num(shares, nan=0.0)  # rows without positives: all zero
    return target / target.sum(1, keepdim=True).clamp(min=1e-12)


def grasp_loss(
    pred_scores: torch.Tensor,
    pred_rects: torch.Tensor,
    gt_grasps: torch.Tensor,
    positive: torch.Tensor,
    matched: torch.Tensor,
    stride: int,
    size_reference: float,
    beta: float = 1.4,
    listwise_weight: float = 1.0,
    gt_grasps_valid: torch.Tensor | None = None,
    centre_focus: float = 0.0,
) -> dict[str, torch.Tensor]:
    """L_grasp = CE(graspable | ungraspable) + β·smoothL1(positives), plus a listwise top-1 term.

    The listwise term spreads the top-1's probability mass over the positives: evenly, or with
    `centre_focus` f > 0 in proportion to exp(-f·r²), r the positive's distance from the centre
    of the target's grasps in units of their spread (`listwise_shares`).
    """
    target = positive.to(pred_scores.dtype)
    classification = F.binary_cross_entropy_with_logits(pred_scores, target)
    has_positive = positive.any(1)  # [B]
    if has_positive.any():
        log_softmax = torch.log_softmax(pred_scores[has_positive], dim=1)  # [P,M]
        shares = listwise_shares(target, pred_rects, gt_grasps, gt_grasps_valid, centre_focus)
        share = shares[has_positive]
        listwise = -(share * log_softmax).sum(1).mean()
    else:
        listwise = pred_scores.sum() * 0.0
    if gt_grasps.shape[1] > 0 and positive.any():
        gt_matched = torch.gather(gt_grasps, 1, matched.unsqueeze(-1).expand(-1, -1, 5))
        # Offsets are measured from the detached centre so the gradient moves the proposal.
        own = pred_rects[..., :2].detach()  # [B,M,2]
        predicted = _rect_regression_targets(pred_rects, own, stride, size_reference)
        wanted = _rect_regression_targets(gt_matched, own, stride, size_reference)
        regression = F.smooth_l1_loss(predicted, wanted, reduction="none").sum(-1)  # [B,M]
        regression = regression[positive].mean()
    else:
        regression = pred_rects.sum() * 0.0
    total = classification + listwise_weight * listwise + beta * regression
    return {
        "loss": total,
        "classification": classification,
        "listwise": listwise,
        "regression": regression,
    }


def correspondence_loss(
    z_vis: torch.Tensor,
    z_seg: torch.Tensor,
    margin: float = 0.1,
    excluded_negatives: torch.Tensor | None = None,
) -> torch.Tensor:
    """Triplet loss with hardest negatives between z^vis_m and z^seg_m, per image.

    For each m: [α - s(v_m, s_m) + s(v_m, s_i)]_+ + [α - s(v_m, s_m) + s(v_j, s_m)]_+ with
    i, j the hardest negatives (s = inner product of L2-normalised vectors). The paper sums
    over m; we average over m and images so the weight 0.8 means the same for any M.
    `excluded_negatives` [B,M,M] (True = not a negative) removes e.g. proposals on the same
    object, whose segmentation features are alike by design.
    """
    vis = F.normalize(z_vis, dim=-1)
    seg = F.normalize(z_seg, dim=-1)
    similarity = vis @ seg.transpose(1, 2)  # [B,M,M]: row m = v_m against every s_i
    positive = torch.diagonal(similarity, dim1=1, dim2=2)  # [B,M]
    proposals = similarity.shape[1]
    not_negative = torch.eye(proposals, dtype=torch.bool, device=similarity.device)[None]
    if excluded_negatives is not None:
        not_negative = not_negative | excluded_negatives
    # -2 is below any cosine similarity: a row without negatives contributes [α - s + -2]_+ = 0.
    negatives = similarity.masked_fill(not_negative, -2.0)
    hardest_segmentation = negatives.max(dim=2).values  # [B,M] max over i of s(v_m, s_i)
    hardest_vision = negatives.max(dim=1).values  # [B,M] max over j of s(v_j, s_m)
    loss = F.relu(margin - positive + hardest_segmentation) + F.relu(
        margin - positive + hardest_vision
    )
    return loss.mean()


def presence_loss(pred_presence: torch.Tensor, gt_present: torch.Tensor) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(pred_presence, gt_present.to(pred_presence.dtype))


def quality_loss(
    pred_quality: torch.Tensor,
    pred_rects: torch.Tensor,
    gt_all_grasps: torch.Tensor,
    gt_all_grasps_valid: torch.Tensor,
) -> torch.Tensor:
    """BCE of each proposal's grasp-quality logit [B,M] against "it hits a grasp of some
    object" (the stand-in rule, every object's grasps: the prompt plays no part)."""
    good, _ = match_proposals(pred_rects, gt_all_grasps, gt_all_grasps_valid)  # [B,M]
    return F.binary_cross_entropy_with_logits(pred_quality, good.to(pred_quality.dtype))


def instance_ids_at(
    points: torch.Tensor, gt_instance_masks: torch.Tensor, gt_instance_masks_valid: torch.Tensor
) -> torch.Tensor:
    """Instance index under each point [B,M,2] (x, y pixels) -> [B,M] long, -1 = background."""
    batch, proposals = points.shape[:2]
    if gt_instance_masks.shape[1] == 0:
        return torch.full((batch, proposals), -1, dtype=torch.long, device=points.device)
    size = gt_instance_masks.shape[-1]
    columns = points[..., 0].long().clamp(0, size - 1)
    rows = points[..., 1].long().clamp(0, size - 1)
    flat = gt_instance_masks.flatten(2)  # [B,I,S*S]
    index = (rows * size + columns)[:, None, :].expand(-1, flat.shape[1], -1)  # [B,I,M]
    inside = (torch.gather(flat, 2, index) > 0.5) & gt_instance_masks_valid[:, :, None]
    ids = inside.to(torch.long).argmax(1)  # [B,M]
    return torch.where(inside.any(1), ids, torch.full_like(ids, -1))


def instance_ids_from_map(points: torch.Tensor, gt_instance_ids: torch.Tensor) -> torch.Tensor:
    """instance_ids_at for an id map [B,S,S] (255 = background), as the training pool stores
    the masks: the same pixel lookup, [B,M] long, -1 = background."""
    size = gt_instance_ids.shape[-1]
    columns = points[..., 0].long().clamp(0, size - 1)
    rows = points[..., 1].long().clamp(0, size - 1)
    flat = gt_instance_ids.flatten(1).long()  # [B,S*S]
    ids = torch.gather(flat, 1, rows * size + columns)  # [B,M]
    return torch.where(ids == 255, torch.full_like(ids, -1), ids)


def same_object_pairs(instance_ids: torch.Tensor) -> torch.Tensor:
    """[B,M] instance ids -> [B,M,M] True where two proposals sit on the same object."""
    same = instance_ids[:, :, None] == instance_ids[:, None, :]
    return same & (instance_ids[:, :, None] >= 0)


# ------------------------------------------------------------------ MaskGrasp total
LOSS_DEFAULTS: dict[str, float | bool | str] = {
    "beta": 1.4,  # paper: smoothL1 weight in L_grasp
    "correspondence_weight": 0.8,  # paper: λ_c
    "correspondence_margin": 0.1,  # paper: α
    "correspondence_exclude_same_object": True,
    "proposal_weight": 1.0,
    "presence_weight": 0.5,
    "listwise_weight": 1.0,
    "listwise_centre_focus": 0.0,  # 0: even shares over the positives (listwise_shares)
    "name_contrast_weight": 0.0,  # maskgrasp.losses_names; needs name_contrast_prompts > 0
    "name_contrast_prompts": 0,  # R other batch prompts scored per row (the model's 2nd decode)
    "match": "stand-in",  # which proposals are positives: maskgrasp.matching.MATCH_RULES
    "quality_weight": 0.0,  # quality_loss; needs model.config.grasp_quality
}


def maskgrasp_losses(
    outputs: dict[str, torch.Tensor],
    batch: dict[str, torch.Tensor],
    stride: int,
    size_reference: float,
    weights: dict[str, float | bool | str] | None = None,
) -> dict[str, torch.Tensor]:
    """L_total = L_grasp + λ_c·L_cor + proposal and presence terms (grasp stage)."""
    w: dict[str, Any] = {**LOSS_DEFAULTS, **(weights or {})}
    gt_grasps = batch["gt_grasps"]
    gt_valid = batch["gt_grasps_valid"] & batch["gt_present"][:, None]
    proposals = proposal_loss(
        outputs["pred_dense"],
        batch["gt_all_grasps"],
        batch["gt_all_grasps_valid"],
        stride,
        size_reference,
    )
    positive, matched = match_proposals(
        outputs["pred_rects"], gt_grasps, gt_valid, rule=str(w["match"])
    )
    grasp = grasp_loss(
        outputs["pred_scores"],
        outputs["pred_rects"],
        gt_grasps,
        positive,
        matched,
        stride,
        size_reference,
        beta=float(w["beta"]),
        listwise_weight=float(w["listwise_weight"]),
        gt_grasps_valid=gt_valid,
        centre_focus=float(w["listwise_centre_focus"]),
    )
    presence = presence_loss(outputs["pred_presence"], batch["gt_present"])
    total = (
        grasp["loss"]
        + float(w["proposal_weight"]) * proposals["loss"]
        + float(w["presence_weight"]) * presence
    )
    extra: dict[str, torch.Tensor] = {}
    if "pred_scores_other_prompts" in outputs and float(w["name_contrast_weight"]) > 0:
        extra["name_contrast"] = name_contrast_loss(
            outputs["pred_scores"],
            outputs["pred_scores_other_prompts"],
            positive,
            outputs["other_prompt_similarity"],
        )
        total = total + float(w["name_contrast_weight"]) * extra["name_contrast"]
    if "pred_quality" in outputs and float(w["quality_weight"]) > 0:
        extra["quality"] = quality_loss(
            outputs["pred_quality"],
            outputs["pred_rects"],
            batch["gt_all_grasps"],
            batch["gt_all_grasps_valid"],
        )
        total = total + float(w["quality_weight"]) * extra["quality"]
    result = {
        "grasp": grasp["loss"],
        "grasp_classification": grasp["classification"],
        "grasp_listwise": grasp["listwise"],
        "grasp_regression": grasp["regression"],
        "proposal_heat": proposals["heat"],
        "proposal_box": proposals["box"],
        "presence": presence,
        "positive_fraction": positive.any(1).float().sum()
        / batch["gt_present"].float().sum().clamp(min=1.0),
        **extra,
    }
    correspondence_weight = float(w["correspondence_weight"])
    if "z_seg" in outputs and correspondence_weight > 0:
        excluded = None
        if w["correspondence_exclude_same_object"]:
            points = outputs["pred_rects"][..., :2].detach()
            ids = (
                instance_ids_from_map(points, batch["gt_instance_ids"])
                if "gt_instance_ids" in batch
                else instance_ids_at(
                    points, batch["gt_instance_masks"], batch["gt_instance_masks_valid"]
                )
            )
            excluded = same_object_pairs(ids)
        correspondence = correspondence_loss(
            outputs["z_vis"],
            outputs["z_seg"],
            float(w["correspondence_margin"]),
            excluded,
        )
        total = total + correspondence_weight * correspondence
        result["correspondence"] = correspondence
    result["loss"] = total
    return result
