"""X-Maskgrasp-Replica in single-process mode (``python -m service``), on a real server.

Every answer carries it: a grasp, a validation error, a 404, health checks, a refused API key
and a CORS preflight. By default it is hostname-pid of the serving process; MASKGRASP_REPLICA_ID
(a pod name in deploy/deployment.yaml) replaces it. Client-sent X-Request-ID is kept.

    python -m pytest -q tests/test_cluster_header.py
"""

from __future__ import annotations

import io
import os
import socket
from pathlib import Path

import pytest
from conftest import start_server
from PIL import Image
from pydantic import ValidationError

from service.settings import Settings

HEADER = "x-maskgrasp-replica"
ORIGIN = "http://robot-console.local"


def jpeg() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (160, 120), (90, 140, 200)).save(buffer, "JPEG")
    return buffer.getvalue()


def test_every_answer_names_the_process(default_model_dir: Path) -> None:
    with start_server(default_model_dir) as server, server.client() as client:
        expected = f"{socket.gethostname()}-{server.process.pid}"
        answered = client.post(
            "/grasp",
            files={"image": ("a.jpg", jpeg(), "image/jpeg")},
            data={"prompt": "the blue box"},
            headers={"X-Request-ID": "cell-7.request-42"},
        )
        assert answered.status_code == 200, answered.text
        assert answered.json()["request_id"] == "cell-7.request-42"
        assert answered.headers["x-request-id"] == "cell-7.request-42"
        invalid = client.post("/grasp", files={"image": ("a.jpg", jpeg(), "image/jpeg")})
        assert invalid.status_code == 422
        responses = [answered, invalid, client.get("/nowhere"), client.get("/readyz")]
        responses.append(client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"}))
        assert responses[-1].headers["x-request-id"] != "bad id with spaces"
        assert [response.headers.get(HEADER) for response in responses] == [expected] * 5


def test_replica_id_from_the_environment(default_model_dir: Path) -> None:
    env = {
        "MASKGRASP_REPLICA_ID": "maskgrasp-7d9f-abcde",
        "MASKGRASP_API_KEY": "secret",
        "MASKGRASP_CORS_ORIGINS": f'["{ORIGIN}"]',
    }
    with start_server(default_model_dir, env=env) as server, server.client() as client:
        refused = client.post("/grasp", data={"prompt": "a mug"})
        assert refused.status_code == 401
        preflight = client.options(
            "/grasp",
            headers={"Origin": ORIGIN, "Access-Control-Request-Method": "POST"},
        )
        assert preflight.status_code == 200
        for response in (refused, preflight, client.get("/healthz")):
            assert response.headers[HEADER] == "maskgrasp-7d9f-abcde"
        assert refused.headers.get("access-control-allow-origin") is None  # no Origin sent
        with_origin = client.post("/grasp", data={"prompt": "a mug"}, headers={"Origin": ORIGIN})
        exposed = with_origin.headers["access-control-expose-headers"].lower()
        assert HEADER in exposed


def test_replica_id_is_refused_when_it_cannot_be_a_header() -> None:
    with pytest.raises(ValidationError):
        Settings(replica_id="two words")
    assert Settings(replica_id="").resolved_replica_id() == f"{socket.gethostname()}-{os.getpid()}"
