"""Training losses of the dense-map baselines (GR-ConvNet's recipe) plus presence BCE.

Targets are rasterised from the TARGET object's ground-truth grasps only (`gt_grasps`), so a
map that lights up a distractor is wrong and the prompt has to pick the object:

* quality map: 1 on each grasp's centre region, 0 elsewhere. As in GR-ConvNet's loader the
  centre region is the grasp rectangle shrunk to a third of its opening along the closing axis,
  with the full jaw size across it;
* cos 2θ, sin 2θ and opening / width_scale (clipped to [0, 1]) on the same pixels, 0 elsewhere;
  where centre regions overlap the later grasp wins, as GR-ConvNet's loader overwrites.

The loss is the sum of four smooth-L1 map losses and the binary cross-entropy of the presence
logit against `gt_present`, weighted by the config's `presence_loss_weight` (0.1). Absent
prompts have no grasps, so their maps are all zero: the model must keep quiet for them.

One deliberate change from GR-ConvNet's recipe (a mean over all pixels): here a target's centre
regions cover ~0.5% of the map, and with that mean the baselines learned the all-zero map
within our budget (300 steps: quality max 0.007, no grasp found on any test prompt). So the
quality loss is class-balanced, the mean over positive pixels plus the mean over negative
pixels, and the cos, sin and width losses are means over positive pixels only (elsewhere they
are undefined). Positives are the pixels of the batch's target regions; a batch without any
(all absent) falls back to the plain mean.

The trainer calls ``model.compute_losses(outputs, batch)`` with the outputs of
``model(image, text_tokens, text_mask)`` and the collated batch; it returns named scalar
losses with the weighted sum under "loss". Run ``python -m maskgrasp.baselines.losses`` to
print a rasterised target for one grasp.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

CENTRE_FRACTION = 1.0 / 3.0


def grasp_target_maps(
    grasps: Tensor, valid: Tensor, size: int, width_scale: float
) -> dict[str, Tensor]:
    """Rasterise grasps [B,G,5] (input pixels, our convention) into four target maps [B,S,S]."""
    batch = grasps.shape[0]
    device, dtype = grasps.device, torch.float32
    rows, columns = torch.meshgrid(
        torch.arange(size, device=device, dtype=dtype),
        torch.arange(size, device=device, dtype=dtype),
        indexing="ij",
    )  # [S,S] each
    targets = {
        name: torch.zeros(batch, size, size, device=device, dtype=dtype)
        for name in ("quality_map", "cos_map", "sin_map", "width_map")
    }
    for index in range(batch):
        sample = grasps[index][valid[index]].to(dtype)  # [G,5]
        if sample.shape[0] == 0:
            continue
        x, y, opening, jaw, angle = sample.unbind(-1)  # [G] each
        cos_a, sin_a = torch.cos(angle), torch.sin(angle)
        offset_x = columns[None] - x[:, None, None]  # [G,S,S]
        offset_y = rows[None] - y[:, None, None]  # [G,S,S]
        # Closing axis (cos a, -sin a) and jaw axis (sin a, cos a) in (column, row) pixels:
        # the convention of maskgrasp.geometry.corners.
        along_closing = offset_x * cos_a[:, None, None] - offset_y * sin_a[:, None, None]
        along_jaw = offset_x * sin_a[:, None, None] + offset_y * cos_a[:, None, None]
        inside = (along_closing.abs() <= (CENTRE_FRACTION * opening / 2)[:, None, None]) & (
            along_jaw.abs() <= (jaw / 2)[:, None, None]
        )  # [G,S,S]
        order = torch.arange(1, sample.shape[0] + 1, device=device, dtype=dtype)
        winner_score, winner = (inside.to(dtype) * order[:, None, None]).max(dim=0)  # [S,S]
        covered = winner_score > 0
        targets["quality_map"][index] = covered.to(dtype)
        targets["cos_map"][index] = torch.where(covered, torch.cos(2 * angle)[winner], 0.0)
        targets["sin_map"][index] = torch.where(covered, torch.sin(2 * angle)[winner], 0.0)
        width_target = (opening / width_scale).clamp(0.0, 1.0)[winner]
        targets["width_map"][index] = torch.where(covered, width_target, 0.0)
    return targets


def balanced_loss(predicted: Tensor, target: Tensor, positive: Tensor) -> Tensor:
    """Smooth-L1, the mean over positive pixels plus the mean over negative pixels."""
    error = F.smooth_l1_loss(predicted, target, reduction="none")  # [B,S,S]
    if not positive.any() or positive.all():
        return error.mean()
    return error[positive].mean() + error[~positive].mean()


def dense_grasp_losses(
    outputs: dict[str, Tensor],
    batch: dict[str, Any],
    width_scale: float,
    presence_weight: float = 1.0,
) -> dict[str, Tensor]:
    """Smooth-L1 map losses against the target's grasps + presence BCE; "loss" is their sum."""
    quality = outputs["quality_map"]
    size = quality.shape[-1]
    grasps = batch["gt_grasps"].to(quality.device)
    valid = batch["gt_grasps_valid"].to(quality.device).bool()
    targets = grasp_target_maps(grasps, valid, size, width_scale)
    positive = targets["quality_map"] > 0.5  # [B,S,S]
    losses = {
        "quality_loss": balanced_loss(outputs["quality_map"], targets["quality_map"], positive)
    }
    for name in ("cos_map", "sin_map", "width_map"):
        error = F.smooth_l1_loss(outputs[name], targets[name], reduction="none")  # [B,S,S]
        losses[name.removesuffix("_map") + "_loss"] = (
            error[positive].mean() if positive.any() else error.mean()
        )
    present = torch.as_tensor(batch["gt_present"], device=quality.device).to(quality.dtype)
    losses["presence_loss"] = F.binary_cross_entropy_with_logits(outputs["pred_presence"], present)
    map_total = sum(value for key, value in losses.items() if key != "presence_loss")
    losses["loss"] = map_total + presence_weight * losses["presence_loss"]  # type: ignore[operator]
    return losses


class DenseGraspLossMixin:
    """The trainer's hook; the config needs `width_scale` and `presence_loss_weight`."""

    config: Any

    def compute_losses(
        self, outputs: dict[str, Tensor], batch: dict[str, Any]
    ) -> dict[str, Tensor]:
        config = self.config
        return dense_grasp_losses(outputs, batch, config.width_scale, config.presence_loss_weight)


if __name__ == "__main__":
    one_grasp = torch.tensor([[[8.0, 8.0, 12.0, 4.0, 0.5]]])
    maps = grasp_target_maps(one_grasp, torch.ones(1, 1, dtype=torch.bool), 16, 8.0)
    print(maps["quality_map"][0].int())
