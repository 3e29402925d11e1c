"""The grasp service over real HTTP: a uvicorn subprocess (torch blocked) on models/default.

Both encodings, response shape and units, several prompts, the text cache, /metrics, health
and model endpoints, every 4xx the API documents, and openapi.json drift.

    python -m pytest -q tests/test_service_api.py
"""

from __future__ import annotations

import base64
import io
import json
import re
import subprocess
import sys
import uuid

import httpx
import numpy as np
import pytest
from conftest import REPO_ROOT, LiveServer
from PIL import Image

from service.schemas import GraspResponse, MultiGraspResponse


def encoded(image: Image.Image, image_format: str) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, image_format)
    return buffer.getvalue()


def scene(width: int = 640, height: int = 480) -> Image.Image:
    rng = np.random.default_rng(5)
    pixels = np.full((height, width, 3), 180, np.uint8)
    pixels[100:220, 200:330] = (200, 40, 40)
    pixels += rng.integers(0, 20, pixels.shape, dtype=np.uint8)
    return Image.fromarray(pixels)


JPEG = encoded(scene(), "JPEG")


def post_multipart(
    server: LiveServer,
    fields: dict[str, str | list[str]],
    image: bytes = JPEG,
    **kwargs,
) -> httpx.Response:  # type: ignore[no-untyped-def]
    with server.client() as client:
        return client.post(
            "/grasp", files={"image": ("scene.jpg", image, "image/jpeg")}, data=fields, **kwargs
        )


def post_json(server: LiveServer, body: dict[str, object]) -> httpx.Response:
    with server.client() as client:
        return client.post("/grasp", json=body)


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def assert_error(response: httpx.Response, status: int, code: str | None = None) -> None:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message"}
    if code is not None:
        assert body["error"]["code"] == code, body


def test_multipart_single_prompt_answer(live_server: LiveServer) -> None:
    response = post_multipart(live_server, {"prompt": "the red mug", "top_k": "3"})
    assert response.status_code == 200, response.text
    body = GraspResponse.model_validate(response.json())
    assert body.image.width == 640 and body.image.height == 480
    assert body.model.name == "default" and body.prompt == "the red mug"
    assert response.headers["x-request-id"] == body.request_id
    assert len(body.grasps) <= 3
    if body.found:
        assert [g.rank for g in body.grasps] == list(range(1, len(body.grasps) + 1))
        scores = [g.score for g in body.grasps]
        assert scores == sorted(scores, reverse=True) and all(0 < s < 1 for s in scores)
    for grasp in body.grasps:
        assert 0 <= grasp.center.x < 640 and 0 <= grasp.center.y < 480
        assert grasp.angle_deg == pytest.approx(np.degrees(grasp.angle_rad))
        assert -np.pi / 2 <= grasp.angle_rad < np.pi / 2 and len(grasp.corners) == 4
    assert set(body.timing_ms.model_dump()) == {"decode", "text", "model", "postprocess", "total"}
    assert body.timing_ms.total >= body.timing_ms.model > 0


def test_json_and_multipart_give_the_same_answer(live_server: LiveServer) -> None:
    for image_format in ("PNG", "WEBP", "BMP"):
        image = encoded(scene(200, 300), image_format)
        via_json = post_json(live_server, {"image": b64(image), "prompt": "a banana", "top_k": 2})
        with live_server.client() as client:
            via_form = client.post(
                "/grasp",
                files={"image": ("x", image, "application/octet-stream")},
                data={"prompt": "a banana", "top_k": "2"},
            )
        assert via_json.status_code == via_form.status_code == 200, via_json.text
        first, second = via_json.json(), via_form.json()
        assert first["image"] == {"width": 200, "height": 300}
        assert first["grasps"] == second["grasps"] and first["presence"] == second["presence"]
    data_url = "data:image/png;base64," + b64(encoded(scene(64, 64), "PNG"))
    assert post_json(live_server, {"image": data_url, "prompt": "a cup"}).status_code == 200


