"""Image uploads: the HTTP-side checks (size limits from the header, accepted formats) before
maskgrasp.imageio, the one decoder training and evaluation use too.

``maskgrasp.imageio.inspect`` reads only the header, so width × height is known (and refused
with 413) before a decompression bomb is expanded; ``Image.MAX_IMAGE_PIXELS`` is set to the
same limit as a second guard. Accepted formats: JPEG (multi-picture MPO files from phone
cameras too: their first picture), PNG, WebP and BMP. What the model sees is the picture as
displayed (EXIF orientation applied, 16-bit pictures by their high byte), decoded at full size:
the resampling to the model input is maskgrasp/preprocess.py, exactly as in training.
"""

from __future__ import annotations

import base64
import binascii

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from maskgrasp import imageio
from service.errors import ApiError

ACCEPTED_FORMATS = {"JPEG", "MPO", "PNG", "WEBP", "BMP"}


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


def check_upload(data: bytes, max_pixels: int, max_side: int) -> imageio.ImageHeader:
    """The header of an upload; 400 undecodable, 413 too large, 415 other formats."""
    try:
        header = imageio.inspect(data)
    except Image.DecompressionBombError as error:
        raise ApiError(413, "image_too_large", str(error)) from None
    except imageio.ImageDecodeError as error:
        raise ApiError(400, "invalid_image", str(error)) from None
    width, height = header.stored_width, header.stored_height
    if width <= 0 or height <= 0:
        raise ApiError(400, "invalid_image", f"the image has no pixels ({width}x{height})")
    if width * height > max_pixels or max(width, height) > max_side:
        raise ApiError(
            413,
            "image_too_large",
            f"the image is {width}x{height}; the limits are {max_pixels} pixels "
            f"and {max_side} pixels per side",
        )
    if header.format not in ACCEPTED_FORMATS:
        raise ApiError(
            415,
            "unsupported_image_format",
            f"image format {header.format} is not accepted (JPEG, PNG, WebP, BMP)",
        )
    return header


def decode_upload(
    data: bytes, max_pixels: int, max_side: int
) -> tuple[NDArray[np.uint8], imageio.ImageHeader]:
    """Bytes of an upload → (upright RGB uint8 [H,W,3], its header), as training decodes."""
    header = check_upload(data, max_pixels, max_side)
    try:
        return imageio.decode(data, header), header
    except imageio.ImageDecodeError as error:
        raise ApiError(400, "invalid_image", str(error)) from None


def decode_image(data: bytes, max_pixels: int, max_side: int) -> Image.Image:
    """An upload as a Pillow RGB picture (for drawing on it)."""
    return Image.fromarray(decode_upload(data, max_pixels, max_side)[0], "RGB")
