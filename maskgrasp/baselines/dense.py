"""Shared parts of the dense-map baselines: text pooling, FiLM fusion, presence head, peak decode.

GR-ConvNet, GG-CNN and the CLIP-Fusion-style baseline all predict four maps at input resolution,
as GR-ConvNet does: grasp quality q, cos 2θ, sin 2θ and the opening w (as a fraction of
`width_scale` pixels). This module turns those maps into the ranked rectangles of the model
contract (docs/interfaces.md), inside the graph, so the exported decoder returns `rects`,
`scores` and `presence` like every other model:

* q is smoothed with a fixed Gaussian (σ = 2 px, as GR-ConvNet's post-processing does);
* a pixel is a peak when it equals the max of its (2·min_distance+1)² neighbourhood
  (the max-pool form of skimage's peak_local_max);
* the `num_grasps` best peaks become rectangles (x, y, w, h, angle) with angle = ½·atan2(sin, cos)
  and jaw size h = jaw_ratio · w (GR-ConvNet's evaluation uses h = w/2);
* candidates are ranked by q and scored 10·(q - 0.5), a logit linear in the regressed quality
  (q = 1 → sigmoid 0.993, q = 0 → 0.007; the calibration's temperature refits the scale);
  when a map has fewer peaks than `num_grasps`, the remaining slots repeat the best peak's
  rectangle, scored 100 logits lower.

Import it from the baseline modules; `python -m maskgrasp.baselines.dense` prints a decode of a
synthetic quality map.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Pushes non-peak pixels below every real peak without making them -inf (inf breaks softmax
# calibration downstream and ONNX parity checks).
NON_PEAK_PENALTY = 100.0
# sigmoid(10·(q - 0.5)): 0.007 for q = 0, 0.5 at q = 0.5, 0.993 for q = 1; calibration refits it.
SCORE_SCALE = 10.0
TIE_BREAK_STEP = 1e-15


@dataclass
class DenseDecodeConfig:
    """How dense maps become rectangles (and the loss weight); base of every baseline's config."""

    input_size: int = 224
    num_grasps: int = 32
    peak_min_distance: int = 8
    quality_blur_sigma: float = 2.0
    # Openings are predicted as w / width_scale, width_scale = width_fraction * input_size
    # (GR-ConvNet clips and scales by half the output size).
    width_fraction: float = 0.5
    jaw_ratio: float = 0.5
    # Training only: weight of the presence BCE next to the four map losses. The map losses
    # are means over mostly-empty pixels (~1e-2), so at weight 1 the presence head's gradient
    # would dominate the shared features the grasp maps are learned from.
    presence_loss_weight: float = 0.1

    @property
    def width_scale(self) -> float:
        return self.width_fraction * self.input_size


class FiLM(nn.Module):
    """Feature-wise modulation of a feature map by the pooled prompt: x·(1+γ(t)) + β(t)."""

    def __init__(self, text_dim: int, channels: int) -> None:
        super().__init__()
        output = nn.Linear(channels, 2 * channels)
        # Starts as the identity, so a fresh model behaves like the text-free original.
        nn.init.zeros_(output.weight)
        nn.init.zeros_(output.bias)
        self.to_scale_shift = nn.Sequential(nn.Linear(text_dim, channels), nn.ReLU(), output)

    def forward(self, features: Tensor, sentence: Tensor) -> Tensor:
        scale, shift = self.to_scale_shift(sentence).chunk(2, dim=-1)  # [B,C] each
        return features * (1 + scale[:, :, None, None]) + shift[:, :, None, None]


class PresenceHead(nn.Module):
    """Logit that the prompted object is in the scene, from pooled image features and the prompt."""

    def __init__(self, feature_channels: int, text_dim: int, hidden: int = 128) -> None:
        super().__init__()
        self.image_projection = nn.Linear(feature_channels, hidden)
        self.text_projection = nn.Linear(text_dim, hidden)
        self.classifier = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.output = nn.Linear(hidden, 1)

    def forward(self, features: Tensor, sentence: Tensor) -> Tensor:
        # Max-pooling keeps a small object's evidence from being averaged away.
        pooled = features.amax(dim=(2, 3))  # [B,C]
        joint = self.image_projection(pooled) * self.text_projection(sentence)  # [B,hidden]
        return self.output(self.classifier(joint)).squeeze(-1)  # [B]