def test_several_prompts_share_one_image(live_server: LiveServer) -> None:
    prompts = ["the red mug", "a banana", "pick up the scissors by the handle"]
    answers = [
        post_json(live_server, {"image": b64(JPEG), "prompts": prompts, "top_k": 2}),
        post_multipart(live_server, {"prompt": prompts, "top_k": "2"}),
        post_multipart(live_server, {"prompts": json.dumps(prompts), "top_k": "2"}),
    ]
    bodies = []
    for response in answers:
        assert response.status_code == 200, response.text
        body = MultiGraspResponse.model_validate(response.json())
        assert [result.prompt for result in body.results] == prompts
        bodies.append(response.json()["results"])
    single = post_json(live_server, {"image": b64(JPEG), "prompt": prompts[1], "top_k": 2}).json()
    for body in bodies:
        assert body[1]["presence"] == pytest.approx(single["presence"], abs=1e-5)
        for batched, alone in zip(body[1]["grasps"], single["grasps"], strict=True):
            assert batched["center"]["x"] == pytest.approx(alone["center"]["x"], abs=1e-2)


def test_text_cache_miss_then_hit_and_metrics_move(live_server: LiveServer) -> None:
    prompt = f"the object number {uuid.uuid4().hex[:8]}"
    with live_server.client() as client:
        before = client.get("/metrics").text
    first = post_multipart(live_server, {"prompt": prompt}).json()
    second = post_multipart(live_server, {"prompt": "  " + prompt.upper() + "  "}).json()
    assert first["text_cached"] is False and second["text_cached"] is True
    assert second["timing_ms"]["text"] < first["timing_ms"]["text"]
    with live_server.client() as client:
        after = client.get("/metrics").text
        cache = client.get("/v1/model").json()["service"]["text_cache"]

    def value(text: str, name: str) -> float:
        match = re.search(rf"^{re.escape(name)} ([0-9.e+]+)$", text, re.MULTILINE)
        return float(match.group(1)) if match else 0.0

    grasp_ok = 'maskgrasp_requests_total{method="POST",route="/grasp",status="200"}'
    assert value(after, grasp_ok) >= value(before, grasp_ok) + 2
    assert (
        value(after, "maskgrasp_text_cache_hits_total")
        >= value(before, "maskgrasp_text_cache_hits_total") + 1
    )
    assert (
        value(after, "maskgrasp_text_cache_misses_total")
        >= value(before, "maskgrasp_text_cache_misses_total") + 1
    )
    assert 'maskgrasp_stage_duration_seconds_count{stage="model"}' in after
    assert "maskgrasp_in_flight_requests" in after
    assert cache["hits"] >= 1 and cache["misses"] >= 1


def test_gripper_limits_drop_before_ranking(live_server: LiveServer) -> None:
    free = post_multipart(live_server, {"prompt": "the red mug", "top_k": "50"}).json()
    assert free["dropped_by_gripper_limits"] == 0
    limit = 40.0
    limited = post_multipart(
        live_server, {"prompt": "the red mug", "top_k": "50", "max_opening_px": str(limit)}
    ).json()
    assert limited["candidates"] == free["candidates"]
    assert limited["dropped_by_gripper_limits"] > 0
    assert all(grasp["width"] <= limit for grasp in limited["grasps"])
    none_left = post_json(
        live_server, {"image": b64(JPEG), "prompt": "the red mug", "min_jaw_px": 1e6}
    ).json()
    assert (
        none_left["grasps"] == []
        and none_left["dropped_by_gripper_limits"] == none_left["candidates"]
    )


def test_health_ready_model_and_unknown_route(live_server: LiveServer) -> None:
    with live_server.client() as client:
        assert client.get("/healthz").json() == {"status": "ok"}
        ready = client.get("/readyz")
        assert ready.status_code == 200 and ready.json()["status"] == "ready"
        model = client.get("/v1/model").json()
        assert model["card"]["name"] == "default" and "files" in model["card"]
        assert model["service"]["measured_latency_ms"]["grasp_network_ms"] > 0
        assert_error(client.get("/nowhere"), 404, "not_found")
        assert_error(client.get("/grasp"), 405, "method_not_allowed")


