"""Shared pieces of the reliability suite: real test images in every odd encoding, request
builders, the error-shape and answer-shape checks, and the server's resident memory.

The other tests/test_reliability_*.py files import from here (pytest puts tests/ on sys.path).
The tests at the bottom check the builders themselves, so a builder that silently produced
the wrong thing (a "bomb" that is not one, a CMYK JPEG that is RGB) cannot make the
reliability tests pass vacuously. Run: ``python -m pytest -q tests/test_reliability_support.py``.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image

PROMPT = "pick up the red block"
EXIF_ORIENTATION = 0x0112
EXIF_ROTATE_90_CW = 6  # "rotate 90° clockwise to display"


def scene_array(width: int = 96, height: int = 72, seed: int = 0) -> np.ndarray:
    """A deterministic RGB uint8 scene: a table colour with a few coloured blocks."""
    rng = np.random.default_rng(seed)
    pixels = np.empty((height, width, 3), np.uint8)
    pixels[:] = (180, 150, 120)
    for _ in range(4):
        x, y = int(rng.integers(0, max(1, width - 8))), int(rng.integers(0, max(1, height - 8)))
        w = int(rng.integers(4, max(5, width // 3)))
        h = int(rng.integers(4, max(5, height // 3)))
        pixels[y : y + h, x : x + w] = rng.integers(0, 256, 3)
    return pixels


def encode(image: Image.Image, image_format: str, **options: Any) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=image_format, **options)
    return buffer.getvalue()


def rgb_image(width: int = 96, height: int = 72, seed: int = 0) -> Image.Image:
    return Image.fromarray(scene_array(width, height, seed))


def grey_array(width: int = 96, height: int = 72) -> np.ndarray:
    return scene_array(width, height).mean(axis=2).astype(np.uint8)


def png_16bit_grey() -> bytes:
    """16-bit grey PNG whose pixels are exactly 257 × the 8-bit grey scene (v → v·257)."""
    return encode(Image.fromarray(grey_array().astype(np.uint16) * 257), "PNG")


def exif_rotated(image: Image.Image, image_format: str) -> bytes:
    """The image stored sideways with EXIF orientation 6: a viewer shows it rotated 90° CW."""
    stored = image.transpose(Image.Transpose.ROTATE_90)  # what a sideways camera writes
    exif = Image.Exif()
    exif[EXIF_ORIENTATION] = EXIF_ROTATE_90_CW
    return encode(stored, image_format, exif=exif)


def animated(image_format: str, frames: int = 3) -> bytes:
    images = [rgb_image(seed=seed) for seed in range(frames)]
    options: dict[str, Any] = {"save_all": True, "append_images": images[1:], "duration": 100}
    if image_format == "WEBP":
        options["lossless"] = True
    return encode(images[0], image_format, **options)


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bomb(width: int = 30000, height: int = 30000) -> bytes:
    """A valid-looking PNG of a few hundred bytes whose header declares width × height pixels:
    decoding it would expand to gigabytes, so it must be refused from the header alone."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    # The first rows of zeros, compressed; the declared rest is never there.
    rows = zlib.compress(b"\x00" * (1 + 3 * min(width, 4096)) * 8, 9)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", header)
        + png_chunk(b"IDAT", rows)
        + png_chunk(b"IEND", b"")
    )


def corrupt_png_crc() -> bytes:
    """A PNG whose image data bytes were flipped: every chunk CRC after IHDR is wrong."""
    data = bytearray(encode(rgb_image(), "PNG"))
    start = data.index(b"IDAT") + 4
    for offset in range(start + 10, start + 40):
        data[offset] ^= 0xFF
    return bytes(data)


