"""GG-CNN + text: Morrison et al.'s small fully convolutional grasp network with a FiLM-fused prompt.

The visual part is the original GG-CNN (RGB input): convs 9×9/3 → 32, 5×5/2 → 16, 3×3/2 → 8,
mirrored transposed convs back up, and four 2×2 output convs (quality, cos 2θ, sin 2θ, opening),
about 62k parameters. Its strides (3·2·2) do not divide 224, so the maps are bilinearly
resampled to the input size before decoding (GG-CNN was built for 300×300). The sentence
embedding modulates the 8-channel bottleneck with FiLM, the same fusion as GR-ConvNet + text;
the bottleneck's narrowness is the original's and the reason this baseline is weak.

Split for export: `encode_image` runs the three encoder convs; `decode` fuses the prompt, runs
the transposed convs and turns the maps into ranked rectangles (maskgrasp.baselines.dense).

Run ``python -m maskgrasp.baselines.ggcnn`` for a parameter count and one forward.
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
from maskgrasp.text import pool_text


@dataclass
class GGCNNTextConfig(DenseDecodeConfig):
    filter_sizes: tuple[int, int, int] = (32, 16, 8)
    text_dim: int = 384


class GGCNNText(DenseGraspLossMixin, DenseMapModel, nn.Module):
    """GG-CNN with the prompt fused at the bottleneck; the model contract of docs/interfaces.md."""

    def __init__(self, config: GGCNNTextConfig) -> None:
        super().__init__()
        self.config = config
        first, second, third = config.filter_sizes
        self.encoder = nn.Sequential(
            nn.Conv2d(3, first, 9, stride=3, padding=3),
            nn.ReLU(),
            nn.Conv2d(first, second, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(second, third, 3, stride=2, padding=1),
            nn.ReLU(),
        )
        self.film = FiLM(config.text_dim, third)
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(third, third, 3, stride=2, padding=1, output_padding=1),
            nn.ReLU(),
            nn.ConvTranspose2d(third, second, 5, stride=2, padding=2, output_padding=1),
            nn.ReLU(),
            nn.ConvTranspose2d(second, first, 9, stride=3, padding=3, output_padding=1),
            nn.ReLU(),
        )
        self.heads = GraspMapHeads(first, kernel_size=2)
        self.presence = PresenceHead(third, config.text_dim, hidden=64)
        self.peaks = PeakDecoder(config)

    def encode_image(self, image: Tensor) -> dict[str, Tensor]:
        return {"bottleneck": self.encoder(image)}  # [B,8,~S/12,~S/12]

    def decode_maps(
        self, image_features: dict[str, Tensor], text_tokens: Tensor, text_mask: Tensor
    ) -> dict[str, Tensor]:
        """Dense maps and presence; `decode` adds the rectangles, training uses the maps."""
        sentence = pool_text(text_tokens, text_mask)  # [B,D]
        fused = self.film(image_features["bottleneck"], sentence)
        maps = self.heads(self.decoder(fused), self.config.input_size)
        maps["pred_presence"] = self.presence(fused, sentence)
        return maps


if __name__ == "__main__":
    print_demo(GGCNNText(GGCNNTextConfig()))
