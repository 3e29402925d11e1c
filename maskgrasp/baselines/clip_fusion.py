"""CLIP-Fusion-style baseline: image tokens cross-attend to the prompt, then a dense grasp head.

After Xu et al.'s CLIP-Fusion (joint vision-language grasping), rebuilt with our parts: the
visual encoder is the ImageNet MobileNetV2 of maskgrasp.model.backbone (standing in for CLIP's
visual tower, and trained here, not frozen), the text is our frozen encoder's token embeddings.

* encode_image: MobileNetV2 maps at strides 8/16/32; the stride-32 map is upsampled onto the
  stride-16 grid and both are projected to d-dimensional tokens (S/16 × S/16 of them) with a
  depthwise-conv positional encoding (size-agnostic, unlike a learned table);
* decode: `fusion_layers` pre-norm blocks, each image tokens → text tokens cross-attention
  (padding masked), token self-attention and an MLP; a presence logit from the pooled fused
  tokens and the sentence; a small upsampling decoder with the stride-8 skip gives the four
  GR-ConvNet maps at S/4, bilinearly resized to S and decoded into ranked rectangles
  (maskgrasp.baselines.dense).

Run ``python -m maskgrasp.baselines.clip_fusion`` for a parameter count and one forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maskgrasp.baselines.dense import (
    DenseDecodeConfig,
    DenseMapModel,
    GraspMapHeads,
    PeakDecoder,
    PresenceHead,
    print_demo,
)
from maskgrasp.baselines.losses import DenseGraspLossMixin
from maskgrasp.model.backbone import TAP_CHANNELS, Backbone
from maskgrasp.text import pool_text


@dataclass
class CLIPFusionConfig(DenseDecodeConfig):
    pretrained_backbone: bool = True
    model_dim: int = 256
    num_heads: int = 8
    fusion_layers: int = 2
    mlp_ratio: int = 4
    decoder_channels: int = 64
    dropout: float = 0.0
    text_dim: int = 384


class FusionBlock(nn.Module):
    """Pre-norm transformer block: cross-attention to the text, self-attention, MLP."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: int, dropout: float) -> None:
        super().__init__()
        self.norm_cross = nn.LayerNorm(dim)
        self.cross_attention = nn.MultiheadAttention(dim, num_heads, dropout, batch_first=True)
        self.norm_self = nn.LayerNorm(dim)
        self.self_attention = nn.MultiheadAttention(dim, num_heads, dropout, batch_first=True)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim)
        )

    def forward(self, tokens: Tensor, text: Tensor, text_padding: Tensor) -> Tensor:
        query = self.norm_cross(tokens)
        attended, _ = self.cross_attention(
            query, text, text, key_padding_mask=text_padding, need_weights=False
        )
        tokens = tokens + attended
        normed = self.norm_self(tokens)
        attended, _ = self.self_attention(normed, normed, normed, need_weights=False)
        tokens = tokens + attended
        return tokens + self.mlp(self.norm_mlp(tokens))


def conv_bn_relu(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(),
    )


class CLIPFusion(DenseGraspLossMixin, DenseMapModel, nn.Module):
    """Cross-attention fusion of image tokens and text tokens; the docs/interfaces.md contract."""

    def __init__(self, config: CLIPFusionConfig) -> None:
        super().__init__()
        self.config = config
        dim = config.model_dim
        # The backbone's last three taps are strides 8, 16 and 32 (it may tap finer ones too).
        channels_8, channels_16, channels_32 = TAP_CHANNELS[-3:]
        self.backbone = Backbone(pretrained=config.pretrained_backbone)
        self.token_projection = nn.Conv2d(channels_16 + channels_32, dim, 1)
        self.position_encoding = nn.Conv2d(dim, dim, 3, padding=1, groups=dim)
        self.text_projection = nn.Linear(config.text_dim, dim)
        self.fusion = nn.ModuleList(
            [
                FusionBlock(dim, config.num_heads, config.mlp_ratio, config.dropout)
                for _ in range(config.fusion_layers)
            ]
        )
        self.norm_out = nn.LayerNorm(dim)
        decoder_channels = config.decoder_channels
        self.up_to_8 = conv_bn_relu(dim + channels_8, decoder_channels)
        self.up_to_4 = conv_bn_relu(decoder_channels, decoder_channels)
        self.heads = GraspMapHeads(decoder_channels, kernel_size=1)
        self.presence = PresenceHead(dim, config.text_dim)
        self.peaks = PeakDecoder(config)

    def encode_image(self, image: Tensor) -> dict[str, Tensor]:
        stride_8, stride_16, stride_32 = list(self.backbone(image))[-3:]
        coarse = F.interpolate(stride_32, size=stride_16.shape[-2:], mode="nearest")
        grid = self.token_projection(torch.cat([stride_16, coarse], dim=1))  # [B,d,S/16,S/16]
        grid = grid + self.position_encoding(grid)
        return {"tokens_16": grid, "skip_8": stride_8}

    def decode_maps(
        self, image_features: dict[str, Tensor], text_tokens: Tensor, text_mask: Tensor
    ) -> dict[str, Tensor]:
        """Dense maps and presence; `decode` adds the rectangles, training uses the maps."""
        grid = image_features["tokens_16"]
        batch, dim, height, width = grid.shape
        tokens = grid.flatten(2).transpose(1, 2)  # [B,H*W,d]
        text = self.text_projection(text_tokens)  # [B,K,d]
        text_padding = text_mask <= 0  # [B,K], True where padded
        for block in self.fusion:
            tokens = block(tokens, text, text_padding)
        tokens = self.norm_out(tokens)
        fused = tokens.transpose(1, 2).reshape(batch, dim, height, width)  # [B,d,S/16,S/16]

        skip = image_features["skip_8"]
        upsampled = F.interpolate(fused, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        features = self.up_to_8(torch.cat([upsampled, skip], dim=1))  # [B,c,S/8,S/8]
        features = F.interpolate(features, scale_factor=2.0, mode="bilinear", align_corners=False)
        features = self.up_to_4(features)  # [B,c,S/4,S/4]
        maps = self.heads(features, self.config.input_size)
        maps["pred_presence"] = self.presence(fused, pool_text(text_tokens, text_mask))
        return maps


if __name__ == "__main__":
    print_demo(CLIPFusion(CLIPFusionConfig()))
