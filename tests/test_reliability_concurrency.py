"""No cross-talk under concurrency: many simultaneous requests with different images and
prompts (single and multi-prompt, cached and new prompts) each get exactly the answer the same
request gets alone. The server runs two inferences at once so the onnxruntime sessions and the
text cache are shared between threads for real.

Run: ``python -m pytest -q tests/test_reliability_concurrency.py``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from conftest import LiveServer, start_server
from test_reliability_support import encode, multipart, rgb_image

PROMPTS = [
    "pick up the red block",
    "grab the blue box by its left side",
    "the green thing",
    "PICK UP THE RED BLOCK",  # same cache entry as the first, by design
    "hand me the yellow cup please",
    "拿起杯子",
]


@pytest.fixture(scope="module")
def server(tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    env = {
        "MASKGRASP_MAX_CONCURRENT_INFERENCES": "2",
        "MASKGRASP_MAX_QUEUED_REQUESTS": "100",
        "MASKGRASP_PRESENCE_THRESHOLD": "0",
    }
    with start_server(
        tiny_model_dir, env=env, log_dir=tmp_path_factory.mktemp("concurrency")
    ) as live:
        yield live


def request_set() -> list[dict[str, Any]]:
    requests = []
    for index in range(12):
        image = encode(rgb_image(80 + 8 * index, 60 + 4 * index, seed=index), "PNG")
        if index % 4 == 3:
            prompts: str | list[str] = [PROMPTS[(index + k) % len(PROMPTS)] for k in range(3)]
        else:
            prompts = PROMPTS[index % len(PROMPTS)]
        requests.append(multipart(image, prompts, fields={"top_k": 3 + index % 3}))
    return requests


def essence(body: dict[str, Any]) -> list[Any]:
    """What must not change: per prompt, its text, presence and every grasp number."""
    answers = body.get("results", [body])
    return [
        (
            answer["prompt"],
            round(answer["presence"], 6),
            np.round(
                [
                    [
                        g["center"]["x"],
                        g["center"]["y"],
                        g["width"],
                        g["height"],
                        g["angle_rad"],
                        g["score"],
                    ]
                    for g in answer["grasps"]
                ],
                4,
            ).tolist(),
        )
        for answer in answers
    ] + [body["image"]]


async def fire_together(base_url: str, requests: list[dict[str, Any]]) -> list[httpx.Response]:
    async with httpx.AsyncClient(base_url=base_url, timeout=60.0) as client:
        return list(
            await asyncio.gather(*(client.post("/grasp", **arguments) for arguments in requests))
        )


def test_concurrent_answers_equal_the_answers_alone(server: LiveServer) -> None:
    requests = request_set()
    with server.client() as http:
        alone = []
        for arguments in requests:
            response = http.post("/grasp", **arguments)
            assert response.status_code == 200, response.text[:300]
            alone.append(essence(response.json()))
    assert len({str(answer) for answer in alone}) == len(alone), "requests must differ"
    # Each request three times, interleaved, all at once.
    together = asyncio.run(fire_together(server.base_url, requests * 3))
    assert [response.status_code for response in together] == [200] * len(together)
    for index, response in enumerate(together):
        assert essence(response.json()) == alone[index % len(requests)], (
            f"request {index % len(requests)}"
        )
    request_ids = [response.json()["request_id"] for response in together]
    assert len(set(request_ids)) == len(request_ids)