def test_bad_images_are_400_413_415(live_server: LiveServer) -> None:
    assert_error(
        post_multipart(live_server, {"prompt": "a"}, image=b"not an image"), 400, "invalid_image"
    )
    assert_error(
        post_multipart(live_server, {"prompt": "a"}, image=JPEG[: len(JPEG) // 3]),
        400,
        "invalid_image",
    )
    assert_error(post_json(live_server, {"image": "%%%", "prompt": "a"}), 400, "invalid_image")
    assert_error(post_multipart(live_server, {"prompt": "a"}, image=b""), 400, "invalid_image")
    # A 1-bit PNG of 50 megapixels is a few kilobytes: refused from its header.
    bomb = encoded(Image.new("1", (10_000, 5_000)), "PNG")
    assert len(bomb) < 100_000
    assert_error(post_multipart(live_server, {"prompt": "a"}, image=bomb), 413, "image_too_large")
    too_wide = encoded(Image.new("L", (13_000, 2)), "PNG")
    assert_error(
        post_multipart(live_server, {"prompt": "a"}, image=too_wide), 413, "image_too_large"
    )
    gif = encoded(scene(32, 32), "GIF")
    assert_error(
        post_multipart(live_server, {"prompt": "a"}, image=gif), 415, "unsupported_image_format"
    )
    with live_server.client() as client:
        plain = client.post("/grasp", content=b"hello", headers={"content-type": "text/plain"})
        assert_error(plain, 415, "unsupported_media_type")
        assert_error(client.post("/grasp", content=b"hello"), 415, "unsupported_media_type")
        broken = client.post("/grasp", content=b"{", headers={"content-type": "application/json"})
        assert_error(broken, 400, "invalid_json")


@pytest.mark.parametrize(
    "body",
    [
        {},
        {"prompt": "a"},
        {"image": "IMAGE"},
        {"image": "IMAGE", "prompt": ""},
        {"image": "IMAGE", "prompt": "   "},
        {"image": "IMAGE", "prompt": "x" * 257},
        {"image": "IMAGE", "prompt": "bad\x00prompt"},
        {"image": "IMAGE", "prompt": "bell\x07"},
        {"image": "IMAGE", "prompt": "a", "top_k": 0},
        {"image": "IMAGE", "prompt": "a", "top_k": 51},
        {"image": "IMAGE", "prompt": "a", "top_k": "many"},
        {"image": "IMAGE", "prompt": "a", "top_k": 2.5},
        {"image": "IMAGE", "prompt": "a", "max_opening_px": -3},
        {"image": "IMAGE", "prompt": "a", "prompts": ["b"]},
        {"image": "IMAGE", "prompts": []},
        {"image": "IMAGE", "prompts": ["a"] * 17},
        {"image": "IMAGE", "prompts": ["a", 3]},
        {"image": "IMAGE", "prompt": "a", "max_opening_m": 0.05},
        {"image": "IMAGE", "prompt": "a", "unknown_field": 1},
        ["not", "an", "object"],
    ],
)
def test_invalid_json_fields_are_422(live_server: LiveServer, body: object) -> None:
    small = b64(encoded(scene(32, 32), "PNG"))
    if isinstance(body, dict) and body.get("image") == "IMAGE":
        body = {**body, "image": small}
    with live_server.client() as client:
        assert_error(client.post("/grasp", json=body), 422, "validation_error")


def test_invalid_multipart_fields_are_422(live_server: LiveServer) -> None:
    assert_error(post_multipart(live_server, {}), 422, "validation_error")
    assert_error(post_multipart(live_server, {"prompt": ""}), 422, "validation_error")
    assert_error(post_multipart(live_server, {"prompt": "a", "top_k": "x"}), 422)
    assert_error(post_multipart(live_server, {"prompts": "not json"}), 422)
    assert_error(post_multipart(live_server, {"prompt": "a", "min_jaw_px": "nan"}), 422)
    with live_server.client() as client:
        no_image = client.post("/grasp", data={"prompt": "a"}, files={"other": ("f", b"x")})
        assert_error(no_image, 422, "validation_error")
        image_as_text = client.post(
            "/grasp", data={"prompt": "a", "image": "abc"}, files={"f": ("f", b"x")}
        )
        assert_error(image_as_text, 422, "validation_error")


def test_openapi_json_is_current_and_served(live_server: LiveServer) -> None:
    completed = subprocess.run(
        [sys.executable, "scripts/dump_openapi.py", "--check"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 0, completed.stderr
    committed = json.loads((REPO_ROOT / "openapi.json").read_text())
    with live_server.client() as client:
        assert client.get("/openapi.json").json() == committed
    grasp = committed["paths"]["/grasp"]["post"]
    assert set(grasp["requestBody"]["content"]) == {"multipart/form-data", "application/json"}
    assert {"400", "401", "413", "415", "422", "500", "503", "504"} <= set(grasp["responses"])
