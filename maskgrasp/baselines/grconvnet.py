"""GR-ConvNet + text: Kumra et al.'s generative residual grasp network with a FiLM-fused prompt.

The visual part is GR-ConvNet ("grconvnet3", RGB input, channel size 32): a 9×9 conv and two
stride-2 convs down to a 128-channel bottleneck at S/4, five residual blocks, three transposed
convs back to S and four 2×2 output convs (quality, cos 2θ, sin 2θ, opening), about 1.9M
parameters. The frozen sentence embedding (masked mean of the text tokens) modulates the
bottleneck with FiLM before the residual blocks, so the residual blocks and the decoder can act
on the prompt. Unlike the public "+CLIP" versions, whose visual encoder receives no gradient, the
whole visual network here trains.

Split for export: `encode_image` runs the three encoder convs (no text); `decode` fuses the
prompt and runs the rest, then turns the maps into ranked rectangles (maskgrasp.baselines.dense).

Run ``python -m maskgrasp.baselines.grconvnet`` for a parameter count and one forward.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from maskgrasp.baselines.dense import (
    DenseDecodeConfig,
    DenseMapModel,
    FiLM,
    GraspMapHeads,
    PeakDecoder,
    PresenceHead,
    print_demo,
)
from maskgrasp.baselines.losses import DenseGraspLossMixin
from maskgrasp.model.proposal_head import trunk_autocast
from maskgrasp.text import pool_text


@dataclass
class GRConvNetTextConfig(DenseDecodeConfig):
    channel_size: int = 32
    num_residual_blocks: int = 5
    dropout: float = 0.1
    text_dim: int = 384


class ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: Tensor) -> Tensor:
        residual = nn.functional.relu(self.bn1(self.conv1(x)))
        return x + self.bn2(self.conv2(residual))


def conv_bn(
    in_channels: int, out_channels: int, kernel: int, stride: int, padding: int
) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=padding),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(),
    )


def deconv_bn(
    in_channels: int, out_channels: int, kernel: int, stride: int, padding: int, output_padding: int
) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose2d(
            in_channels, out_channels, kernel, stride, padding, output_padding=output_padding
        ),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(),
    )


class GRConvNetText(DenseGraspLossMixin, DenseMapModel, nn.Module):
    """GR-ConvNet with the prompt fused at the bottleneck; the model contract of docs/interfaces.md."""

    def __init__(self, config: GRConvNetTextConfig) -> None:
        super().__init__()
        self.config = config
        channels = config.channel_size
        bottleneck = 4 * channels
        # Encoder: S → S/2 → S/4, exactly GR-ConvNet's three convs.
        self.encoder = nn.Sequential(
            conv_bn(3, channels, 9, stride=1, padding=4),
            conv_bn(channels, 2 * channels, 4, stride=2, padding=1),
            conv_bn(2 * channels, bottleneck, 4, stride=2, padding=1),
        )
        self.film = FiLM(config.text_dim, bottleneck)
        self.residual_blocks = nn.Sequential(
            *[ResidualBlock(bottleneck) for _ in range(config.num_residual_blocks)]
        )
        # GR-ConvNet's decoder: S/4 → S/2+1 → S+1 → S+1, and the 2×2 heads bring it back to S.
        self.decoder = nn.Sequential(
            deconv_bn(bottleneck, 2 * channels, 4, stride=2, padding=1, output_padding=1),
            deconv_bn(2 * channels, channels, 4, stride=2, padding=2, output_padding=1),
            nn.ConvTranspose2d(channels, channels, 9, stride=1, padding=4),
        )
        self.heads = GraspMapHeads(channels, kernel_size=2, dropout=config.dropout)
        self.presence = PresenceHead(bottleneck, config.text_dim)
        self.peaks = PeakDecoder(config)

    def encode_image(self, image: Tensor) -> dict[str, Tensor]:
        with trunk_autocast(self.trunk_dtype, image):
            return {"bottleneck": self.encoder(image)}  # [B,4C,S/4,S/4]

    def decode_maps(
        self, image_features: dict[str, Tensor], text_tokens: Tensor, text_mask: Tensor
    ) -> dict[str, Tensor]:
        """Dense maps and presence; `decode` adds the rectangles, training uses the maps."""
        sentence = pool_text(text_tokens, text_mask)  # [B,D]
        bottleneck = image_features["bottleneck"]
        with trunk_autocast(self.trunk_dtype, bottleneck):
            features = self.residual_blocks(self.film(bottleneck, sentence))
            decoded = self.decoder(features)
        maps = self.heads(decoded.float(), self.config.input_size)
        maps["pred_presence"] = self.presence(features.float(), sentence)
        return maps


if __name__ == "__main__":
    print_demo(GRConvNetText(GRConvNetTextConfig()))
