"""Image uploads → RGB Pillow images, with the size limits checked before any decoding.

``Image.open`` reads only the header, so width × height is known (and refused with 413) before
a decompression bomb is expanded; ``Image.MAX_IMAGE_PIXELS`` is set to the same limit as a
second guard. Accepted formats: JPEG, PNG, WebP and BMP (no opencv in the service).
"""

from __future__ import annotations

import base64
import binascii
import io
import warnings

from PIL import Image, UnidentifiedImageError

from service.errors import ApiError

ACCEPTED_FORMATS = {"JPEG", "PNG", "WEBP", "BMP"}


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
    """Bytes of an upload → an RGB image; 400 undecodable, 413 too large, 415 other formats.

    With `draft_size`, a JPEG is decoded directly at a reduced scale (DCT scaling, never below
    `draft_size` on its longer side): the model sees a letterbox of that size anyway, and a
    640×480 JPEG then decodes several times faster. The caller keeps the header's size for
    mapping grasps back (see `header_size`).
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
    if draft_size is not None and image.format == "JPEG":
        scale = draft_size / max(width, height)
        if scale < 1:
            image.draft("RGB", (max(1, int(width * scale)), max(1, int(height * scale))))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            image.load()
            return image if image.mode == "RGB" else image.convert("RGB")
    except Exception as error:  # truncated data, bad chunks, unsupported modes
        raise ApiError(400, "invalid_image", f"the image cannot be decoded: {error}") from None


def decode_for_model(
    data: bytes, max_pixels: int, max_side: int, input_size: int
) -> tuple[Image.Image, int, int]:
    """An image decoded for a model of input `input_size`, with its full (header) size."""
    try:
        header = Image.open(io.BytesIO(data))
        width, height = header.size
    except Exception:  # decode_image below gives the right error
        width = height = 0
    image = decode_image(data, max_pixels, max_side, draft_size=input_size)
    return image, width or image.width, height or image.height