def multipart(
    image: bytes | None,
    prompt: str | list[str] | None = PROMPT,
    *,
    filename: str = "image.png",
    content_type: str = "image/png",
    fields: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """httpx keyword arguments of a multipart POST /grasp (built by hand, so that a body with
    no file part, or with repeated fields, is still multipart/form-data)."""
    parts: list[tuple[str, str | None, str | None, bytes]] = []
    if image is not None:
        parts.append(("image", filename, content_type, image))
    prompts = [prompt] if isinstance(prompt, str) else list(prompt or [])
    parts += [("prompt", None, None, text.encode()) for text in prompts]
    parts += [(name, None, None, str(value).encode()) for name, value in (fields or {}).items()]
    return raw_multipart(parts)


def raw_multipart(
    parts: list[tuple[str, str | None, str | None, bytes]],
    boundary: str = "maskgrasp-test-boundary",
) -> dict[str, Any]:
    """(name, filename or None, content type or None, payload) parts → httpx arguments."""
    chunks = []
    for name, filename, content_type, payload in parts:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        head = f"--{boundary}\r\nContent-Disposition: {disposition}\r\n"
        if content_type:
            head += f"Content-Type: {content_type}\r\n"
        chunks.append(head.encode() + b"\r\n" + payload + b"\r\n")
    body = b"".join(chunks) + f"--{boundary}--\r\n".encode()
    return {
        "content": body,
        "headers": {"content-type": f"multipart/form-data; boundary={boundary}"},
    }


def with_headers(arguments: dict[str, Any], headers: dict[str, str]) -> dict[str, Any]:
    """Request arguments with extra headers merged into the ones they carry."""
    return {**arguments, "headers": {**arguments.get("headers", {}), **headers}}


def assert_error_shape(
    response: httpx.Response, status: int, code: str | None = None
) -> dict[str, Any]:
    """A `{"error": {"code", "message"}}` answer with that status (and code, when given)."""
    assert response.status_code == status, (response.status_code, response.text[:500])
    assert response.headers.get("content-type", "").startswith("application/json"), response.headers
    body = response.json()
    assert isinstance(body, dict) and set(body) == {"error"}, body
    error = body["error"]
    assert isinstance(error.get("code"), str) and error["code"], body
    assert isinstance(error.get("message"), str) and error["message"], body
    if code is not None:
        assert error["code"] == code, body
    return body


def assert_grasp_answer(body: dict[str, Any], width: int, height: int) -> None:
    """A single-prompt 200 answer for a width × height image: every field, grasps in bounds."""
    assert body["image"] == {"width": width, "height": height}, body["image"]
    assert isinstance(body["request_id"], str) and body["request_id"]
    assert set(body["timing_ms"]) >= {"decode", "text", "model", "postprocess", "total"}
    assert 0.0 <= body["presence"] <= 1.0
    assert isinstance(body["found"], bool) and isinstance(body["text_cached"], bool)
    for rank, grasp in enumerate(body["grasps"], start=1):
        assert grasp["rank"] == rank
        assert 0.0 <= grasp["score"] <= 1.0
        assert 0.0 <= grasp["center"]["x"] <= width and 0.0 <= grasp["center"]["y"] <= height
        assert grasp["width"] > 0 and grasp["height"] > 0
        assert len(grasp["corners"]) == 4
    scores = [grasp["score"] for grasp in body["grasps"]]
    assert scores == sorted(scores, reverse=True)


def grasp_rows(body: dict[str, Any]) -> list[list[float]]:
    """The grasps of a single-prompt answer as comparable rows (x, y, w, h, angle, score)."""
    return [
        [g["center"]["x"], g["center"]["y"], g["width"], g["height"], g["angle_rad"], g["score"]]
        for g in body["grasps"]
    ]


def resident_memory_kib(pid: int) -> int:
    """VmRSS of a process from /proc, in KiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for process {pid}")


# --- the builders themselves ------------------------------------------------------------------


def test_png_bomb_is_small_and_declares_its_size() -> None:
    bomb = png_bomb()
    assert len(bomb) < 20_000
    Image.MAX_IMAGE_PIXELS = None  # only here, to read the header without Pillow's own guard
    try:
        assert Image.open(io.BytesIO(bomb)).size == (30000, 30000)
    finally:
        Image.MAX_IMAGE_PIXELS = 89_478_485


def test_odd_encodings_are_what_they_claim() -> None:
    assert Image.open(io.BytesIO(png_16bit_grey())).mode == "I;16"
    cmyk = Image.open(io.BytesIO(encode(rgb_image().convert("CMYK"), "JPEG")))
    assert (cmyk.format, cmyk.mode) == ("JPEG", "CMYK")
    rotated = Image.open(io.BytesIO(exif_rotated(rgb_image(), "JPEG")))
    assert rotated.size == (72, 96) and rotated.getexif()[EXIF_ORIENTATION] == EXIF_ROTATE_90_CW
    gif = Image.open(io.BytesIO(animated("GIF")))
    webp = Image.open(io.BytesIO(animated("WEBP")))
    assert gif.n_frames == 3 and webp.n_frames == 3 and webp.format == "WEBP"
    assert (np.asarray(Image.open(io.BytesIO(png_16bit_grey()))) // 257 == grey_array()).all()


def test_corrupt_png_fails_to_decode_locally() -> None:
    try:
        Image.open(io.BytesIO(corrupt_png_crc())).load()
    except (OSError, SyntaxError, ValueError):
        return
    raise AssertionError("the corrupted PNG decoded: the corruption test would prove nothing")
