"""Image uploads → RGB Pillow images, with the size limits checked before any decoding.

``Image.open`` reads only the header, so width × height is known (and refused with 413) before
a decompression bomb is expanded; ``Image.MAX_IMAGE_PIXELS`` is set to the same limit as a
second guard. Accepted formats: JPEG (multi-picture MPO files from phone cameras too: their
first picture), PNG, WebP and BMP, decoded by Pillow; the resampling to the model input is
maskgrasp/preprocess.py (OpenCV, as in training).

What the model sees is the picture as displayed: an EXIF orientation is applied (so a sideways
phone photo is upright, and the answer's width × height are the displayed ones), and 16-bit
grey PNGs are scaled to 8 bits (the high byte) rather than clipped.
"""

from __future__ import annotations

import base64
import binascii
import io
import warnings

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from service.errors import ApiError

ACCEPTED_FORMATS = {"JPEG", "MPO", "PNG", "WEBP", "BMP"}
JPEG_FORMATS = {"JPEG", "MPO"}
EXIF_ORIENTATION = 0x0112
# EXIF orientations 5..8 turn the picture by a quarter: its displayed width is the stored height.
QUARTER_TURN_ORIENTATIONS = {5, 6, 7, 8}
SIXTEEN_BIT_MODES = {"I;16", "I;16B", "I;16L", "I;16N", "I"}


def configure_pillow(max_image_pixels: int) -> None:
    # Pillow warns above the limit and raises above twice it; our own header check is exact.
    Image.MAX_IMAGE_PIXELS = max_image_pixels


def decode_base64_image(text: str) -> bytes:
    """A JSON `image` field: plain base64 or a data URL (``data:image/png;base64,...``)."""
    payload = text.split(",", 1)[1] if text.startswith("data:") and "," in text else text
    try:
        return base64.b64decode("".join(payload.split()), validate=True)
    except (binascii.Error, ValueError) as error:
        raise ApiError(400, "invalid_image", f"image is not valid base64: {error}") from None


def decode_image(
    data: bytes, max_pixels: int, max_side: int, draft_size: int | None = None
) -> Image.Image:
    """Bytes of an upload → the displayed RGB picture; 400 undecodable, 413 too large, 415 other
    formats. See `decode_upload`."""
    return decode_upload(data, max_pixels, max_side, draft_size)[0]


def decode_upload(
    data: bytes, max_pixels: int, max_side: int, draft_size: int | None = None
) -> tuple[Image.Image, int, int]:
    """Bytes of an upload → (RGB image as displayed, displayed full width, height).

    With `draft_size`, a JPEG is decoded directly at a reduced scale (DCT scaling, never below
    `draft_size` on its longer side): the model sees a letterbox of that size anyway, and a
    640×480 JPEG then decodes several times faster. The width and height returned are those of
    the full picture (from the header, turned by the EXIF orientation), for mapping grasps back.
    """
    if not data:
        raise ApiError(400, "invalid_image", "the image is empty")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data), formats=None)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as error:
        raise ApiError(413, "image_too_large", str(error)) from None
    except UnidentifiedImageError:
        raise ApiError(400, "invalid_image", "the image cannot be decoded") from None
    except Exception as error:  # Pillow raises many kinds on a broken header
        raise ApiError(400, "invalid_image", f"the image cannot be decoded: {error}") from None
    width, height = image.size
    if width <= 0 or height <= 0:
        raise ApiError(400, "invalid_image", f"the image has no pixels ({width}x{height})")
    if width * height > max_pixels or max(width, height) > max_side:
        raise ApiError(
            413,
            "image_too_large",
            f"the image is {width}x{height}; the limits are {max_pixels} pixels "
            f"and {max_side} pixels per side",
        )
    if image.format not in ACCEPTED_FORMATS:
        raise ApiError(
            415,
            "unsupported_image_format",
            f"image format {image.format} is not accepted (JPEG, PNG, WebP, BMP)",
        )
    if draft_size is not None and image.format in JPEG_FORMATS:
        scale = draft_size / max(width, height)
        if scale < 1:
            image.draft("RGB", (max(1, int(width * scale)), max(1, int(height * scale))))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            image.load()
            # PNG may carry its eXIf chunk after the pixels: read the orientation once loaded.
            orientation = _orientation(image)
            upright = ImageOps.exif_transpose(image) if orientation != 1 else image
            displayed = _as_rgb(upright)
    except Exception as error:  # truncated data, bad chunks, unsupported modes
        raise ApiError(400, "invalid_image", f"the image cannot be decoded: {error}") from None
    if orientation in QUARTER_TURN_ORIENTATIONS:
        width, height = height, width
    return displayed, width, height


def _orientation(image: Image.Image) -> int:
    """The EXIF orientation (1..8); 1 when there is none or the EXIF block is unreadable."""
    try:
        value = int(image.getexif().get(EXIF_ORIENTATION, 1))
    except Exception:  # a broken EXIF block must not make a good picture unreadable
        return 1
    return value if 1 <= value <= 8 else 1


def _as_rgb(image: Image.Image) -> Image.Image:
    if image.mode == "RGB":
        return image
    if image.mode in SIXTEEN_BIT_MODES:
        # Pillow's own conversion clips 16-bit values at 255 (all white); keep the high byte.
        values = np.asarray(image).astype(np.int64).clip(0, 65535)  # [H,W]
        return Image.fromarray((values >> 8).astype(np.uint8), "L").convert("RGB")
    return image.convert("RGB")


def decode_for_model(
    data: bytes, max_pixels: int, max_side: int, input_size: int
) -> tuple[Image.Image, int, int]:
    """An image decoded for a model of input `input_size`, with its full displayed size."""
    return decode_upload(data, max_pixels, max_side, draft_size=input_size)
