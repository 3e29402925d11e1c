"""Depth uploads: a 16-bit PNG (units of ``depth_scale`` metres, 0.001 = millimetres) or a
float32 / uint16 ``.npy`` → float32 metres, NaN where there is no reading; sizes checked from
the header before anything is decoded, and the check that depth is aligned to the colour image.

`DepthError` carries the HTTP status of the answer; service/pose.py turns the metres into grasp
poses, service/engine.py calls both for a request that sends ``depth``.
"""

from __future__ import annotations

import io
import struct

import numpy as np
from numpy.typing import NDArray
from PIL import Image

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NPY_MAGIC = b"\x93NUMPY"
# A real .npy header is ~128 bytes; refusing long ones stops a crafted header from costing time.
NPY_MAX_HEADER_BYTES = 4096


class DepthError(ValueError):
    """A depth upload or intrinsics that cannot be used; `status_code` is the HTTP answer."""

    def __init__(self, code: str, message: str, status_code: int = 422) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status_code = status_code


def decode_depth(
    data: bytes,
    depth_scale: float = 0.001,
    max_pixels: int = 4096 * 4096,
    max_bytes: int = 64 << 20,
) -> NDArray[np.float32]:
    """Depth upload (16-bit PNG or .npy) → (H, W) float32 metres, NaN where there is no reading.

    Sizes are checked from the header before anything is decoded.
    """
    if len(data) > max_bytes:
        raise DepthError("depth_too_large", f"depth upload is over {max_bytes} bytes", 413)
    if data.startswith(PNG_MAGIC):
        raw, is_integer = _decode_depth_png(data, max_pixels), True
    elif data.startswith(NPY_MAGIC):
        raw, is_integer = _decode_depth_npy(data, max_pixels)
    else:
        raise DepthError("invalid_depth", "depth must be a 16-bit PNG or a .npy array", 415)
    depth = raw.astype(np.float64) * depth_scale if is_integer else raw.astype(np.float64)
    # No reading (0), sensor error codes (negative) and NaN/inf all become NaN: never a depth.
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth.astype(np.float32)


def _png_header_size(data: bytes) -> tuple[int, int] | None:
    """Width and height from a PNG's IHDR chunk (bytes 16..24), or None if it has none."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _too_large(width: int, height: int, max_pixels: int) -> DepthError:
    return DepthError(
        "depth_too_large", f"depth is {width}x{height}, over {max_pixels} pixels", 413
    )


def _decode_depth_png(data: bytes, max_pixels: int) -> NDArray[np.generic]:
    # Checked on the raw header first: Pillow's own bomb guard would raise before we could
    # tell a too-large depth from a broken one.
    declared = _png_header_size(data)
    if declared is not None and declared[0] * declared[1] > max_pixels:
        raise _too_large(*declared, max_pixels)
    try:
        image = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError:
        raise DepthError("depth_too_large", f"depth is over {max_pixels} pixels", 413) from None
    except Exception as error:  # Pillow raises many kinds on a broken header
        raise DepthError("invalid_depth", f"depth PNG cannot be read: {error}") from None
    width, height = image.size
    if width * height > max_pixels:
        raise _too_large(width, height, max_pixels)
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DepthError(
            "invalid_depth", f"depth PNG must be 16-bit grayscale, got mode {image.mode}", 415
        )
    try:
        image.load()
    except Exception as error:
        raise DepthError("invalid_depth", f"depth PNG is truncated or corrupt: {error}") from None
    return np.asarray(image)


def _decode_depth_npy(data: bytes, max_pixels: int) -> tuple[NDArray[np.generic], bool]:
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            header = np.lib.format.read_array_header_1_0(
                stream, max_header_size=NPY_MAX_HEADER_BYTES
            )
        elif version in ((2, 0), (3, 0)):
            header = np.lib.format.read_array_header_2_0(
                stream, max_header_size=NPY_MAX_HEADER_BYTES
            )
        else:
            raise ValueError(f"unknown .npy version {version}")
    except ValueError as error:
        raise DepthError("invalid_depth", f"depth .npy header refused: {error}") from None
    shape, fortran_order, dtype = header
    if len(shape) != 2:
        raise DepthError("invalid_depth", f"depth .npy must be 2-D (H, W), got shape {shape}")
    if shape[0] * shape[1] > max_pixels:
        raise DepthError(
            "depth_too_large", f"depth is {shape[1]}x{shape[0]}, over {max_pixels} pixels", 413
        )
    if dtype.kind == "f" and dtype.itemsize in (4, 8):
        is_integer = False
    elif dtype.kind == "u" and dtype.itemsize == 2:
        is_integer = True
    else:
        raise DepthError(
            "invalid_depth", f"depth .npy must be float32 metres or uint16, got {dtype}"
        )
    if len(data) - stream.tell() != shape[0] * shape[1] * dtype.itemsize:
        raise DepthError("invalid_depth", "depth .npy data length does not match its header")
    stream.seek(0)
    array = np.load(stream, allow_pickle=False)
    return (np.asfortranarray(array) if fortran_order else array), is_integer


def check_aligned(depth_m: NDArray[np.floating], image_width: int, image_height: int) -> None:
    """Depth must be registered to the colour image pixel for pixel: same width and height."""
    height, width = depth_m.shape
    if (width, height) != (image_width, image_height):
        raise DepthError(
            "depth_not_aligned",
            f"depth is {width}x{height} but the image is {image_width}x{image_height}; "
            "send depth aligned (registered) to the colour image",
        )
