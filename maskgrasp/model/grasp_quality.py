"""Grasp quality: a prompt-free logit per proposal, "does this rectangle grasp what it lies on".

The scorer's loss labels a proposal by the target's grasps only, so it learns grasp geometry
from a few positives a prompt, and on the benchmark the right object's best grasp is often
ranked just below a failing one beside it. This head reads each proposal's vision token F^vis
(no text) and is taught by every object's grasps (maskgrasp.losses.quality_loss); the final
score is the scorer's logit + log σ(q), i.e. p(target grasp) ∝ p(the object is meant) ·
p(the rectangle is a good grasp). The head lives in the decoder graph, so the exported interface
is unchanged (config.grasp_quality).

    python -m pytest tests/test_grasp_quality.py
"""

from __future__ import annotations

import torch
from torch import nn


class GraspQuality(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 1))

    def forward(self, vision_tokens: torch.Tensor) -> torch.Tensor:
        """F^vis [B,M,d] -> quality logits [B,M]."""
        return self.mlp(vision_tokens).squeeze(-1)  # [B,M]
