"""The grasping module: fuses z^text with z^vis (and z^seg) into one score per proposal.

Two MLPs, as in the paper: the first fuses each proposal's tokens with the pooled
prompt (concatenation plus an element-wise product, so a proposal can match the
prompt directly), the second projects to a language-conditioned logit. Between them,
`context_layers` self-attention layers let proposals compare with each other ("the
left cup"). A presence logit per (image, prompt) comes from the pooled prompt and the
strongest fused proposal.

    python -m pytest tests/test_model_forward.py
"""

from __future__ import annotations

import torch
from torch import nn

from maskgrasp.model.attention import AttentionBlock


class FeedForwardBlock(nn.Module):
    """LayerNorm(MLP(x) + x)."""

    def __init__(self, dim: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.mlp(x) + x)


def masked_mean(tokens: torch.Tensor, padding: torch.Tensor) -> torch.Tensor:
    """Mean of tokens [B,K,d] over the real (not padding [B,K]) positions -> [B,d]."""
    weights = (~padding).to(tokens.dtype).unsqueeze(-1)  # [B,K,1]
    return (tokens * weights).sum(1) / weights.sum(1).clamp(min=1.0)


class ScoringHead(nn.Module):
    def __init__(
        self,
        dim: int,
        num_heads: int,
        use_segmentation: bool,
        context_layers: int,
        dropout: float = 0.0,
    ):
        super().__init__()
        streams = 2 if use_segmentation else 1
        self.text_gate = nn.Linear(dim, dim)
        self.fuse = nn.Sequential(
            nn.Linear(2 * streams * dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim)
        )
        self.fuse_norm = nn.LayerNorm(dim)
        self.context_attention = nn.ModuleList(
            AttentionBlock(dim, num_heads, dropout) for _ in range(context_layers)
        )
        self.context_feed_forward = nn.ModuleList(
            FeedForwardBlock(dim, 2 * dim, dropout) for _ in range(context_layers)
        )
        self.score = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 1))
        self.presence = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU(), nn.Linear(dim, 1))

    def forward(
        self,
        z_text: torch.Tensor,
        text_padding: torch.Tensor,
        z_vis: torch.Tensor,
        z_seg: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (scores [B,M] logits, presence [B] logit)."""
        prompt = masked_mean(z_text, text_padding)  # [B,d]
        gate = self.text_gate(prompt).unsqueeze(1)  # [B,1,d]
        streams = [z_vis, z_vis * gate]
        if z_seg is not None:
            streams += [z_seg, z_seg * gate]
        fused = self.fuse_norm(self.fuse(torch.cat(streams, dim=-1)))  # [B,M,d]
        for attention, feed_forward in zip(
            self.context_attention, self.context_feed_forward, strict=True
        ):
            fused = feed_forward(attention(fused, fused, fused))
        scores = self.score(fused).squeeze(-1)  # [B,M]
        strongest = fused.max(dim=1).values  # [B,d]
        presence = self.presence(torch.cat([strongest, prompt], dim=-1)).squeeze(-1)  # [B]
        return scores, presence
