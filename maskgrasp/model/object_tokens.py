"""Object tokens: each proposal reads its whole object through the predicted instance mask.

A grasp rectangle is a few input pixels wide, so the features sampled inside it (maskgrasp.
model.roi) see a strip across the object's edge, not the object: its colour, its size and where
it sits, which "the red one", "the large bowl" and "the cup on the left" ask about, live in the
mask around it. The frozen segmentation head predicts for every stride-8 cell a foreground
logit and an instance embedding, trained so that an object's cells lie within the pull margin
of their centre and two objects' centres at least twice the push margin apart
(maskgrasp.losses.segmentation_loss). A proposal's object is the soft set of foreground cells
whose embedding lies near the embedding under the proposal's centre; its token is the mean of
the stride-8 features over that set, with the set's size and centroid.

    python -m pytest tests/test_object_tokens.py
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from maskgrasp.model.proposal_head import cell_centres
from maskgrasp.model.roi import sample_points

# Halfway between the farthest a cell of the same object should lie from its centre (the pull
# margin, 0.5) and the nearest a cell of another object should (2 x 1.5 push - 0.5 pull).
MEMBERSHIP_RADIUS = 1.5
MEMBERSHIP_SHARPNESS = 4.0
OBJECT_GEOMETRY = 3  # log area in cells, centroid x and y over the map's width and height


def object_weights(
    foreground_logits: torch.Tensor,
    embeddings: torch.Tensor,
    centres: torch.Tensor,
    stride: int,
) -> torch.Tensor:
    """Foreground logits [B,H,W], instance embeddings [B,E,H,W] and proposal centres [B,M,2]
    in input pixels -> each proposal's soft object mask over the cells, [B,M,H*W] in 0..1."""
    at_centre = sample_points(embeddings, centres.unsqueeze(2), stride)  # [B,E,M,1]
    at_centre = at_centre.squeeze(-1).transpose(1, 2)  # [B,M,E]
    cells = embeddings.flatten(2)  # [B,E,H*W]
    squared = (
        (at_centre * at_centre).sum(-1, keepdim=True)
        - 2.0 * torch.bmm(at_centre, cells)
        + (cells * cells).sum(1, keepdim=True)
    )  # [B,M,H*W]
    distance = squared.clamp(min=1e-12).sqrt()
    membership = torch.sigmoid(MEMBERSHIP_SHARPNESS * (MEMBERSHIP_RADIUS - distance))
    foreground = torch.sigmoid(foreground_logits).flatten(1).unsqueeze(1)  # [B,1,H*W]
    return membership * foreground


def pool_objects(features: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Stride-8 features [B,C,H,W] averaged under soft object masks [B,M,H*W], with each
    mask's log area and centroid -> [B,M,C+3]."""
    height, width = features.shape[-2:]
    mass = weights.sum(-1, keepdim=True)  # [B,M,1]
    safe_mass = mass.clamp(min=1e-3)
    mean = torch.bmm(weights, features.flatten(2).transpose(1, 2)) / safe_mass  # [B,M,C]
    centres = cell_centres(height, width, 1, features).reshape(2, 1, 1, height * width)
    centroid = (weights * centres).sum(-1, keepdim=True) / safe_mass  # [2,B,M,1] in cells
    centroid_x, centroid_y = centroid[0] / width, centroid[1] / height  # [B,M,1] each
    return torch.cat([mean, torch.log1p(mass), centroid_x, centroid_y], dim=-1)  # [B,M,C+3]


class ObjectTokens(nn.Module):
    """Proposals + stride-8 maps -> one object token per proposal [B,M,d], added to F^vis.

    What is pooled: F^seg, the backbone's stride-4 tap (averaged to stride 8: it still carries
    the colours) and stride-8 tap, and the proposal head's learned stride-4 features (averaged
    likewise), the only learned map among them."""

    def __init__(self, pooled_channels: int, dim: int):
        super().__init__()
        self.projection = nn.Sequential(
            nn.Linear(pooled_channels + OBJECT_GEOMETRY, dim), nn.GELU(), nn.Linear(dim, dim)
        )

    def forward(
        self,
        maps: list[torch.Tensor],
        foreground_logits: torch.Tensor,
        embeddings: torch.Tensor,
        centres: torch.Tensor,
        stride: int,
    ) -> torch.Tensor:
        """maps: feature maps at stride `stride` or `stride`/2, [B,Ci,.,.] each."""
        height, width = embeddings.shape[-2:]
        at_stride = [
            m if m.shape[-2:] == (height, width) else F.avg_pool2d(m, kernel_size=2) for m in maps
        ]  # each [B,Ci,H,W]
        features = torch.cat(at_stride, dim=1)  # [B,C,H,W]
        weights = object_weights(foreground_logits, embeddings, centres, stride)  # [B,M,H*W]
        return self.projection(pool_objects(features, weights))  # [B,M,d]
