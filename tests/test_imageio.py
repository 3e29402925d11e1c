"""maskgrasp.imageio, the one decoder: upright pixels for every EXIF orientation and format,
16-bit pictures by their high byte, odd modes as RGB, errors for broken bytes, header-only sizes.

    python -m pytest -q tests/test_imageio.py
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image, ImageOps

from maskgrasp import imageio

RNG = np.random.default_rng(0)
PICTURE = Image.fromarray(RNG.integers(0, 255, (30, 40, 3), np.uint8))


def encoded(image: Image.Image, image_format: str, **options: object) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, image_format, **options)
    return buffer.getvalue()


@pytest.mark.parametrize("image_format", ["PNG", "JPEG", "WEBP"])
@pytest.mark.parametrize("orientation", range(1, 9))
def test_every_exif_orientation_is_upright(image_format: str, orientation: int) -> None:
    exif = Image.Exif()
    exif[imageio.EXIF_ORIENTATION] = orientation
    options: dict[str, object] = {"exif": exif}
    if image_format == "WEBP":
        options["lossless"] = True
    data = encoded(PICTURE, image_format, **options)
    reference = np.asarray(ImageOps.exif_transpose(Image.open(io.BytesIO(data))).convert("RGB"))
    header = imageio.inspect(data)
    pixels = imageio.decode(data, header)
    assert header.orientation == orientation
    assert (header.width, header.height) == (pixels.shape[1], pixels.shape[0])
    assert pixels.shape == reference.shape and pixels.dtype == np.uint8
    # JPEG: OpenCV's and Pillow's libjpeg may round the colour conversion differently.
    tolerance = 2 if image_format == "JPEG" else 0
    assert np.abs(pixels.astype(int) - reference).max() <= tolerance


def test_sixteen_bit_keeps_the_high_byte_and_modes_become_rgb() -> None:
    grey = (np.arange(48 * 64).reshape(48, 64) * 21).astype(np.uint16)
    pixels = imageio.decode(encoded(Image.fromarray(grey), "PNG"))
    assert pixels.shape == (48, 64, 3)
    np.testing.assert_array_equal(pixels[..., 0], (grey >> 8).astype(np.uint8))
    for mode in ("P", "RGBA", "LA", "L", "1"):
        converted = PICTURE.convert(mode)
        decoded = imageio.decode(encoded(converted, "PNG"))
        np.testing.assert_array_equal(decoded, np.asarray(converted.convert("RGB")))


def test_the_same_bytes_decode_the_same_from_memory_and_from_a_file(tmp_path) -> None:
    data = encoded(PICTURE.resize((640, 480)), "JPEG", quality=90)
    path = tmp_path / "frame.jpg"
    path.write_bytes(data)
    np.testing.assert_array_equal(imageio.read_image(path), imageio.decode(data))
    assert imageio.decode(data).shape == (480, 640, 3)  # full size: no reduced-scale decode


@pytest.mark.parametrize(
    "data",
    [b"", b"not a picture", encoded(PICTURE, "PNG")[:60], encoded(PICTURE, "JPEG")[:200]],
    ids=["empty", "text", "truncated_png", "truncated_jpeg"],
)
def test_broken_bytes_raise_image_decode_error(data: bytes) -> None:
    with pytest.raises(imageio.ImageDecodeError):
        imageio.decode(data)


def test_missing_file_raises_image_decode_error(tmp_path) -> None:
    with pytest.raises(imageio.ImageDecodeError, match="missing.jpg"):
        imageio.read_image(tmp_path / "missing.jpg")


@pytest.mark.parametrize(
    ("mode", "image_format", "options"),
    [
        ("RGB", "JPEG", {"quality": 90}),
        ("RGB", "JPEG", {"quality": 80, "subsampling": 0, "progressive": True}),
        ("CMYK", "JPEG", {}),
        ("L", "JPEG", {}),
        ("P", "PNG", {}),
        ("LA", "PNG", {}),
        ("RGBA", "PNG", {}),
        ("RGB", "WEBP", {"quality": 80}),
        ("RGB", "BMP", {}),
    ],
)
def test_decode_equals_bgr_decode_then_swap(
    mode: str, image_format: str, options: dict[str, object]
) -> None:
    """decode asks OpenCV for RGB directly; training's pixels were a BGR decode + cvtColor,
    so the two must agree bit for bit on every format."""
    import cv2

    data = encoded(PICTURE.convert(mode), image_format, **options)
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    np.testing.assert_array_equal(imageio.decode(data), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
