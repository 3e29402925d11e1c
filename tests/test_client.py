"""maskgrasp_client against a real server on loopback: typed answers from every kind of image
input (path, bytes, array), several prompts, the async twin, retries on 503 honouring
Retry-After, and the mapping of error answers and transport failures onto GraspError.

The server has one inference slot and no queue (MASKGRASP_MAX_CONCURRENT_INFERENCES=1,
MASKGRASP_MAX_QUEUED_REQUESTS=0), so one slow request is enough to make it shed load.
Run: ``python -m pytest -q tests/test_client.py``.
"""

from __future__ import annotations

import asyncio
import io
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import LiveServer, free_port, start_server
from PIL import Image

from maskgrasp_client import AsyncGraspClient, GraspClient, GraspError, GraspResult, RetryPolicy

SCENE = np.random.default_rng(3).integers(0, 256, (72, 96, 3), dtype=np.uint8)


def flat_png(width: int, height: int) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (77, 77, 77)).save(buffer, "PNG", optimize=True)
    return buffer.getvalue()


# A small upload that holds the only inference slot for a long while (80 MP to inflate; at
# 30 MP a quiet machine sometimes freed the slot before the retrying client's first try).
SLOW_PNG = flat_png(10000, 8000)


@pytest.fixture(scope="module")
def server(tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    env = {
        "MASKGRASP_MAX_CONCURRENT_INFERENCES": "1",
        "MASKGRASP_MAX_QUEUED_REQUESTS": "0",
        "MASKGRASP_RETRY_AFTER_S": "1",
        "MASKGRASP_PRESENCE_THRESHOLD": "0",
        "MASKGRASP_MAX_IMAGE_PIXELS": "100000000",
    }
    with start_server(tiny_model_dir, env=env, log_dir=tmp_path_factory.mktemp("client")) as live:
        yield live


def rejected_overloaded(server: LiveServer) -> float:
    text = httpx.get(server.base_url + "/metrics", timeout=10).text
    match = re.search(
        r'^maskgrasp_rejected_requests_total\{reason="overloaded"\} (\S+)$', text, re.M
    )
    return float(match.group(1)) if match else 0.0


def check_result(result: GraspResult, width: int, height: int) -> None:
    assert isinstance(result, GraspResult)
    assert (result.image_width, result.image_height) == (width, height)
    assert result.request_id and result.model
    assert result.grasps and result.best is result.grasps[0]
    assert [grasp.rank for grasp in result.grasps] == list(range(1, len(result.grasps) + 1))
    for grasp in result.grasps:
        assert 0 <= grasp.center.x <= width and 0 <= grasp.center.y <= height
        assert len(grasp.corners) == 4 and len(grasp.as_array()) == 5
    assert set(result.timing_ms) >= {"decode", "text", "model", "postprocess", "total"}


def test_grasp_from_path_bytes_and_array(server: LiveServer, tmp_path: Path) -> None:
    path = tmp_path / "scene.jpg"
    Image.fromarray(SCENE).save(path, quality=95)
    with GraspClient(server.base_url) as client:
        from_path = client.grasp(path, "pick up the red block", top_k=3)
        from_bytes = client.grasp(path.read_bytes(), "pick up the red block", top_k=3)
        from_array = client.grasp(SCENE, "pick up the red block", top_k=2)
    for result in (from_path, from_bytes, from_array):
        check_result(result, 96, 72)
    assert len(from_path.grasps) <= 3 and len(from_array.grasps) <= 2
    assert from_path.grasps == from_bytes.grasps  # the same file, however it was given
    assert from_bytes.text_cached is True  # second time the prompt is seen


def test_votes_reach_the_service(server: LiveServer) -> None:
    """`votes` as a form field and in JSON: the same voted answer either way, and 422 beyond
    the service's maximum."""

    def model_inputs() -> float:
        text = httpx.get(f"{server.base_url}/metrics").text
        (line,) = [
            row for row in text.splitlines() if row.startswith("maskgrasp_model_inputs_total")
        ]
        return float(line.split()[-1])

    before = model_inputs()
    with GraspClient(server.base_url) as client:
        voted = client.grasp(SCENE, "pick up the red block", top_k=3, votes=4)
        as_json = client.grasp(SCENE, "pick up the red block", top_k=3, votes=4, encoding="json")
        with pytest.raises(GraspError) as refused:
            client.grasp(SCENE, "pick up the red block", votes=9)
    check_result(voted, 96, 72)
    assert voted.grasps == as_json.grasps
    assert voted.votes == as_json.votes == 4
    assert model_inputs() == before + 8  # 4 copies each; the refused request prepared none
    assert (refused.value.status, refused.value.code) == (422, "validation_error")


def test_several_prompts_and_gripper_limits(server: LiveServer) -> None:
    prompts = ["the red block", "the blue box", "something green"]
    with GraspClient(server.base_url) as client:
        result = client.grasp(SCENE, prompts, top_k=4)
        limited = client.grasp(SCENE, "the red block", max_opening_px=1.0)
    assert result.multi_prompt and [answer.prompt for answer in result.results] == prompts
    assert all(0.0 <= answer.presence <= 1.0 for answer in result.results)
    assert limited.grasps == () and limited.results[0].dropped_by_gripper_limits > 0


def test_async_client_concurrent_requests(server: LiveServer) -> None:
    async def run() -> list[GraspResult]:
        retry = RetryPolicy(max_retries=20, backoff_s=0.05, max_backoff_s=0.2)
        async with AsyncGraspClient(server.base_url, retry=retry) as client:
            assert (await client.ready())["status"] == "ready"
            return list(
                await asyncio.gather(*(client.grasp(SCENE, f"object {i}") for i in range(4)))
            )

    results = asyncio.run(run())
    for result in results:
        check_result(result, 96, 72)
    assert len({result.request_id for result in results}) == 4


def occupy_the_slot(server: LiveServer) -> threading.Thread:
    def slow() -> None:
        with GraspClient(server.base_url, retry=RetryPolicy(max_retries=0)) as client:
            client.grasp(SLOW_PNG, "hold the only slot")

    thread = threading.Thread(target=slow)
    thread.start()
    deadline = time.monotonic() + 10
    while in_flight(server) < 2 and time.monotonic() < deadline:  # the slow one + this probe
        time.sleep(0.01)
    time.sleep(0.05)  # its small body parsed, it holds the slot while the 30 MP inflate
    return thread


def in_flight(server: LiveServer) -> float:
    text = httpx.get(server.base_url + "/metrics", timeout=10).text
    match = re.search(r"^maskgrasp_in_flight_requests (\S+)$", text, re.M)
    return float(match.group(1)) if match else 0.0


def test_overloaded_without_retries_raises_the_typed_503(server: LiveServer) -> None:
    thread = occupy_the_slot(server)
    try:
        with (
            GraspClient(server.base_url, retry=RetryPolicy(max_retries=0)) as client,
            pytest.raises(GraspError) as caught,
        ):
            client.grasp(SCENE, "the red block")
    finally:
        thread.join(60)
    error = caught.value
    assert (error.status, error.code, error.retry_after) == (503, "overloaded", 1.0)
    assert error.request_id


def test_retries_on_503_honouring_retry_after_then_succeeds(server: LiveServer) -> None:
    rejected_before = rejected_overloaded(server)
    thread = occupy_the_slot(server)
    started = time.perf_counter()
    try:
        retry = RetryPolicy(max_retries=30, backoff_s=0.01, max_backoff_s=5.0)
        with GraspClient(server.base_url, retry=retry) as client:
            result = client.grasp(SCENE, "the red block")
    finally:
        thread.join(60)
    check_result(result, 96, 72)
    assert rejected_overloaded(server) > rejected_before, "the client never met a 503"
    # Retry-After is 1 s: after a 503 the client waited that long, not its 10 ms backoff.
    assert time.perf_counter() - started >= 1.0


@pytest.mark.parametrize(
    ("call", "status", "code"),
    [
        (lambda c: c.grasp(SCENE, ""), 422, "validation_error"),
        (lambda c: c.grasp(SCENE, "mug", top_k=0), 422, "validation_error"),
        (lambda c: c.grasp(b"definitely not an image", "mug"), 400, "invalid_image"),
        (lambda c: c.grasp(SCENE, "mug", max_opening_px=-1.0), 422, "validation_error"),
    ],
    ids=["empty_prompt", "top_k_zero", "undecodable_image", "negative_opening"],
)
def test_error_answers_map_to_grasp_error(
    server: LiveServer, call: object, status: int, code: str
) -> None:
    with GraspClient(server.base_url) as client, pytest.raises(GraspError) as caught:
        call(client)  # type: ignore[operator]
    assert (caught.value.status, caught.value.code) == (status, code)
    assert caught.value.message and caught.value.request_id


def test_connection_errors_are_retried_then_raised() -> None:
    closed = f"http://127.0.0.1:{free_port()}"
    retry = RetryPolicy(max_retries=3, backoff_s=0.1, max_backoff_s=1.0)
    started = time.perf_counter()
    with GraspClient(closed, retry=retry) as client, pytest.raises(GraspError) as caught:
        client.health()
    assert (caught.value.status, caught.value.code) == (0, "connection_error")
    # Three backoffs of at least 0.05, 0.1 and 0.2 s (jitter halves at most) were waited.
    assert time.perf_counter() - started >= 0.35


def test_visualize_health_and_model_info(server: LiveServer) -> None:
    with GraspClient(server.base_url) as client:
        png = client.visualize(SCENE, "the red block")
        assert client.health()["status"] == "ok"
        info = client.model_info()
    assert png.startswith(b"\x89PNG") and Image.open(io.BytesIO(png)).size[0] == 96
    assert info["card"]["name"] == "tiny"
