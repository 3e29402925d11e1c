"""Every request limit, configured small, against a live server: each breach gets its 4xx in
the JSON error shape, the value at the limit is still served, the server stays up, and its
resident memory stays flat over hundreds of refused requests (decompression bombs included,
which must be refused from the header, before any pixel is decoded).

Run: ``python -m pytest -q tests/test_reliability_limits.py``.
"""

from __future__ import annotations

import base64
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import LiveServer, start_server
from PIL import Image
from test_reliability_support import (
    PROMPT,
    assert_error_shape,
    assert_grasp_answer,
    encode,
    multipart,
    png_bomb,
    raw_multipart,
    resident_memory_kib,
    rgb_image,
)

MAX_BODY_BYTES = 300_000
MAX_IMAGE_PIXELS = 1_000_000
MAX_IMAGE_SIDE = 2_000
MAX_PROMPT_CHARS = 40
MAX_TOP_K = 7
MAX_PROMPTS = 3
LIMITS_ENV = {
    "MASKGRASP_MAX_BODY_BYTES": str(MAX_BODY_BYTES),
    "MASKGRASP_MAX_IMAGE_PIXELS": str(MAX_IMAGE_PIXELS),
    "MASKGRASP_MAX_IMAGE_SIDE": str(MAX_IMAGE_SIDE),
    "MASKGRASP_MAX_PROMPT_CHARS": str(MAX_PROMPT_CHARS),
    "MASKGRASP_MAX_TOP_K": str(MAX_TOP_K),
    "MASKGRASP_MAX_PROMPTS": str(MAX_PROMPTS),
    "MASKGRASP_PRESENCE_THRESHOLD": "0",
}
SMALL_PNG = encode(rgb_image(), "PNG")


