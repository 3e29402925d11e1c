"""Lighting for generator v2: painted objects, cast shadows, uneven light, white balance.

``light_scene`` paints every object (maskgrasp.data.render's shading and textures) over the
table, then casts each object's shadow away from one light: the offset grows with the
object's size (taller things cast longer shadows), the edge is hard or soft with the light,
and a shadow falls on the table and on the objects below, never on the object itself or
ones above it. A contact shadow darkens the table right round every object. Then the light
is made uneven (a bright pool, vignetting) and tinted (warm or cool white balance).

Used by maskgrasp.data.scene_v2; cost is a blur per object crop plus a few full-image passes.
"""

from __future__ import annotations

import cv2
import numpy as np

from maskgrasp.data.render import _paint


def _shadow_on(
    image: np.ndarray,
    id_map: np.ndarray,
    layer: dict,
    slot: int,
    offset: tuple[int, int],
    sigma: float,
    strength: float,
) -> None:
    """Darken what lies under object `slot`'s footprint shifted by `offset`, in place."""
    size = image.shape[0]
    y0, y1, x0, x1 = layer["box"]
    pad = int(3 * sigma) + 1
    dx, dy = offset
    top, left = max(y0 + dy - pad, 0), max(x0 + dx - pad, 0)
    bottom, right = min(y1 + dy + pad, size), min(x1 + dx + pad, size)
    if top >= bottom or left >= right:
        return
    footprint = np.zeros((bottom - top, right - left), np.float32)
    ry0, rx0 = y0 + dy - top, x0 + dx - left
    mask = layer["mask"]
    sy0, sx0 = max(-ry0, 0), max(-rx0, 0)
    sy1 = min(mask.shape[0], footprint.shape[0] - ry0)
    sx1 = min(mask.shape[1], footprint.shape[1] - rx0)
    if sy0 >= sy1 or sx0 >= sx1:
        return
    footprint[ry0 + sy0 : ry0 + sy1, rx0 + sx0 : rx0 + sx1] = mask[sy0:sy1, sx0:sx1]
    soft = cv2.GaussianBlur(footprint, (0, 0), sigma)
    receives = id_map[top:bottom, left:right] < slot  # the table and objects below
    image[top:bottom, left:right] *= (1 - strength * soft * receives)[..., None]


def light_scene(
    rng: np.random.Generator,
    table: np.ndarray,
    layers: list[dict],
    object_tones: list[dict[str, tuple]],
    id_map: np.ndarray,
) -> np.ndarray:
    """Objects painted and lit over `table` (float32 [S, S, 3], 0..255); returns float32."""
    size = table.shape[0]
    image = table.copy()
    for slot, (layer, tones) in enumerate(zip(layers, object_tones, strict=True), start=1):
        y0, y1, x0, x1 = layer["box"]
        colour = _paint(rng, layer, tones)
        visible = id_map[y0:y1, x0:x1] == slot
        np.copyto(image[y0:y1, x0:x1], colour, where=visible[..., None])
    azimuth = rng.uniform(0, 2 * np.pi)
    length = rng.uniform(0.05, 0.3)  # shadow length per pixel of object size: light elevation
    sigma = rng.uniform(1.0, 5.0)  # a small lamp gives hard edges, a window soft ones
    strength = rng.uniform(0.25, 0.55)
    for slot, layer in enumerate(layers, start=1):
        reach = length * np.sqrt(layer["mask"].sum())
        offset = (int(round(reach * np.cos(azimuth))), int(round(reach * np.sin(azimuth))))
        _shadow_on(image, id_map, layer, slot, offset, sigma, strength)
        _shadow_on(image, id_map, layer, slot, (0, 0), 2.0, 0.25)
    # The light field is smooth: computed on a coarse grid and upsampled.
    rows, cols = np.mgrid[0:1:33j, 0:1:33j].astype(np.float32)
    spot_x, spot_y = rng.uniform(-0.3, 1.3, size=2)
    radius = rng.uniform(0.4, 1.2)
    pool = np.exp(-((cols - spot_x) ** 2 + (rows - spot_y) ** 2) / (2 * radius**2))
    vignette = 1 - rng.uniform(0, 0.35) * ((cols - 0.5) ** 2 + (rows - 0.5) ** 2) * 2
    gain = rng.uniform(0.75, 1.2) * (1 + rng.uniform(0, 0.45) * (pool - 0.5)) * vignette
    warmth = rng.uniform(-0.1, 0.1)
    balance = np.array([1 + warmth, 1 + rng.uniform(-0.03, 0.03), 1 - warmth], np.float32)
    light = cv2.resize(gain, (size, size), interpolation=cv2.INTER_LINEAR)[..., None] * balance
    image *= light
    return image
