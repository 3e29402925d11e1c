"""Bytes or a file → the upright RGB uint8 picture: the one decoder of training, evaluation and serving.

A model answers best on pixels decoded exactly as in training, so every path that turns an
encoded picture into pixels calls `decode` (or `read_image` for a file): the training dataset
(maskgrasp.data.dataset), evaluation (through it) and the service (service/images.py checks
the HTTP-side limits first). There is no reduced-scale JPEG shortcut: a 640 × 480 camera frame
is decoded at full size and resampled once, by maskgrasp.preprocess, as in training.

- Pixels: OpenCV (`cv2.imdecode`, the decoder training always used). Palette, grey, grey +
  alpha, RGBA and CMYK pictures come out as RGB (alpha dropped); 16-bit pictures keep their
  high byte (libpng's strip-16), not clipped at 255.
- Header: Pillow reads only the header (format, width × height), so `inspect` can refuse a
  decompression bomb before any pixel is expanded, and the EXIF orientation.
- Orientation: the EXIF orientation (JPEG, WebP, PNG eXIf) is applied here, the same way for
  every format (OpenCV's own EXIF handling is turned off), so a sideways phone photo is upright.

    python -m maskgrasp.imageio IMAGE   # format, stored and upright size, orientation
"""

from __future__ import annotations

import io
import struct
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

RGBImage = NDArray[np.uint8]  # [H,W,3]
EXIF_ORIENTATION = 0x0112
# EXIF orientations 5..8 turn the picture by a quarter: its displayed width is the stored height.
QUARTER_TURN_ORIENTATIONS = {5, 6, 7, 8}
# Decoded straight to RGB (the codec's own output order): the same pixels as a BGR decode +
# cvtColor, bit for bit (checked on baseline, progressive, 4:4:4 and CMYK JPEGs, grey, palette,
# RGBA and 16-bit PNGs, WebP, BMP), without a second full-size copy per picture.
_CV2_FLAGS = cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

cv2.utils.logging.setLogLevel(
    cv2.utils.logging.LOG_LEVEL_SILENT
)  # a broken upload is an answer (ImageDecodeError), not a log line


class ImageDecodeError(ValueError):
    """The bytes are not a picture this decoder can read (unknown format, truncated, corrupt)."""


@dataclass(frozen=True)
class ImageHeader:
    """What the header says, before any pixel is decoded."""

    format: str  # Pillow's name: JPEG, MPO, PNG, WEBP, BMP, GIF, TIFF, ...
    stored_width: int
    stored_height: int
    orientation: int  # EXIF 1..8 (1 = as stored)

    @property
    def width(self) -> int:
        """Displayed width (after the orientation)."""
        turned = self.orientation in QUARTER_TURN_ORIENTATIONS
        return self.stored_height if turned else self.stored_width

    @property
    def height(self) -> int:
        turned = self.orientation in QUARTER_TURN_ORIENTATIONS
        return self.stored_width if turned else self.stored_height


def inspect(data: bytes) -> ImageHeader:
    """Format, stored size and EXIF orientation from the header; raises ImageDecodeError."""
    if not data:
        raise ImageDecodeError("the image is empty")
    try:
        with warnings.catch_warnings():
            # The caller checks the pixel count itself; Pillow's own bomb guard is a backstop.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))
            width, height = image.size
            image_format = str(image.format)
            orientation = _orientation(image, data)
    except Image.DecompressionBombError:
        raise
    except UnidentifiedImageError:
        raise ImageDecodeError("the image cannot be decoded") from None
    except Exception as error:  # Pillow raises many kinds on a broken header
        raise ImageDecodeError(f"the image cannot be decoded: {error}") from None
    return ImageHeader(image_format, int(width), int(height), orientation)


def decode(data: bytes, header: ImageHeader | None = None) -> RGBImage:
    """Encoded bytes → upright RGB uint8 [H,W,3]; raises ImageDecodeError."""
    header = header or inspect(data)
    rgb = cv2.imdecode(np.frombuffer(data, np.uint8), _CV2_FLAGS)
    if rgb is None or rgb.ndim != 3:
        raise ImageDecodeError("the image cannot be decoded (truncated or corrupt)")
    if rgb.shape[:2] != (header.stored_height, header.stored_width):
        raise ImageDecodeError(
            f"the image decodes to {rgb.shape[1]}x{rgb.shape[0]}, its header says "
            f"{header.stored_width}x{header.stored_height}"
        )
    return np.ascontiguousarray(orient(np.asarray(rgb, dtype=np.uint8), header.orientation))


def read_image(path: str | Path) -> RGBImage:
    """A picture file → upright RGB uint8 [H,W,3]; raises ImageDecodeError (missing too)."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise ImageDecodeError(f"{path}: {error}") from None
    try:
        return decode(data)
    except ImageDecodeError as error:
        raise ImageDecodeError(f"{path}: {error}") from None


def orient(image: NDArray[np.uint8], orientation: int) -> NDArray[np.uint8]:
    """A stored [H,W,C] picture → as displayed, for EXIF orientation 1..8."""
    # 2: mirror, 3: 180°, 4: flip, 5: transpose, 6: 90° clockwise, 7: transverse, 8: 90° ccw
    if orientation == 2:
        return image[:, ::-1]
    if orientation == 3:
        return image[::-1, ::-1]
    if orientation == 4:
        return image[::-1]
    if orientation == 5:
        return image.transpose(1, 0, 2)
    if orientation == 6:
        return image.transpose(1, 0, 2)[:, ::-1]
    if orientation == 7:
        return image.transpose(1, 0, 2)[::-1, ::-1]
    if orientation == 8:
        return image.transpose(1, 0, 2)[::-1]
    return image


def _orientation(image: Image.Image, data: bytes) -> int:
    """The EXIF orientation (1..8); 1 when there is none or the EXIF block is unreadable."""
    try:
        if data.startswith(_PNG_MAGIC):
            # Pillow would decode a whole PNG to find an eXIf chunk after the pixels.
            exif = Image.Exif()
            chunk = _png_exif_chunk(data)
            if chunk is not None:
                exif.load(chunk)
        else:
            exif = image.getexif()
        value = int(exif.get(EXIF_ORIENTATION, 1))
    except Exception:  # a broken EXIF block must not make a good picture unreadable
        return 1
    return value if 1 <= value <= 8 else 1


def _png_exif_chunk(data: bytes) -> bytes | None:
    offset = len(_PNG_MAGIC)
    while offset + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[offset : offset + 8])
        if kind == b"eXIf":
            return data[offset + 8 : offset + 8 + length]
        if kind == b"IEND":
            return None
        offset += 12 + length
    return None


if __name__ == "__main__":
    raw = Path(sys.argv[1]).read_bytes()
    found = inspect(raw)
    pixels = decode(raw, found)
    print(found, "upright", pixels.shape, pixels.dtype)