class GraspMapHeads(nn.Module):
    """The four 1-channel output convolutions of GR-ConvNet / GG-CNN (q, cos 2θ, sin 2θ, w)."""

    def __init__(self, channels: int, kernel_size: int = 2, dropout: float = 0.0) -> None:
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.quality = nn.Conv2d(channels, 1, kernel_size)
        self.cos = nn.Conv2d(channels, 1, kernel_size)
        self.sin = nn.Conv2d(channels, 1, kernel_size)
        self.width = nn.Conv2d(channels, 1, kernel_size)

    def forward(self, features: Tensor, output_size: int) -> dict[str, Tensor]:
        features = self.dropout(features)
        maps = {
            "quality_map": self.quality(features),
            "cos_map": self.cos(features),
            "sin_map": self.sin(features),
            "width_map": self.width(features),
        }
        if maps["quality_map"].shape[-1] != output_size:
            # Coarse heads (CLIP-Fusion at S/4) and strides that do not divide the input
            # (GG-CNN at 224) resample. align_corners=True because the other mode copies edge
            # pixels, and the plateaus it makes turn the peak test into a coin toss there.
            maps = {
                key: F.interpolate(
                    value, size=(output_size, output_size), mode="bilinear", align_corners=True
                )
                for key, value in maps.items()
            }
        return {key: value.squeeze(1) for key, value in maps.items()}  # [B,S,S] each


def gaussian_kernel(sigma: float) -> Tensor:
    """Normalised 2-D Gaussian [1,1,k,k] with k = 2·ceil(2σ)+1 (scipy's truncate=2 footprint)."""
    radius = max(1, math.ceil(2 * sigma))
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float32)
    profile = torch.exp(-(offsets**2) / (2 * sigma**2))
    kernel = profile[:, None] * profile[None, :]
    return (kernel / kernel.sum())[None, None]


class DenseMapModel:
    """The contract's decode/forward for a model with dense maps decoded at their peaks.

    A subclass provides `encode_image`, `decode_maps` (maps + presence) and `peaks`.
    """

    # Training may run a subclass's convolutional trunk in bf16 (`train.precision`, set by
    # maskgrasp.fastpath.numerics): AMX makes GR-ConvNet's full-resolution convolutions ~3x
    # faster on this CPU. The map heads and the presence head stay fp32, as MaskGrasp's dense
    # predictions do. None (inference, export) = plain fp32.
    # (maskgrasp.model.proposal_head.trunk_autocast applies it.)
    trunk_dtype: torch.dtype | None = None

    encode_image: Callable[[Tensor], dict[str, Tensor]]
    decode_maps: Callable[[dict[str, Tensor], Tensor, Tensor], dict[str, Tensor]]
    peaks: Callable[[dict[str, Tensor]], dict[str, Tensor]]

    def decode(
        self, image_features: dict[str, Tensor], text_tokens: Tensor, text_mask: Tensor
    ) -> dict[str, Tensor]:
        maps = self.decode_maps(image_features, text_tokens, text_mask)
        return {"pred_presence": maps["pred_presence"], **self.peaks(maps)}

    def forward(self, image: Tensor, text_tokens: Tensor, text_mask: Tensor) -> dict[str, Tensor]:
        maps = self.decode_maps(self.encode_image(image), text_tokens, text_mask)
        return {**maps, **self.peaks(maps)}


def print_demo(model: nn.Module) -> None:
    """The baselines' `python -m` check: parameter count and output shapes of one forward."""
    model.eval()
    print("parameters", sum(p.numel() for p in model.parameters()))
    with torch.inference_mode():
        outputs = model(torch.randn(1, 3, 224, 224), torch.randn(1, 6, 384), torch.ones(1, 6))
    print({key: tuple(value.shape) for key, value in outputs.items()})


