"""Grasp region proposal head: dense graspability + rotated-rectangle regression.

At every cell (stride 4 by default: the benchmark's grasps are only ~12 x 5 pixels at 224)
the head predicts a graspability logit and a rectangle (centre offset in cells, log w and
log h relative to `size_reference`, sin 2θ, cos 2θ). `ProposalHead.propose` keeps M cells
in-graph (a duplicate test plus top-k: unlike NMS it exports to ONNX), by one of two rules
(`config.proposal_version`): 1, `select_proposals`, keeps 3x3 local peaks of the logit; 2,
`select_distinct_proposals`, drops a cell only when a stronger neighbour predicts the same
grasp, so neighbouring grasps closer than two cells (parts, clutter) keep their own proposal.
Rectangles follow docs/interfaces.md: (x, y, w, h, angle_rad), input pixels, angle
counter-clockwise as displayed.

    python -m pytest tests/test_model_forward.py
"""

from __future__ import annotations

import contextlib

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


def trunk_autocast(
    dtype: torch.dtype | None, reference: torch.Tensor
) -> contextlib.AbstractContextManager[object]:
    """Autocast to `dtype` around a convolutional trunk (a `trunk_dtype`); None = plain fp32."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(reference.device.type, dtype=dtype)


class ProposalHead(nn.Module):
    # Training's fast path may run the convolutional trunk (neck and stride-4 block) in bf16
    # (`train.precision`): AMX makes those convolutions ~2x faster on this CPU. The dense
    # predictions and everything after them stay fp32. None (inference, export) = plain fp32.
    trunk_dtype: torch.dtype | None = None

    def __init__(self, config: MaskGraspConfig, tap_channels: tuple[int, int, int, int]):
        super().__init__()
        assert config.feature_stride in (4, 8), "the proposal head works at stride 4 or 8"
        self.config = config
        channels = config.proposal_channels
        self.neck = FeaturePyramidNeck(tap_channels[1:], channels)  # type: ignore[arg-type]
        self.feature_channels = channels
        self.stride_4: nn.ModuleDict | None = None
        if config.feature_stride == 4:
            fine = config.stride4_channels or channels
            parts: dict[str, nn.Module] = {
                "lateral": nn.Conv2d(tap_channels[0], fine, 1),
                "refine": SeparableBlock(fine),
            }
            if fine != channels:
                # Narrowed at stride 8, before upsampling: a quarter of the cells to project.
                parts["reduce"] = nn.Conv2d(channels, fine, 1)
            self.stride_4 = nn.ModuleDict(parts)
            self.feature_channels = fine
        self.predict = nn.Conv2d(self.feature_channels, DENSE_CHANNELS, 1)
        # Start with a low graspability prior (focal-loss practice) and unit-size rectangles.
        nn.init.normal_(self.predict.weight, std=0.01)
        bias = self.predict.bias
        assert bias is not None
        with torch.no_grad():
            bias.zero_()
            bias[GRASPABILITY] = -4.0

    def forward(self, taps: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Taps -> (features [B,Cf,Hf,Wf] the grasp regions are sampled from, dense [B,7,Hf,Wf])."""
        with trunk_autocast(self.trunk_dtype, taps[0]):
            features = self.trunk(taps)
        features = features.float()
        return features, self.predict(features)

    def trunk(self, taps: list[torch.Tensor]) -> torch.Tensor:
        c4, c8, c16, c32 = taps
        features = self.neck(c8, c16, c32)  # [B,Cp,S/8,S/8]
        if self.stride_4 is None:
            return features
        if "reduce" in self.stride_4:
            features = self.stride_4["reduce"](features)  # [B,Cf,S/8,S/8]
        upsampled = F.interpolate(features, size=c4.shape[-2:], mode="nearest")
        return self.stride_4["refine"](self.stride_4["lateral"](c4) + upsampled)  # [B,Cf,S/4,S/4]

    def propose(
        self, dense: torch.Tensor, num_proposals: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Dense map [B,7,Hf,Wf] -> (rects [B,M,5], logits [B,M], cells [B,M]) in spatial order."""
        config = self.config
        rects = decode_dense_rects(dense, config.feature_stride, config.size_reference)
        if config.proposal_version == 1:
            cells, logits = select_proposals(dense[:, GRASPABILITY], num_proposals)
        else:
            cells, logits = select_distinct_proposals(
                dense[:, GRASPABILITY], rects, num_proposals, config.proposal_duplicate_tolerance
            )
        return gather_cells(rects, cells), logits, cells  # [B,M,5], [B,M], [B,M]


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


def duplicate_cells(logits: torch.Tensor, rects: torch.Tensor, tolerance: float) -> torch.Tensor:
    """[B,Hf,Wf] logits, [B,Hf,Wf,5] rects -> [B,Hf,Wf] True where a neighbour says it better.

    A cell is a duplicate when one of its 8 neighbours has a higher logit and predicts the same
    grasp: centre within `tolerance` of this cell's opening and jaw along its axes, angle
    within 30° (cos 2Δθ > 1/2). Adjacent cells that predict different grasps both stay.
    """
    height, width = logits.shape[-2:]
    padded_logits = F.pad(logits, (1, 1, 1, 1), value=float("-inf"))  # [B,Hf+2,Wf+2]
    padded_rects = F.pad(rects.permute(0, 3, 1, 2), (1, 1, 1, 1))  # [B,5,Hf+2,Wf+2]
    x, y, w, h, angle = rects.unbind(-1)  # [B,Hf,Wf] each
    cos, sin = torch.cos(angle), torch.sin(angle)
    cos_2, sin_2 = torch.cos(2.0 * angle), torch.sin(2.0 * angle)
    duplicate = torch.zeros_like(logits, dtype=torch.bool)
    for dy, dx in ((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx):
        rows, columns = slice(1 + dy, 1 + dy + height), slice(1 + dx, 1 + dx + width)
        other_logits = padded_logits[:, rows, columns]  # [B,Hf,Wf]
        other = padded_rects[:, :, rows, columns]  # [B,5,Hf,Wf]
        shift_x, shift_y = other[:, 0] - x, other[:, 1] - y
        along_w = (shift_x * cos - shift_y * sin).abs() < tolerance * w
        along_h = (shift_x * sin + shift_y * cos).abs() < tolerance * h
        similar_angle = torch.cos(2.0 * other[:, 4]) * cos_2 + torch.sin(2.0 * other[:, 4]) * sin_2
        same_grasp = along_w & along_h & (similar_angle > 0.5)
        duplicate = duplicate | (same_grasp & (other_logits > logits))
    return duplicate


def select_distinct_proposals(
    graspability_logits: torch.Tensor, rects: torch.Tensor, num_proposals: int, tolerance: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Like select_proposals, but a cell yields only to a neighbour predicting the same grasp."""
    batch = graspability_logits.shape[0]
    flat_logits = graspability_logits.reshape(batch, -1)  # [B,Hf*Wf]
    duplicate = duplicate_cells(graspability_logits, rects, tolerance).reshape(batch, -1)
    spread = flat_logits.max(1, keepdim=True).values - flat_logits.min(1, keepdim=True).values
    ranked = torch.where(duplicate, flat_logits - spread - 1.0, flat_logits)
    _, indices = torch.topk(ranked, num_proposals, dim=1)  # [B,M]
    indices = torch.sort(indices, dim=1).values  # spatial order, as select_proposals
    return indices, torch.gather(flat_logits, 1, indices)


def gather_cells(dense_map: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """[B,Hf,Wf,C] values at cell indices [B,M] -> [B,M,C]."""
    batch, height, width, channels = dense_map.shape
    flat = dense_map.reshape(batch, height * width, channels)  # [B,Hf*Wf,C]
    return torch.gather(flat, 1, indices.unsqueeze(-1).expand(-1, -1, channels))