@pytest.fixture(scope="module")
def server(tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with start_server(
        tiny_model_dir, env=LIMITS_ENV, log_dir=tmp_path_factory.mktemp("limits")
    ) as live:
        yield live


@pytest.fixture
def http(server: LiveServer) -> Iterator[httpx.Client]:
    with server.client() as client:
        yield client


def flat_png(width: int, height: int) -> bytes:
    """A real single-colour PNG of that size: tiny on the wire, width × height when decoded."""
    return encode(Image.new("RGB", (width, height), (90, 120, 150)), "PNG", optimize=True)


def npy_bomb(rows: int = 30000, columns: int = 30000) -> bytes:
    """A .npy depth whose header declares rows × columns float32 but carries 16 bytes."""
    header = str({"descr": "<f4", "fortran_order": False, "shape": (rows, columns)}).encode()
    header += b" " * (63 - (len(header) + 10) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + b"\x00" * 16


def with_depth(depth: bytes, filename: str) -> dict[str, object]:
    return raw_multipart(
        [
            ("image", "scene.png", "image/png", SMALL_PNG),
            ("prompt", None, None, PROMPT.encode()),
            ("depth", filename, "application/octet-stream", depth),
            *[(name, None, None, b"50") for name in ("fx", "fy", "cx", "cy")],
        ]
    )


def test_body_over_the_limit_is_refused_by_content_length(http: httpx.Client) -> None:
    noise = np.random.default_rng(0).integers(0, 256, (400, 400, 3), dtype=np.uint8)
    body = encode(Image.fromarray(noise), "PNG")
    assert len(body) > MAX_BODY_BYTES
    assert_error_shape(http.post("/grasp", **multipart(body)), 413, "payload_too_large")


def test_chunked_body_is_cut_off_at_the_limit(http: httpx.Client) -> None:
    def chunks() -> Iterator[bytes]:  # no Content-Length: the server must count as it reads
        yield b'{"prompt": "mug", "image": "'
        for _ in range(40):
            yield b"A" * 10_000

    response = http.post("/grasp", content=chunks(), headers={"content-type": "application/json"})
    assert_error_shape(response, 413, "payload_too_large")


def test_body_just_under_the_limit_is_served(http: httpx.Client) -> None:
    arguments = multipart(SMALL_PNG, fields={"padding": "x" * (MAX_BODY_BYTES - 60_000)})
    response = http.post("/grasp", **arguments)
    assert response.status_code == 200, response.text[:300]


@pytest.mark.parametrize(
    ("width", "height"),
    [(1001, 1000), (MAX_IMAGE_SIDE + 1, 10), (10, MAX_IMAGE_SIDE + 1), (30000, 30000)],
    ids=["pixels_over_limit", "width_over_side", "height_over_side", "bomb_30000x30000"],
)
def test_image_over_its_pixel_or_side_limit_is_refused(
    http: httpx.Client, width: int, height: int
) -> None:
    image = png_bomb(width, height) if width * height > 50_000_000 else flat_png(width, height)
    assert_error_shape(http.post("/grasp", **multipart(image)), 413, "image_too_large")


@pytest.mark.parametrize(
    ("width", "height"),
    [(1000, 1000), (MAX_IMAGE_SIDE, 10)],
    ids=["pixels_at_limit", "side_at_limit"],
)
def test_image_at_its_limit_is_served(http: httpx.Client, width: int, height: int) -> None:
    response = http.post("/grasp", **multipart(flat_png(width, height)))
    assert response.status_code == 200, response.text[:300]
    assert_grasp_answer(response.json(), width, height)


@pytest.mark.parametrize(
    ("depth", "filename"),
    [(png_bomb(30000, 30000), "depth.png"), (npy_bomb(), "depth.npy")],
    ids=["png_depth_bomb", "npy_depth_bomb"],
)
def test_depth_bombs_are_refused_before_decoding(
    http: httpx.Client, depth: bytes, filename: str
) -> None:
    assert_error_shape(http.post("/grasp", **with_depth(depth, filename)), 413, "depth_too_large")


def test_prompt_length_limit(http: httpx.Client) -> None:
    at_limit = http.post("/grasp", **multipart(SMALL_PNG, "m" * MAX_PROMPT_CHARS))
    assert at_limit.status_code == 200, at_limit.text[:300]
    over = http.post("/grasp", **multipart(SMALL_PNG, "m" * (MAX_PROMPT_CHARS + 1)))
    assert_error_shape(over, 422, "validation_error")


def test_top_k_range(http: httpx.Client) -> None:
    at_limit = http.post("/grasp", **multipart(SMALL_PNG, fields={"top_k": MAX_TOP_K}))
    assert at_limit.status_code == 200, at_limit.text[:300]
    assert 1 <= len(at_limit.json()["grasps"]) <= MAX_TOP_K
    one = http.post("/grasp", **multipart(SMALL_PNG, fields={"top_k": 1})).json()
    assert len(one["grasps"]) == 1
    for value in (0, MAX_TOP_K + 1):
        response = http.post("/grasp", **multipart(SMALL_PNG, fields={"top_k": value}))
        assert_error_shape(response, 422, "validation_error")


def test_prompt_count_limit(http: httpx.Client) -> None:
    prompts = [f"object number {index}" for index in range(MAX_PROMPTS + 1)]
    at_limit = http.post(
        "/grasp", json={"image": base64.b64encode(SMALL_PNG).decode(), "prompts": prompts[:-1]}
    )
    assert at_limit.status_code == 200 and len(at_limit.json()["results"]) == MAX_PROMPTS
    over = http.post(
        "/grasp", json={"image": base64.b64encode(SMALL_PNG).decode(), "prompts": prompts}
    )
    assert_error_shape(over, 422, "validation_error")


def test_memory_stays_flat_under_many_refused_requests(
    http: httpx.Client, server: LiveServer
) -> None:
    bad_requests = [
        multipart(png_bomb()),
        multipart(flat_png(MAX_IMAGE_SIDE + 1, 4)),
        with_depth(npy_bomb(), "depth.npy"),
        multipart(SMALL_PNG, "m" * 5000),
        multipart(SMALL_PNG, fields={"top_k": 10**9}),
        multipart(b"\x89PNG\r\n\x1a\n" + b"\x00" * 2000),
        {"content": b'{"image": "' + b"A" * 5000, "headers": {"content-type": "application/json"}},
        multipart(SMALL_PNG, fields={"padding": "y" * (MAX_BODY_BYTES + 10)}),
    ]

    def hammer(rounds: int) -> None:
        for _ in range(rounds):
            for arguments in bad_requests:
                status = http.post("/grasp", **arguments).status_code  # type: ignore[arg-type]
                assert 400 <= status < 500, status

    hammer(5)  # let allocator pools and caches settle first
    before = resident_memory_kib(server.process.pid)
    hammer(40)
    after = resident_memory_kib(server.process.pid)
    assert after - before < 20 * 1024, f"RSS grew from {before} to {after} KiB"
    assert http.get("/readyz").status_code == 200


@pytest.fixture(scope="module")
def timeout_server(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    env = {"MASKGRASP_REQUEST_TIMEOUT_S": "0.02"}
    with start_server(tiny_model_dir, env=env, log_dir=tmp_path_factory.mktemp("timeout")) as live:
        yield live


def test_request_over_the_timeout_gets_504_and_the_next_one_is_served(
    timeout_server: LiveServer,
) -> None:
    # Inflating and letterboxing 12 MP takes far longer than 20 ms on any CPU.
    slow = flat_png(4000, 3000)
    with timeout_server.client() as http:
        assert_error_shape(http.post("/grasp", **multipart(slow)), 504, "timeout")
        assert http.get("/healthz").status_code == 200
        # The timed-out inference still holds its slot until its thread ends (answering 504
        # meanwhile); after that small requests are served again.
        small = multipart(encode(rgb_image(8, 8), "PNG"))
        deadline = time.monotonic() + 20
        statuses: list[int] = []
        while time.monotonic() < deadline and 200 not in statuses:
            statuses.append(http.post("/grasp", **small).status_code)
            time.sleep(0.2)
        assert statuses[-1] == 200, statuses
        assert set(statuses) <= {200, 504}, statuses