class PeakDecoder(nn.Module):
    """Dense maps [B,S,S] → ranked rectangles [B,M,5], logits [B,M] and an attention map."""

    def __init__(self, config: DenseDecodeConfig) -> None:
        super().__init__()
        self.config = config
        # Not persistent: it is rebuilt from the config, so checkpoints hold only learned weights.
        self.blur: Tensor
        self.register_buffer("blur", gaussian_kernel(config.quality_blur_sigma), persistent=False)

    def forward(self, maps: dict[str, Tensor]) -> dict[str, Tensor]:
        config = self.config
        quality = maps["quality_map"].unsqueeze(1)  # [B,1,S,S]
        batch, _, height, width = quality.shape
        padding = self.blur.shape[-1] // 2
        smoothed = F.conv2d(F.pad(quality, [padding] * 4, mode="replicate"), self.blur)
        window, reach = 2 * config.peak_min_distance + 1, config.peak_min_distance
        # The square max is the column max of the row max: same result, ~4× cheaper on CPU.
        row_max = F.max_pool2d(smoothed, (1, window), stride=1, padding=(0, reach))
        neighbourhood_max = F.max_pool2d(row_max, (window, 1), stride=1, padding=(reach, 0))
        is_peak = smoothed >= neighbourhood_max

        # Exact ties remain where a map is flat (edge pixels, saturated activations); torch and
        # onnxruntime break them differently, so a float64 offset far below float32 resolution
        # makes the lower pixel index win.
        penalty = torch.where(is_peak, 0.0, NON_PEAK_PENALTY)
        ranked = (smoothed - penalty).reshape(batch, height * width).to(torch.float64)  # [B,S*S]
        pixel_order = torch.arange(height * width, device=ranked.device, dtype=torch.float64)
        ranked = ranked - pixel_order * TIE_BREAK_STEP
        _, flat_index = torch.topk(ranked, config.num_grasps, dim=1)  # [B,M]
        # Slots left over when a map has fewer than M peaks repeat the best peak: non-peak
        # pixels are near-ties of their neighbours, so which ones fill in would depend on
        # rounding, and they are not grasps anyone should take.
        filler = penalty.reshape(batch, height * width).gather(1, flat_index) > 0  # [B,M]
        flat_index = torch.where(filler, flat_index[:, :1], flat_index)
        quality_at_peaks = smoothed.reshape(batch, height * width).gather(1, flat_index)  # [B,M]
        # A linear logit: q is regressed, not squashed, and often leaves [0, 1]; a clamped
        # logit would tie every saturated peak and lose the ranking the model made.
        scores = (
            SCORE_SCALE * (quality_at_peaks - 0.5) - filler.to(smoothed.dtype) * NON_PEAK_PENALTY
        )

        def at_peaks(name: str) -> Tensor:
            return maps[name].reshape(batch, height * width).gather(1, flat_index)  # [B,M]

        rows = torch.div(flat_index, width, rounding_mode="floor")
        columns = flat_index - rows * width
        angle = 0.5 * torch.atan2(at_peaks("sin_map"), at_peaks("cos_map"))
        # atan2 gives (-π, π]; the contract wants [-π/2, π/2), so π/2 itself turns into -π/2.
        angle = torch.where(angle >= math.pi / 2, angle - math.pi, angle)
        opening = at_peaks("width_map").clamp(min=0.0) * config.width_scale
        rects = torch.stack(
            [
                columns.to(angle.dtype),
                rows.to(angle.dtype),
                opening,
                opening * config.jaw_ratio,
                angle,
            ],
            dim=-1,
        )  # [B,M,5]
        # A coarse 0..1 picture of where the prompt sends the gripper, for the figure/service.
        attention = F.avg_pool2d(smoothed.clamp(0.0, 1.0), 4).squeeze(1)  # [B,S/4,S/4]
        return {"pred_rects": rects, "pred_scores": scores, "pred_attention": attention}


if __name__ == "__main__":
    size = 64
    grid_y, grid_x = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    blob = torch.exp(-((grid_x - 40.0) ** 2 + (grid_y - 20.0) ** 2) / 30.0)
    demo_maps = {
        "quality_map": blob[None],
        "cos_map": torch.zeros(1, size, size),
        "sin_map": torch.ones(1, size, size),
        "width_map": torch.full((1, size, size), 0.25),
    }
    decoder = PeakDecoder(DenseDecodeConfig(input_size=size, num_grasps=3))
    decoded = decoder(demo_maps)
    print("rects", decoded["pred_rects"][0])
    print("scores", decoded["pred_scores"][0])
