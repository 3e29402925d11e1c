"""Overload shedding, API-key auth, CORS and graceful shutdown of a live server.

- Overload: with one inference slot and no queue, requests beyond it get 503 `overloaded`
  with Retry-After at once, while the running one completes; afterwards the server serves.
- Auth: MASKGRASP_API_KEY makes /grasp need `X-API-Key` or `Authorization: Bearer` (401 in
  the JSON shape otherwise); health endpoints stay open unless MASKGRASP_AUTH_HEALTH is set.
- CORS: preflights from a configured origin are answered, other origins are not.
- Shutdown: SIGTERM while a request is in flight (its body still uploading): the request
  completes with 200, new connections are refused, the process exits 0.

Run: ``python -m pytest -q tests/test_reliability_service.py``.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from conftest import LiveServer, start_server
from PIL import Image
from test_reliability_support import (
    PROMPT,
    assert_error_shape,
    assert_grasp_answer,
    encode,
    multipart,
    rgb_image,
    with_headers,
)

SMALL_PNG = encode(rgb_image(), "PNG")
# A tiny upload that takes the one inference slot for a long while: 30 MP to inflate and resize.
SLOW_PNG = encode(Image.new("RGB", (6000, 5000), (40, 90, 160)), "PNG", optimize=True)
ORIGIN = "http://localhost:3000"
API_KEY = "s3cret-key-for-tests"


@pytest.fixture(scope="module")
def overload_server(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    env = {"MASKGRASP_MAX_CONCURRENT_INFERENCES": "1", "MASKGRASP_MAX_QUEUED_REQUESTS": "0"}
    with start_server(tiny_model_dir, env=env, log_dir=tmp_path_factory.mktemp("overload")) as live:
        yield live


async def _burst(
    base_url: str, count: int
) -> tuple[httpx.Response, list[tuple[httpx.Response, float]]]:
    async with httpx.AsyncClient(base_url=base_url, timeout=60.0) as client:
        slow = asyncio.create_task(client.post("/grasp", **multipart(SLOW_PNG)))
        await asyncio.sleep(0.3)  # the slow request is uploaded and decoding by now

        async def timed() -> tuple[httpx.Response, float]:
            started = time.perf_counter()
            response = await client.post("/grasp", **multipart(SMALL_PNG))
            return response, time.perf_counter() - started

        others = await asyncio.gather(*(timed() for _ in range(count)))
        return await slow, list(others)


def test_overload_answers_503_with_retry_after_at_once(overload_server: LiveServer) -> None:
    slow, others = asyncio.run(_burst(overload_server.base_url, 8))
    assert slow.status_code == 200, slow.text[:300]
    assert_grasp_answer(slow.json(), 6000, 5000)
    statuses = [response.status_code for response, _ in others]
    assert set(statuses) <= {200, 503}, statuses
    rejected = [(response, seconds) for response, seconds in others if response.status_code == 503]
    assert rejected, f"nothing was shed while the only slot was busy: {statuses}"
    for response, seconds in rejected:
        assert_error_shape(response, 503, "overloaded")
        assert int(response.headers["retry-after"]) >= 0
        assert seconds < 0.25, f"a 503 took {seconds:.3f} s"
    with overload_server.client() as http:
        assert http.post("/grasp", **multipart(SMALL_PNG)).status_code == 200


@pytest.fixture(scope="module")
def auth_server(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    env = {"MASKGRASP_API_KEY": API_KEY, "MASKGRASP_CORS_ORIGINS": f'["{ORIGIN}"]'}
    with start_server(tiny_model_dir, env=env, log_dir=tmp_path_factory.mktemp("auth")) as live:
        yield live


@pytest.mark.parametrize(
    "headers",
    [
        {},
        {"X-API-Key": "wrong"},
        {"Authorization": "Bearer wrong"},
        {"Authorization": API_KEY},
        {"X-API-Key": ""},
    ],
    ids=["no_key", "wrong_x_api_key", "wrong_bearer", "key_without_bearer", "empty_key"],
)
def test_grasp_without_a_valid_key_is_401(auth_server: LiveServer, headers: dict[str, str]) -> None:
    with auth_server.client() as http:
        response = http.post("/grasp", **with_headers(multipart(SMALL_PNG), headers))
        assert_error_shape(response, 401, "unauthorized")
        assert http.get("/v1/model", headers=headers).status_code == 401


@pytest.mark.parametrize(
    "headers",
    [{"X-API-Key": API_KEY}, {"Authorization": f"Bearer {API_KEY}"}],
    ids=["x_api_key", "bearer"],
)
def test_grasp_with_the_key_is_served(auth_server: LiveServer, headers: dict[str, str]) -> None:
    with auth_server.client() as http:
        response = http.post("/grasp", **with_headers(multipart(SMALL_PNG), headers))
        assert response.status_code == 200, response.text[:300]
        assert_grasp_answer(response.json(), 96, 72)


def test_health_endpoints_stay_open_by_default(auth_server: LiveServer) -> None:
    with auth_server.client() as http:
        assert http.get("/healthz").status_code == 200
        assert http.get("/readyz").status_code == 200


def test_health_endpoints_need_the_key_when_configured(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    env = {"MASKGRASP_API_KEY": API_KEY, "MASKGRASP_AUTH_HEALTH": "true"}
    headers = {"X-API-Key": API_KEY}
    with (
        start_server(
            tiny_model_dir,
            env=env,
            wait_for=("/healthz", 401),
            log_dir=tmp_path_factory.mktemp("auth_health"),
        ) as live,
        live.client() as http,
    ):
        assert_error_shape(http.get("/healthz"), 401, "unauthorized")
        assert_error_shape(http.get("/readyz"), 401, "unauthorized")
        assert http.get("/healthz", headers=headers).status_code == 200


def test_cors_preflight_from_an_allowed_origin(auth_server: LiveServer) -> None:
    preflight = {
        "Origin": ORIGIN,
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "x-api-key, content-type",
    }
    with auth_server.client() as http:
        response = http.options("/grasp", headers=preflight)
        assert response.status_code == 200, response.text
        assert response.headers["access-control-allow-origin"] == ORIGIN
        assert "POST" in response.headers["access-control-allow-methods"]
        allowed = response.headers["access-control-allow-headers"].lower()
        assert "x-api-key" in allowed and "content-type" in allowed
        # The browser must be able to read error answers and the request id too.
        refused = http.post("/grasp", **with_headers(multipart(SMALL_PNG), {"Origin": ORIGIN}))
        assert_error_shape(refused, 401, "unauthorized")
        assert refused.headers["access-control-allow-origin"] == ORIGIN
        assert "x-request-id" in refused.headers.get("access-control-expose-headers", "").lower()


def test_cors_preflight_from_another_origin_is_refused(auth_server: LiveServer) -> None:
    preflight = {"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"}
    with auth_server.client() as http:
        response = http.options("/grasp", headers=preflight)
        assert response.status_code == 400
        assert "access-control-allow-origin" not in response.headers


def test_sigterm_finishes_the_request_in_flight_and_exits_0(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    arguments = multipart(SMALL_PNG, PROMPT)
    body: bytes = arguments["content"]
    headers = {**arguments["headers"], "content-length": str(len(body))}
    sent_first_half = threading.Event()

    def slow_upload() -> Iterator[bytes]:
        yield body[: len(body) // 2]
        sent_first_half.set()
        time.sleep(1.5)  # SIGTERM arrives while the server is still reading this body
        yield body[len(body) // 2 :]

    outcome: dict[str, object] = {}

    def client() -> None:
        with httpx.Client(base_url=live.base_url, timeout=30.0) as http:
            outcome["response"] = http.post("/grasp", content=slow_upload(), headers=headers)

    with start_server(tiny_model_dir, log_dir=tmp_path_factory.mktemp("shutdown")) as live:
        thread = threading.Thread(target=client)
        thread.start()
        assert sent_first_half.wait(10)
        time.sleep(0.2)
        live.process.send_signal(signal.SIGTERM)
        time.sleep(0.4)
        with pytest.raises(httpx.TransportError):  # no longer accepting
            httpx.get(live.base_url + "/healthz", timeout=2.0)
        thread.join(30)
        response = outcome["response"]
        assert isinstance(response, httpx.Response)
        assert response.status_code == 200, response.text[:300]
        assert_grasp_answer(response.json(), 96, 72)
        assert live.process.wait(timeout=30) == 0, live.log()
