"""Pictures of grasp predictions: ranked rectangles and the prompt's attention heat map (Pillow).

Used by ``POST /grasp/visualize``. Each rectangle is drawn with its two jaws (the fingers, at the
ends of the closing axis) as thick lines and its two opening edges as thin ones, and carries its
rank; rank 1 is drawn last, thickest and in its own colour. The attention map is the decoder's
``attention`` [Hf, Wf] (0..1) over the letterboxed model input; it is mapped back through the same
letterbox as the grasps, so heat and rectangles line up on the original image.

Run ``python -m service.draw OUT.png`` to draw a synthetic example.
"""

from __future__ import annotations

import io
import math
import sys

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, ImageDraw, ImageFont

from maskgrasp.geometry import Letterbox, as_grasps, corners

RGB = tuple[int, int, int]

BEST_JAW: RGB = (255, 40, 40)
BEST_OPENING: RGB = (255, 220, 0)
OTHER_JAW: RGB = (40, 120, 255)
OTHER_OPENING: RGB = (0, 230, 230)
LABEL_TEXT: RGB = (255, 255, 255)
LABEL_BACKGROUND: RGB = (0, 0, 0)

# Anchors of a perceptually ordered dark-to-bright map (close to matplotlib's "inferno"), so
# that low attention stays dark and the target glows without a rainbow's false edges.
HEAT_ANCHORS = np.array(
    [
        [0, 0, 4],
        [40, 11, 84],
        [101, 21, 110],
        [159, 42, 99],
        [212, 72, 66],
        [245, 125, 21],
        [250, 193, 39],
        [252, 255, 164],
    ],
    dtype=np.float64,
)


def _line_width(image_size: tuple[int, int]) -> int:
    """Thin line width that stays visible from thumbnails to 4K images."""
    return max(1, round(max(image_size) / 320))


def draw_grasps(
    image: Image.Image,
    grasps: ArrayLike,
    max_drawn: int | None = None,
    caption: str | None = None,
) -> Image.Image:
    """A copy of `image` (RGB) with the ranked grasps (N, 5), best first, in image pixels."""
    canvas = image.convert("RGB")
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    if max_drawn is not None:
        array = array[:max_drawn]
    draw = ImageDraw.Draw(canvas)
    thin = _line_width(canvas.size)
    font = ImageFont.load_default(size=max(10, 4 * thin + 8))
    rectangle_corners = corners(array) if len(array) else np.zeros((0, 4, 2))
    # Worst first, so that better ranks, and rank 1 above all, stay on top where they overlap.
    for rank in range(len(array), 0, -1):
        points = [(float(px), float(py)) for px, py in rectangle_corners[rank - 1]]
        is_best = rank == 1
        opening_colour = BEST_OPENING if is_best else OTHER_OPENING
        jaw_colour = BEST_JAW if is_best else OTHER_JAW
        opening_width = thin * 2 if is_best else thin
        jaw_width = opening_width * 2 + 1
        # Corner order from geometry.corners: 0→1 and 2→3 run along the closing axis (opening
        # edges), 1→2 and 3→0 are the jaws.
        draw.line([points[0], points[1]], fill=opening_colour, width=opening_width)
        draw.line([points[2], points[3]], fill=opening_colour, width=opening_width)
        draw.line([points[1], points[2]], fill=jaw_colour, width=jaw_width)
        draw.line([points[3], points[0]], fill=jaw_colour, width=jaw_width)
        _draw_label(draw, str(rank), (float(array[rank - 1, 0]), float(array[rank - 1, 1])), font)
    if caption:
        _draw_caption(draw, caption, canvas.size, font)
    return canvas


