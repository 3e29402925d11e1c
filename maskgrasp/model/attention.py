"""Mask-guided attention: the paper's three multi-head attention blocks.

A coherent reading of the paper's equations (shapes in docs/architecture.md):

    z^text = LN(MHA(Q=F^text, K=V=F^text) + F^text)           [B,K,d]
    z^vis  = LN(MHA(Q=F^vis,  K=V=z^text) + F^vis)            [B,M,d]
    z^seg  = LN(MHA(Q=F^vis,  K=V=F^seg)  + F^seg)            [B,M,d]

so z^vis_m and z^seg_m belong to the same proposal m (the correspondence loss pairs them).

    python -m pytest tests/test_model_forward.py
"""

from __future__ import annotations

import torch
from torch import nn


class AttentionBlock(nn.Module):
    """LayerNorm(MultiHeadAttention(query, context) + residual)."""

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        self.attention = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.norm = nn.LayerNorm(dim)

    def forward(
        self,
        query: torch.Tensor,
        context: torch.Tensor,
        residual: torch.Tensor,
        context_padding: torch.Tensor | None = None,
    ) -> torch.Tensor:
        attended, _ = self.attention(
            query, context, context, key_padding_mask=context_padding, need_weights=False
        )
        return self.norm(attended + residual)


class MaskGuidedAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int, use_segmentation: bool, dropout: float = 0.0):
        super().__init__()
        self.text_self = AttentionBlock(dim, num_heads, dropout)
        self.text_to_vision = AttentionBlock(dim, num_heads, dropout)
        self.vision_to_segmentation = (
            AttentionBlock(dim, num_heads, dropout) if use_segmentation else None
        )

    def forward(
        self,
        text_tokens: torch.Tensor,
        text_padding: torch.Tensor,
        vision_tokens: torch.Tensor,
        segmentation_tokens: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """F^text [B,K,d] (+ padding [B,K], True = pad), F^vis [B,M,d], F^seg [B,M,d]."""
        z_text = self.text_self(text_tokens, text_tokens, text_tokens, text_padding)
        z_vis = self.text_to_vision(vision_tokens, z_text, vision_tokens, text_padding)
        z_seg = None
        if self.vision_to_segmentation is not None and segmentation_tokens is not None:
            z_seg = self.vision_to_segmentation(
                vision_tokens, segmentation_tokens, segmentation_tokens
            )
        return z_text, z_vis, z_seg
