"""Rasterising placed objects and painting tables: the pixel side of the scene generator.

``rasterize`` turns a placed object into a small crop of primitive labels (which polygon
covers each pixel, holes cut out); ``background`` paints a table (wood, cloth, marble,
gradient); ``composite_objects`` adds soft shadows, then paints every object in z-order with
shading, texture and outlines. Everything is OpenCV fills and numpy on crops, which is what
keeps a scene at a few milliseconds.

Used by maskgrasp.data.scene. Run ``python -m maskgrasp.data.render OUT.png`` to paint tables.
"""

from __future__ import annotations

import functools
import sys

import cv2
import numpy as np

from maskgrasp.data.shapes import PlacedObject

SUBPIXEL_BITS = 3
SUBPIXEL = 1 << SUBPIXEL_BITS
TABLES = ("wood", "cloth", "marble", "gradient", "plain")


def rasterize(placed: PlacedObject, size: int, margin: int = 4) -> dict | None:
    """Label crop of one object, or None when any part of it leaves the image."""
    points = np.concatenate(placed.polygons)
    x0, y0 = np.floor(points.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(points.max(axis=0)).astype(int) + 2
    if x0 < margin or y0 < margin or x1 > size - margin or y1 > size - margin:
        return None
    labels = np.zeros((y1 - y0, x1 - x0), np.uint8)
    part_names = placed.model.part_names
    slot_of_primitive = np.zeros(len(placed.polygons) + 1, np.uint8)
    tones = [""]
    for index, (primitive, polygon) in enumerate(
        zip(placed.model.primitives, placed.polygons, strict=True), start=1
    ):
        # Continuous coordinates (pixel i covers [i, i+1)); OpenCV puts pixel centres at integers.
        local = np.round((polygon - [x0 + 0.5, y0 + 0.5]) * SUBPIXEL).astype(np.int32)
        cv2.fillPoly(labels, [local], 0 if primitive.hole else index, cv2.LINE_8, SUBPIXEL_BITS)
        if primitive.part is not None:
            slot_of_primitive[index] = part_names.index(primitive.part) + 1
        tones.append(primitive.tone)
    mask = labels > 0
    if not mask.any():
        return None
    return {
        "box": (int(y0), int(y1), int(x0), int(x1)),
        "labels": labels,
        "mask": mask,
        "part_slots": slot_of_primitive[labels],
        "part_names": part_names,
        "tones": tones,
        "round": placed.model.round_shading,
    }


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth noise in [0, 1]: random cells upsampled, far cheaper than per-pixel blur."""
    coarse = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).clip(0, 1)


@functools.cache
def _unit_grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float32) / size
    rows.flags.writeable = False
    cols.flags.writeable = False
    return rows, cols


def background(rng: np.random.Generator, size: int) -> tuple[str, np.ndarray]:
    """A table top as float32 [size, size, 3] RGB in 0..255, and its kind for the caption."""
    kind = str(rng.choice(TABLES))
    rows, cols = _unit_grid(size)
    if kind == "wood":
        base = np.array([rng.uniform(120, 200), rng.uniform(75, 130), rng.uniform(40, 80)])
        grain = np.sin((rows * rng.uniform(25, 60) + 4 * _noise(rng, size, 6)) * np.pi)
        shade = 0.85 + 0.1 * grain + 0.1 * _noise(rng, size, 24)
    elif kind == "cloth":
        base = rng.uniform(60, 220, size=3)
        period = rng.uniform(18, 40) / size
        check = ((rows // period + cols // period) % 2).astype(np.float32)
        shade = 0.9 + 0.08 * check + 0.05 * _noise(rng, size, 48)
    elif kind == "marble":
        base = rng.uniform(190, 240, size=3)
        veins = np.abs(np.sin((cols * 8 + 6 * _noise(rng, size, 5)) * np.pi))
        shade = 0.8 + 0.2 * veins**0.3
    elif kind == "gradient":
        base = rng.uniform(70, 230, size=3)
        direction = rng.uniform(0, 2 * np.pi)
        shade = 0.8 + 0.3 * (np.cos(direction) * cols + np.sin(direction) * rows) / 1.5
    else:
        base = rng.uniform(50, 235, size=3)
        shade = 0.92 + 0.1 * _noise(rng, size, 12)
    table = shade[..., None] * base[None, None, :].astype(np.float32)
    return kind, table.clip(0, 255).astype(np.float32)


def _paint(rng: np.random.Generator, layer: dict, tones: dict[str, tuple]) -> np.ndarray:
    """Colour crop [h, w, 3] of one object: flat tones × shading × texture, outlined."""
    labels = layer["labels"]
    height, width = labels.shape
    lut = np.zeros((len(layer["tones"]), 3), np.float32)
    for index, tone in enumerate(layer["tones"][1:], start=1):
        lut[index] = tones.get(tone, tones["main"])
    colour = lut[labels]
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    cy, cx = height / 2, width / 2
    radius = max(height, width) / 2
    if layer["round"]:
        hx, hy = cx - 0.35 * width * rng.uniform(0.3, 1), cy - 0.35 * height * rng.uniform(0.3, 1)
        distance = ((cols - hx) ** 2 + (rows - hy) ** 2) / (radius**2)
        shade = 0.72 + 0.5 * np.exp(-distance * 1.8)
    else:
        light = rng.uniform(0, 2 * np.pi)
        ramp = ((cols - cx) * np.cos(light) + (rows - cy) * np.sin(light)) / radius
        shade = 1.0 + rng.uniform(0.1, 0.25) * ramp
    texture = rng.choice(("plain", "plain", "stripes", "speckle"))
    if texture == "stripes":
        direction = rng.uniform(0, np.pi)
        phase = (cols * np.cos(direction) + rows * np.sin(direction)) / rng.uniform(3, 8)
        shade = shade * (1 + 0.08 * np.sin(phase * 2 * np.pi))
    elif texture == "speckle":
        shade = shade * (1 + 0.06 * rng.standard_normal(shade.shape, dtype=np.float32))
    colour *= shade[..., None]
    # Outlines between primitives and against the table make parts readable.
    edge = np.zeros_like(labels, dtype=bool)
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    colour[edge] *= 0.6
    return colour


def composite_objects(
    rng: np.random.Generator,
    table: np.ndarray,
    layers: list[dict],
    object_tones: list[dict[str, tuple]],
    id_map: np.ndarray,
) -> np.ndarray:
    """Shadows, then objects bottom to top, then sensor noise: uint8 [H, W, 3] RGB."""
    size = table.shape[0]
    shadow = np.zeros((size, size), np.float32)
    shift_x, shift_y = (int(v) for v in rng.integers(2, 8, size=2) * rng.choice([-1, 1], size=2))
    for layer in layers:
        y0, y1, x0, x1 = layer["box"]
        ys, xs = (
            slice(max(y0 + shift_y, 0), min(y1 + shift_y, size)),
            slice(max(x0 + shift_x, 0), min(x1 + shift_x, size)),
        )
        crop = layer["mask"][ys.start - y0 - shift_y : ys.stop - y0 - shift_y,
                             xs.start - x0 - shift_x : xs.stop - x0 - shift_x]  # fmt: skip
        shadow[ys, xs] = np.maximum(shadow[ys, xs], crop)
    soft_shadow = cv2.GaussianBlur(shadow, (0, 0), 3.0)
    image = table * (1 - 0.35 * soft_shadow[..., None])
    for slot, (layer, tones) in enumerate(zip(layers, object_tones, strict=True), start=1):
        y0, y1, x0, x1 = layer["box"]
        colour = _paint(rng, layer, tones)
        visible = id_map[y0:y1, x0:x1] == slot
        np.copyto(image[y0:y1, x0:x1], colour, where=visible[..., None])
    image = cv2.GaussianBlur(image, (3, 3), 0.6)
    # Luminance noise only: a third of the random numbers, and what sensors mostly show.
    image += 2.5 * rng.standard_normal((size, size, 1), dtype=np.float32)
    return image.clip(0, 255).astype(np.uint8)


if __name__ == "__main__":
    demo_rng = np.random.default_rng(0)
    tiles = [background(demo_rng, 160)[1] for _ in range(6)]
    sheet = np.concatenate(tiles, axis=1).astype(np.uint8)
    output = sys.argv[1] if len(sys.argv) > 1 else "tables.png"
    cv2.imwrite(output, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    print("wrote", output)