def _draw_label(
    draw: ImageDraw.ImageDraw,
    text: str,
    centre: tuple[float, float],
    font: ImageFont.FreeTypeFont | ImageFont.ImageFont,
) -> None:
    left, top, right, bottom = draw.textbbox(centre, text, font=font, anchor="mm")
    margin = max(1, (bottom - top) // 5)
    draw.rectangle(
        (left - margin, top - margin, right + margin, bottom + margin), fill=LABEL_BACKGROUND
    )
    draw.text(centre, text, fill=LABEL_TEXT, font=font, anchor="mm")


def _draw_caption(
    draw: ImageDraw.ImageDraw,
    text: str,
    size: tuple[int, int],
    font: ImageFont.FreeTypeFont | ImageFont.ImageFont,
) -> None:
    left, top, right, bottom = draw.textbbox((4, 4), text, font=font)
    draw.rectangle((0, 0, min(size[0], right + 4), bottom + 4), fill=LABEL_BACKGROUND)
    draw.text((4, 4), text, fill=LABEL_TEXT, font=font)


def heat_colours(values: ArrayLike) -> NDArray[np.uint8]:
    """Values in 0..1 (any shape) → RGB uint8 (..., 3) through the dark-to-bright heat map."""
    clipped = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    position = clipped * (len(HEAT_ANCHORS) - 1)
    low = np.minimum(np.floor(position).astype(np.int64), len(HEAT_ANCHORS) - 2)
    fraction = (position - low)[..., None]
    colours = HEAT_ANCHORS[low] * (1 - fraction) + HEAT_ANCHORS[low + 1] * fraction
    return np.round(colours).astype(np.uint8)


def attention_on_image(attention: ArrayLike, letterbox: Letterbox) -> NDArray[np.float32]:
    """Decoder attention [Hf, Wf] over the model input → [H, W] over the original image.

    The attention grid covers the whole model input (the letterboxed square, or a frame's own
    input); the padding is cropped away and the picture's part is resized to the original size.
    """
    grid = np.asarray(attention, dtype=np.float32)
    if grid.ndim == 3 and grid.shape[0] == 1:
        grid = grid[0]  # [1, Hf, Wf] -> [Hf, Wf]
    if grid.ndim != 2:
        raise ValueError(f"attention must be [Hf, Wf], got shape {grid.shape}")
    model_side = Image.fromarray(grid, mode="F").resize(
        (letterbox.input_width, letterbox.input_height), Image.Resampling.BILINEAR
    )
    scaled_width, scaled_height = letterbox.scaled_size
    box = (
        int(letterbox.pad_x),
        int(letterbox.pad_y),
        int(letterbox.pad_x) + scaled_width,
        int(letterbox.pad_y) + scaled_height,
    )
    picture = model_side.crop(box).resize(
        (letterbox.width, letterbox.height), Image.Resampling.BILINEAR
    )
    return np.asarray(picture, dtype=np.float32)


def overlay_attention(
    image: Image.Image, attention: ArrayLike, letterbox: Letterbox, opacity: float = 0.55
) -> Image.Image:
    """`image` (RGB) blended with the heat map of `attention`, stronger where attention is high."""
    base = np.asarray(image.convert("RGB"), dtype=np.float64)
    heat = attention_on_image(attention, letterbox)
    if heat.shape != base.shape[:2]:
        raise ValueError(f"letterbox is for {heat.shape[::-1]}, image is {image.size}")
    # Contrast is per image: only where the model looks, relative to the rest, matters.
    low, high = float(np.min(heat)), float(np.max(heat))
    normalised = (heat - low) / (high - low) if high > low else np.zeros_like(heat)
    colours = heat_colours(normalised).astype(np.float64)
    # Weighting by attention keeps the unattended scene readable instead of tinting it purple.
    weight = opacity * (0.35 + 0.65 * normalised)[..., None]
    blended = base * (1 - weight) + colours * weight
    return Image.fromarray(np.round(blended).astype(np.uint8), mode="RGB")


def to_png(image: Image.Image) -> bytes:
    """PNG bytes of an image."""
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return buffer.getvalue()


def _example() -> Image.Image:
    width, height = 320, 240
    rows, columns = np.mgrid[0:height, 0:width]  # (H, W) each
    background = np.stack(
        [80 + columns * 0.2, 90 + rows * 0.2, np.full_like(columns, 100)], axis=-1
    ).astype(np.uint8)
    image = Image.fromarray(background, mode="RGB")
    letterbox = Letterbox.fit(width, height, 224)
    field_rows, field_columns = np.mgrid[0:14, 0:14]  # (Hf, Wf) each
    attention = np.exp(-((field_columns - 9.0) ** 2 + (field_rows - 7.0) ** 2) / 6.0)
    grasps = np.array(
        [
            [200.0, 120.0, 60.0, 20.0, math.radians(30)],
            [120.0, 80.0, 50.0, 18.0, math.radians(-60)],
            [90.0, 170.0, 40.0, 16.0, 0.0],
        ]
    )
    heat = overlay_attention(image, attention, letterbox)
    return draw_grasps(heat, grasps, caption="pick up the mug by its handle")


if __name__ == "__main__":
    output = sys.argv[1] if len(sys.argv) > 1 else "grasps_example.png"
    _example().save(output)
    print(f"wrote {output}")
