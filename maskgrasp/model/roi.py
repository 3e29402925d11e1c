"""Rotated-rectangle RoI sampling with F.grid_sample (torchvision's RoIAlign is unavailable).

For every proposal (x, y, w, h, angle) a regular grid of points is laid inside the
rectangle (enlarged by a context factor) along its w axis and h axis, and the feature
map is bilinearly sampled there. The w axis points along (cos a, -sin a) in image
coordinates because the angle is counter-clockwise as displayed (y points down).

    python -m pytest tests/test_model_forward.py -k roi
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def rectangle_sample_points(
    rects: torch.Tensor, grid: tuple[int, int], context_scale: float
) -> torch.Tensor:
    """Rectangles [B,M,5] -> sample points [B,M,Gw*Gh,2] (x, y) in input pixels."""
    grid_w, grid_h = grid
    u = (torch.arange(grid_w, device=rects.device, dtype=rects.dtype) + 0.5) / grid_w - 0.5
    v = (torch.arange(grid_h, device=rects.device, dtype=rects.dtype) + 0.5) / grid_h - 0.5
    u_grid, v_grid = torch.meshgrid(u, v, indexing="ij")
    u_flat = u_grid.reshape(1, 1, grid_w * grid_h) * context_scale  # [1,1,G]
    v_flat = v_grid.reshape(1, 1, grid_w * grid_h) * context_scale  # [1,1,G]
    x, y, w, h, angle = rects.unbind(-1)  # each [B,M]
    cos, sin = torch.cos(angle).unsqueeze(-1), torch.sin(angle).unsqueeze(-1)  # [B,M,1]
    along_w = u_flat * w.unsqueeze(-1)  # [B,M,G]
    along_h = v_flat * h.unsqueeze(-1)  # [B,M,G]
    points_x = x.unsqueeze(-1) + along_w * cos + along_h * sin
    points_y = y.unsqueeze(-1) - along_w * sin + along_h * cos
    return torch.stack([points_x, points_y], dim=-1)  # [B,M,G,2]


def sample_points(feature_map: torch.Tensor, points: torch.Tensor, stride: int) -> torch.Tensor:
    """Features [B,C,Hf,Wf], one cell per `stride` input pixels, bilinearly at points
    [B,M,G,2] (x, y) in input pixels -> [B,C,M,G]. The input need not be square."""
    height, width = feature_map.shape[-2:]
    # Pixel 0 is the image's left edge, which align_corners=False maps to -1.
    points_x = points[..., 0] * (2.0 / (width * stride)) - 1.0  # [B,M,G]
    points_y = points[..., 1] * (2.0 / (height * stride)) - 1.0  # [B,M,G]
    normalised = torch.stack([points_x, points_y], dim=-1)  # [B,M,G,2]
    return F.grid_sample(
        feature_map, normalised, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # [B,C,M,G]


def sample_rectangles(
    feature_map: torch.Tensor,
    rects: torch.Tensor,
    stride: int,
    grid: tuple[int, int],
    context_scale: float,
) -> torch.Tensor:
    """Features [B,C,Hf,Wf], one cell per `stride` input pixels, inside rectangles [B,M,5] in
    input pixels -> [B,M,C*Gw*Gh]. The input need not be square (Wf*stride x Hf*stride)."""
    batch, channels = feature_map.shape[:2]
    num_rects = rects.shape[1]
    points = rectangle_sample_points(rects, grid, context_scale)  # [B,M,G,2]
    sampled = sample_points(feature_map, points, stride)  # [B,C,M,G]
    sampled = sampled.permute(0, 2, 1, 3)  # [B,M,C,G]
    return sampled.reshape(batch, num_rects, channels * grid[0] * grid[1])  # [B,M,C*G]
