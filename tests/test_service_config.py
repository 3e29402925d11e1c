"""Service behaviour that depends on configuration, each on its own real server:
presence threshold (found / not found), API key (the demo page stays open), CORS, streamed
body limit, JSON `attention` for visualize, and the request timeout 504 (its slot given back).

    python -m pytest -q tests/test_service_config.py
"""

from __future__ import annotations

import base64
import concurrent.futures
import io
import time
from pathlib import Path

import httpx
from conftest import start_server
from PIL import Image


def png(width: int = 48, height: int = 32) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height), (90, 140, 30)).save(buffer, "PNG")
    return buffer.getvalue()


def grasp(base_url: str, image: bytes, headers: dict[str, str] | None = None) -> httpx.Response:
    return httpx.post(
        base_url + "/grasp",
        files={"image": ("i.png", image, "image/png")},
        data={"prompt": "the green block"},
        headers=headers,
        timeout=30,
    )


def test_presence_threshold_decides_found(tiny_model_dir: Path) -> None:
    with start_server(tiny_model_dir, env={"MASKGRASP_PRESENCE_THRESHOLD": "0"}) as server:
        present = grasp(server.base_url, png()).json()
    with start_server(tiny_model_dir, env={"MASKGRASP_PRESENCE_THRESHOLD": "1"}) as server:
        absent = grasp(server.base_url, png()).json()
    assert present["found"] is True and len(present["grasps"]) > 0
    assert present["presence_threshold"] == 0 and absent["presence_threshold"] == 1
    assert absent["found"] is False and absent["grasps"] == []
    assert absent["presence"] == present["presence"] and 0 < absent["presence"] < 1


def test_api_key_cors_and_streamed_body_limit(tiny_model_dir: Path) -> None:
    env = {
        "MASKGRASP_API_KEY": "s3cret",
        "MASKGRASP_CORS_ORIGINS": '["http://robot.local"]',
        "MASKGRASP_MAX_BODY_BYTES": "4096",
    }
    with start_server(tiny_model_dir, env=env) as server:
        base = server.base_url
        assert httpx.get(base + "/healthz").status_code == 200  # health stays open
        refused = grasp(base, png())
        assert refused.status_code == 401 and refused.json()["error"]["code"] == "unauthorized"
        wrong = grasp(base, png(), headers={"X-API-Key": "nope"})
        assert wrong.status_code == 401
        assert grasp(base, png(), headers={"X-API-Key": "s3cret"}).status_code == 200
        assert grasp(base, png(), headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert httpx.get(base + "/metrics").status_code == 401
        # The browser loads the page without a key; the page sends it with each /grasp.
        for path in ("/", "/static/app.js", "/static/style.css"):
            assert httpx.get(base + path).status_code == 200, path
        assert httpx.get(base + "/static/app.js", headers={"X-API-Key": "nope"}).status_code == 200
        preflight = httpx.options(
            base + "/grasp",
            headers={"Origin": "http://robot.local", "Access-Control-Request-Method": "POST"},
        )
        assert preflight.headers["access-control-allow-origin"] == "http://robot.local"

        def chunks():  # no Content-Length: the limit must cut the stream itself
            for _ in range(64):
                yield b"x" * 1024

        streamed = httpx.post(
            base + "/grasp",
            content=chunks(),
            headers={"X-API-Key": "s3cret", "Content-Type": "application/json"},
        )
        assert streamed.status_code == 413
        assert streamed.json()["error"]["code"] == "payload_too_large"
        declared = grasp(base, png(200, 200) + b"\0" * 8000, headers={"X-API-Key": "s3cret"})
        assert declared.status_code == 413
        assert grasp(base, png(), headers={"X-API-Key": "s3cret"}).status_code == 200


def test_json_visualize_carries_attention(tiny_model_dir: Path) -> None:
    body = {"image": base64.b64encode(png()).decode(), "prompt": "the green block"}
    with start_server(tiny_model_dir, env={"MASKGRASP_PRESENCE_THRESHOLD": "0"}) as server:
        url = server.base_url + "/grasp/visualize"
        plain = httpx.post(url, json={**body, "attention": False}, timeout=30)
        heat = httpx.post(url, json={**body, "attention": True}, timeout=30)
        by_query = httpx.post(url, json=body, params={"attention": "true"}, timeout=30)
        # /grasp takes the same body (the field is documented as visualize-only) and ignores it.
        grasps = httpx.post(server.base_url + "/grasp", json={**body, "attention": True})
        wrong_type = httpx.post(url, json={**body, "attention": "sometimes"}, timeout=30)
    for answer in (plain, heat, by_query):
        assert answer.status_code == 200, answer.text[:300]
        assert answer.headers["content-type"] == "image/png"
    assert heat.content != plain.content, "attention=true drew the same picture"
    assert heat.content == by_query.content
    assert grasps.status_code == 200 and grasps.json()["grasps"]
    assert wrong_type.status_code == 422
    assert wrong_type.json()["error"]["code"] == "validation_error"


def test_slow_requests_are_504_and_give_their_slot_back(default_model_dir: Path) -> None:
    # Whether a concurrent request meets a held slot (503) depends on timing here; the 503
    # itself is pinned down over raw sockets in tests/test_service_admission.py.
    env = {
        "MASKGRASP_MAX_CONCURRENT_INFERENCES": "1",
        "MASKGRASP_MAX_QUEUED_REQUESTS": "0",
        "MASKGRASP_REQUEST_TIMEOUT_S": "0.001",  # far below one model run (≥ 7 ms)
    }
    buffer = io.BytesIO()
    Image.new("RGB", (1600, 1200), (120, 80, 60)).save(buffer, "JPEG")
    image = buffer.getvalue()
    with start_server(default_model_dir, env=env) as server:
        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            responses = list(pool.map(lambda _: grasp(server.base_url, image), range(8)))
        statuses = sorted(response.status_code for response in responses)
        assert set(statuses) <= {503, 504} and 504 in statuses, statuses
        for response in responses:
            assert response.json()["error"]["code"] in ("overloaded", "timeout")
            if response.json()["error"]["code"] == "overloaded":
                assert response.headers["retry-after"] == "1"
        # The slot comes back once a timed-out request's threads are done (a model run at
        # most): a later request is admitted again, and times out too.
        for _ in range(3):
            give_up = time.monotonic() + 10.0
            while (response := grasp(server.base_url, image)).status_code == 503:
                assert time.monotonic() < give_up, "the slot never came back"
                time.sleep(0.05)
            assert response.status_code == 504, response.text
        assert httpx.get(server.base_url + "/healthz").status_code == 200
