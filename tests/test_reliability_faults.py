"""Broken model folders and an inference that fails, against a live server.

- A missing, truncated or wrong model file: the process stays up (/healthz 200) but never
  reports ready; /readyz answers 503 with the reason, and the log says it too.
- An onnxruntime failure on one request: a copy of the exported model whose grasp decoder
  carries one extra Gather that is out of bounds when the decoder batch (the number of
  prompts) reaches 3. Its card is re-hashed, so the service accepts the folder. Then a
  3-prompt request must get a 500 `inference_failed` in the JSON shape, and the next request,
  on the same keep-alive connection, must be served (tests/test_reliability_inputs.py checks
  the connection after unexpected errors too).

Run: ``python -m pytest -q tests/test_reliability_faults.py``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import onnx
import pytest
from conftest import LiveServer, start_server
from onnx import TensorProto, helper
from test_reliability_support import (
    assert_error_shape,
    assert_grasp_answer,
    encode,
    multipart,
    rgb_image,
)

SMALL_PNG = encode(rgb_image(), "PNG")
FAILING_BATCH = 3


def copy_model(source: Path, destination: Path) -> Path:
    shutil.copytree(source, destination)
    return destination


def rehash_card(folder: Path) -> None:
    """Make card.json describe the files as they now are (a deliberately altered folder)."""
    card_path = folder / "card.json"
    card = json.loads(card_path.read_text())
    for relative in card["files"]:
        data = (folder / relative).read_bytes()
        card["files"][relative] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    card_path.write_text(json.dumps(card, indent=2))


def delete_decoder(folder: Path) -> None:
    (folder / "grasp_decoder.onnx").unlink()


def truncate_encoder(folder: Path) -> None:
    path = folder / "image_encoder.onnx"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def swap_decoder_for_encoder(folder: Path) -> None:
    shutil.copy2(folder / "image_encoder.onnx", folder / "grasp_decoder.onnx")


def swap_and_rehash(folder: Path) -> None:
    swap_decoder_for_encoder(folder)
    rehash_card(folder)  # the hashes now agree: only the graph check can tell


def truncate_and_rehash(folder: Path) -> None:
    truncate_encoder(folder)
    rehash_card(folder)  # onnxruntime itself must refuse the half graph


def delete_card(folder: Path) -> None:
    (folder / "card.json").unlink()


def corrupt_card(folder: Path) -> None:
    (folder / "card.json").write_text('{"name": "broken", ')


FAULTS: list[tuple[str, Callable[[Path], None], str]] = [
    ("missing_decoder", delete_decoder, "grasp_decoder.onnx"),
    ("truncated_encoder", truncate_encoder, "image_encoder.onnx"),
    ("wrong_file_for_decoder", swap_decoder_for_encoder, "grasp_decoder.onnx"),
    ("wrong_graph_with_matching_hash", swap_and_rehash, "grasp_decoder"),
    ("truncated_graph_with_matching_hash", truncate_and_rehash, "image_encoder.onnx"),
    ("missing_card", delete_card, "card.json"),
    ("corrupt_card", corrupt_card, "card.json"),
]


@pytest.mark.parametrize(("damage", "named"), [pytest.param(d, n, id=i) for i, d, n in FAULTS])
def test_broken_model_folder_never_becomes_ready(
    tiny_model_dir: Path, tmp_path: Path, damage: Callable[[Path], None], named: str
) -> None:
    folder = copy_model(tiny_model_dir, tmp_path / "model")
    damage(folder)
    with (
        start_server(folder, wait_for=("/healthz", 200), log_dir=tmp_path) as live,
        live.client() as http,
    ):
        deadline = time.monotonic() + 20
        while True:  # loading runs in a thread: wait until it has given its verdict
            ready = http.get("/readyz")
            if (
                ready.status_code != 503
                or "loading" not in ready.text
                or time.monotonic() > deadline
            ):
                break
            time.sleep(0.1)
        assert ready.status_code == 503, ready.text
        reason = json.dumps(ready.json())
        assert named in reason, reason
        time.sleep(0.5)
        assert http.get("/readyz").status_code == 503
        assert http.get("/healthz").status_code == 200
        assert_error_shape(http.post("/grasp", **multipart(SMALL_PNG)), 503, "not_ready")
        assert named in live.log(), live.log()[-3000:]


def poison_decoder(folder: Path, failing_batch: int = FAILING_BATCH) -> None:
    """Add `rects += table[batch]` with a table of `failing_batch` zeros: a no-op for smaller
    batches, an out-of-bounds Gather (an onnxruntime error at run time) from that batch on."""
    path = folder / "grasp_decoder.onnx"
    model = onnx.load(str(path))
    graph = model.graph
    rects = next(output for output in graph.output if output.name == "rects")
    inner = "rects_before_poison"
    for node in graph.node:
        node.output[:] = [inner if name == "rects" else name for name in node.output]
        node.input[:] = [inner if name == "rects" else name for name in node.input]
    table = helper.make_tensor(
        "poison_table", TensorProto.FLOAT, [failing_batch], np.zeros(failing_batch)
    )
    graph.initializer.append(table)
    graph.node.extend(
        [
            helper.make_node("Shape", ["text_mask"], ["poison_shape"], start=0, end=1),
            helper.make_node("Squeeze", ["poison_shape"], ["poison_batch"]),
            helper.make_node("Gather", ["poison_table", "poison_batch"], ["poison_zero"], axis=0),
            helper.make_node("Add", [inner, "poison_zero"], [rects.name]),
        ]
    )
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    rehash_card(folder)


@pytest.fixture
def poisoned_server(tiny_model_dir: Path, tmp_path: Path) -> Iterator[LiveServer]:
    folder = copy_model(tiny_model_dir, tmp_path / "poisoned")
    poison_decoder(folder)
    with start_server(folder, env={"MASKGRASP_PRESENCE_THRESHOLD": "0"}, log_dir=tmp_path) as live:
        yield live


def test_one_failing_inference_is_a_500_for_that_request_only(poisoned_server: LiveServer) -> None:
    prompts = [f"the object number {index}" for index in range(FAILING_BATCH)]
    with poisoned_server.client() as http:
        healthy = http.post("/grasp", **multipart(SMALL_PNG, prompts[:2]))
        assert healthy.status_code == 200, healthy.text[:300]
        assert len(healthy.json()["results"]) == 2
        failed = http.post("/grasp", **multipart(SMALL_PNG, prompts))
        assert_error_shape(failed, 500, "inference_failed")
        # Same client, same keep-alive connection: the failure must not have broken it.
        after = http.post("/grasp", **multipart(SMALL_PNG))
        assert after.status_code == 200, after.text[:300]
        assert_grasp_answer(after.json(), 96, 72)
        assert http.get("/readyz").status_code == 200
    assert "inference failed" in poisoned_server.log()
