"""Faults on real servers: a missing or truncated model file (never ready, says why, stays
alive), an onnxruntime failure on one request (500 for it, the next works), and a graceful
SIGTERM (the request in flight completes, exit status 0).

    python -m pytest -q tests/test_service_faults.py
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import signal
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import onnx
from conftest import start_server
from onnx import TensorProto, helper
from PIL import Image


def png() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (40, 30), (10, 200, 90)).save(buffer, "PNG")
    return buffer.getvalue()


def post(base_url: str, prompt: str, image: bytes | None = None) -> httpx.Response:
    return httpx.post(
        base_url + "/grasp",
        files={"image": ("i.png", image or png(), "image/png")},
        data={"prompt": prompt},
        timeout=60,
    )


def rewrite_card_entry(folder: Path, relative: str) -> None:
    card = json.loads((folder / "card.json").read_text())
    data = (folder / relative).read_bytes()
    card["files"][relative] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    (folder / "card.json").write_text(json.dumps(card))


def test_missing_or_truncated_model_file_never_gets_ready(
    tiny_model_dir: Path, tmp_path: Path
) -> None:
    missing = shutil.copytree(tiny_model_dir, tmp_path / "missing")
    (missing / "text_encoder.onnx").unlink()
    truncated = shutil.copytree(tiny_model_dir, tmp_path / "truncated")
    data = (truncated / "grasp_decoder.onnx").read_bytes()
    (truncated / "grasp_decoder.onnx").write_bytes(data[:1000])
    for folder, reason in ((missing, "missing model file"), (truncated, "bytes")):
        with start_server(folder, wait_for=("/healthz", 200)) as server:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                ready = httpx.get(server.base_url + "/readyz")
                if "loading" not in ready.text:
                    break
                time.sleep(0.1)
            assert ready.status_code == 503
            assert ready.json()["error"]["code"] == "not_ready"
            assert reason in ready.json()["error"]["message"]
            assert httpx.get(server.base_url + "/healthz").status_code == 200
            refused = post(server.base_url, "a mug")
            assert refused.status_code == 503 and refused.json()["error"]["code"] == "not_ready"
            assert reason in server.log()


def test_onnxruntime_failure_fails_only_that_request(tiny_model_dir: Path, tmp_path: Path) -> None:
    """A decoder graph that cannot reshape an odd number of text-mask entries: a one-word
    prompt ([CLS] word [SEP], 3 tokens) fails inside onnxruntime, a two-word prompt works."""
    folder = shutil.copytree(tiny_model_dir, tmp_path / "fragile")
    path = folder / "grasp_decoder.onnx"
    graph_model = onnx.load(str(path))
    graph = graph_model.graph
    producer = next(node for node in graph.node if "presence" in node.output)
    producer.output[list(producer.output).index("presence")] = "presence_before_check"
    graph.initializer.append(helper.make_tensor("pairs_shape", TensorProto.INT64, [2], [-1, 2]))
    graph.initializer.append(helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]))
    graph.node.extend(
        [
            helper.make_node("Reshape", ["text_mask", "pairs_shape"], ["mask_pairs"]),
            helper.make_node("ReduceSum", ["mask_pairs"], ["mask_total"], keepdims=0),
            helper.make_node("Mul", ["mask_total", "zero"], ["nothing"]),
            helper.make_node("Add", ["presence_before_check", "nothing"], ["presence"]),
        ]
    )
    onnx.save(graph_model, str(path))
    rewrite_card_entry(folder, "grasp_decoder.onnx")
    with start_server(folder) as server:
        assert post(server.base_url, "the mug").status_code == 200
        failed = post(server.base_url, "mug")
        assert failed.status_code == 500
        assert failed.json()["error"]["code"] == "inference_failed"
        assert post(server.base_url, "the mug").status_code == 200
        assert httpx.get(server.base_url + "/readyz").status_code == 200


def wait_for_in_flight(base_url: str, timeout_s: float = 20.0) -> bool:
    """True once /metrics counts another request in flight besides its own."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in httpx.get(base_url + "/metrics").text.splitlines():
            if line.startswith("maskgrasp_in_flight_requests ") and float(line.split()[1]) >= 2:
                return True
        time.sleep(0.005)
    return False


def test_sigterm_finishes_the_request_in_flight(default_model_dir: Path) -> None:
    buffer = io.BytesIO()
    noise = np.random.default_rng(0).integers(0, 255, (1500, 2000, 3), dtype=np.uint8)
    Image.fromarray(noise).save(buffer, "PNG")  # ~9 MB: upload and decoding take a while
    big_image = buffer.getvalue()
    with start_server(default_model_dir) as server:
        answers: list[httpx.Response] = []
        finished: list[float] = []
        sender = threading.Thread(
            target=lambda: (
                answers.append(post(server.base_url, "the cup", big_image)),
                finished.append(time.monotonic()),
            )
        )
        sender.start()
        assert wait_for_in_flight(server.base_url), "the request never got in flight"
        server.process.send_signal(signal.SIGTERM)
        signalled = time.monotonic()
        sender.join(timeout=60)
        assert server.process.wait(timeout=60) == 0, server.log()
    assert answers and answers[0].status_code == 200, answers
    assert finished[0] > signalled, "the request was over before SIGTERM"
    assert "Shutting down" in server.log()
