"""Grasp region proposal head: dense graspability + rotated-rectangle regression.

At every cell (stride 4 by default: the benchmark's grasps are only ~12 x 5 pixels at 224)
the head predicts a graspability logit and a rectangle (centre offset in cells, log w and
log h relative to `size_reference`, sin 2θ, cos 2θ). `select_proposals` keeps the top-M
local peaks in-graph (a 3x3 max-pool peak test plus top-k: unlike NMS it exports to ONNX).
Rectangles follow docs/interfaces.md: (x, y, w, h, angle_rad), input pixels, angle
counter-clockwise as displayed.

    python -m pytest tests/test_model_forward.py
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from maskgrasp.model.config import MaskGraspConfig

# Channel order of the dense prediction map.
GRASPABILITY, OFFSET_X, OFFSET_Y, LOG_W, LOG_H, SIN_2T, COS_2T = range(7)
DENSE_CHANNELS = 7


class ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int = 3):
        super().__init__(
            nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )


class SeparableBlock(nn.Sequential):
    """Depthwise 3x3 + pointwise 1x1: a cheap 3x3 at high resolution."""

    def __init__(self, channels: int):
        super().__init__(
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )


class FeaturePyramidNeck(nn.Module):
    """Top-down fusion of the stride-8/16/32 maps into one stride-8 map."""

    def __init__(self, tap_channels: tuple[int, int, int], channels: int, depth: int = 2):
        super().__init__()
        self.laterals = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in tap_channels)
        self.smooth = nn.Sequential(*(ConvBlock(channels, channels) for _ in range(depth)))

    def forward(self, c8: torch.Tensor, c16: torch.Tensor, c32: torch.Tensor) -> torch.Tensor:
        p32 = self.laterals[2](c32)
        p16 = self.laterals[1](c16) + F.interpolate(p32, size=c16.shape[-2:], mode="nearest")
        p8 = self.laterals[0](c8) + F.interpolate(p16, size=c8.shape[-2:], mode="nearest")
        return self.smooth(p8)  # [B,C,S/8,S/8]


class ProposalHead(nn.Module):
    def __init__(self, config: MaskGraspConfig, tap_channels: tuple[int, int, int, int]):
        super().__init__()
        assert config.feature_stride in (4, 8), "the proposal head works at stride 4 or 8"
        self.config = config
        channels = config.proposal_channels
        self.neck = FeaturePyramidNeck(tap_channels[1:], channels)  # type: ignore[arg-type]
        self.stride_4 = (
            nn.ModuleDict(
                {
                    "lateral": nn.Conv2d(tap_channels[0], channels, 1),
                    "refine": SeparableBlock(channels),
                }
            )
            if config.feature_stride == 4
            else None
        )
        self.predict = nn.Conv2d(channels, DENSE_CHANNELS, 1)
        # Start with a low graspability prior (focal-loss practice) and unit-size rectangles.
        nn.init.normal_(self.predict.weight, std=0.01)
        bias = self.predict.bias
        assert bias is not None
        with torch.no_grad():
            bias.zero_()
            bias[GRASPABILITY] = -4.0

    def forward(self, taps: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        c4, c8, c16, c32 = taps
        features = self.neck(c8, c16, c32)  # [B,Cp,S/8,S/8]
        if self.stride_4 is not None:
            upsampled = F.interpolate(features, size=c4.shape[-2:], mode="nearest")
            features = self.stride_4["refine"](self.stride_4["lateral"](c4) + upsampled)
        dense = self.predict(features)  # [B,7,Hf,Wf]
        return features, dense


def cell_centres(height: int, width: int, stride: int, like: torch.Tensor) -> torch.Tensor:
    """Pixel centres of the cells: [2,Hf,Wf] (x, y)."""
    ys = (torch.arange(height, device=like.device, dtype=like.dtype) + 0.5) * stride
    xs = (torch.arange(width, device=like.device, dtype=like.dtype) + 0.5) * stride
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([grid_x, grid_y])


def decode_dense_rects(dense: torch.Tensor, stride: int, size_reference: float) -> torch.Tensor:
    """Dense predictions [B,7,Hf,Wf] -> rectangles [B,Hf,Wf,5] in input pixels."""
    height, width = dense.shape[-2], dense.shape[-1]
    centres = cell_centres(height, width, stride, dense)  # [2,Hf,Wf]
    x = centres[0] + dense[:, OFFSET_X] * stride
    y = centres[1] + dense[:, OFFSET_Y] * stride
    # Clamping keeps exp() finite early in training and in exported graphs alike.
    w = torch.exp(dense[:, LOG_W].clamp(-6.0, 4.0)) * size_reference
    h = torch.exp(dense[:, LOG_H].clamp(-6.0, 4.0)) * size_reference
    angle = 0.5 * torch.atan2(dense[:, SIN_2T], dense[:, COS_2T])
    return torch.stack([x, y, w, h, angle], dim=-1)  # [B,Hf,Wf,5]


def select_proposals(
    graspability_logits: torch.Tensor, num_proposals: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-M local peaks of [B,Hf,Wf] logits -> (cell indices [B,M] ascending, logits [B,M])."""
    batch = graspability_logits.shape[0]
    logits = graspability_logits.unsqueeze(1)  # [B,1,Hf,Wf]
    local_max = F.max_pool2d(logits, kernel_size=3, stride=1, padding=1)
    flat_logits = logits.reshape(batch, -1)  # [B,Hf*Wf]
    # Non-peaks stay selectable, shifted below every peak so top-k always finds M cells; the
    # shift is the image's logit range (not a huge constant) so float32 keeps them distinct.
    spread = flat_logits.max(1, keepdim=True).values - flat_logits.min(1, keepdim=True).values
    is_peak = (logits >= local_max).reshape(batch, -1)  # [B,Hf*Wf]
    ranked = torch.where(is_peak, flat_logits, flat_logits - spread - 1.0)
    _, indices = torch.topk(ranked, num_proposals, dim=1)  # [B,M]
    # Spatial order, not score order: near-tied logits then cannot swap two proposals between
    # backends (torch vs onnxruntime differ by ~1e-6); only the M-th place stays sensitive.
    indices = torch.sort(indices, dim=1).values
    return indices, torch.gather(flat_logits, 1, indices)


def gather_cells(dense_map: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """[B,Hf,Wf,C] values at cell indices [B,M] -> [B,M,C]."""
    batch, height, width, channels = dense_map.shape
    flat = dense_map.reshape(batch, height * width, channels)  # [B,Hf*Wf,C]
    return torch.gather(flat, 1, indices.unsqueeze(-1).expand(-1, -1, channels))
