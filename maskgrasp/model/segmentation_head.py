"""Class-agnostic instance segmentation head: the segmentation extractor's F^seg.

From the backbone's stride-8/16/32 maps it builds the segmentation features F^seg
[B,Cs,S/8,S/8] and predicts from them a foreground logit and a per-pixel instance
embedding (trained with a pull/push loss in the segmentation pre-training stage,
see maskgrasp/losses.py). In the grasp stage it is frozen with the backbone.

    python -m pytest tests/test_model_forward.py
"""

from __future__ import annotations

import torch
from torch import nn

from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.proposal_head import FeaturePyramidNeck

SEGMENTATION_STRIDE = 8  # F^seg has one cell per 8 input pixels


class SegmentationHead(nn.Module):
    def __init__(self, config: MaskGraspConfig, tap_channels: tuple[int, int, int, int]):
        super().__init__()
        self.neck = FeaturePyramidNeck(tap_channels[1:], config.segmentation_channels)  # type: ignore[arg-type]
        self.foreground = nn.Conv2d(config.segmentation_channels, 1, 1)
        self.embedding = nn.Conv2d(config.segmentation_channels, config.instance_embedding_dim, 1)

    def features(self, taps: list[torch.Tensor]) -> torch.Tensor:
        _, c8, c16, c32 = taps
        return self.neck(c8, c16, c32)  # F^seg [B,Cs,S/8,S/8]

    def predict(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """F^seg -> foreground logits [B,S/8,S/8] and instance embeddings [B,E,S/8,S/8]."""
        return self.foreground(features).squeeze(1), self.embedding(features)

    def forward(self, taps: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        features = self.features(taps)
        foreground_logits, embeddings = self.predict(features)
        return features, foreground_logits, embeddings
