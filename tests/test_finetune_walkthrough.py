"""docs/own-data.md end to end on a small Cornell fixture: import, check, evaluate the shipped
model, fine-tune a few steps from its read-back weights, export, evaluate again, and answer a
request from a real service on the exported folder. Also: the read-back shipped model
reproduces the ONNX graphs' outputs.

    python -m pytest -q tests/test_finetune_walkthrough.py
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch
from conftest import DEFAULT_MODEL_DIR, REPO_ROOT, start_server

from export.__main__ import main as export_main
from export.readback import load_weights, read_back
from maskgrasp.data.__main__ import main as data_main
from maskgrasp.data.scene import generate_scene
from maskgrasp.evaluate import main as evaluate_main
from maskgrasp.model.registry import build_model
from maskgrasp.train import main as train_main

# One rectangle per line group, Cornell's layout: four "x y" corners, first edge the opening.
RECTANGLES = "150 70\n180 70\n180 80\n150 80\n160 60\n160 90\n170 90\n170 60\n"


def cornell_fixture(folder: Path) -> None:
    for number, colour in ((100, (30, 60, 200)), (101, (200, 120, 30))):
        image = np.full((240, 320, 3), 185, np.uint8)
        cv2.rectangle(image, (140, 55), (190, 95), colour, -1)
        cv2.imwrite(str(folder / f"pcd0{number}r.png"), image)
        (folder / f"pcd0{number}cpos.txt").write_text(RECTANGLES)


def test_readback_reproduces_the_shipped_graphs() -> None:
    checkpoint = read_back(DEFAULT_MODEL_DIR)  # export.parity inside: ParityError if not
    card = json.loads((DEFAULT_MODEL_DIR / "card.json").read_text())
    assert checkpoint["model_name"] == card["architecture"]
    assert checkpoint["step"] == card["training"]["step"]
    details = checkpoint["readback"]
    assert details["missing"] == [
        "segmentation_head.embedding.bias",
        "segmentation_head.embedding.weight",
        "segmentation_head.foreground.bias",
        "segmentation_head.foreground.weight",
    ]
    # Every BatchNorm comes back: folded into its convolution by the exporter, or (three of the
    # backbone's, which the any-input-shape export leaves as BatchNormalization nodes) as it is.
    batchnorms = {
        key.removesuffix(".running_mean")
        for key in checkpoint["state_dict"]
        if key.endswith(".running_mean")
    }
    folded = set(details["folded_batchnorm"])
    assert len(batchnorms) == 57 and folded <= batchnorms and len(folded) >= 50
    kept = batchnorms - folded
    for name in kept:  # read from the graph, not the identity of a folded one
        assert not torch.all(checkpoint["state_dict"][f"{name}.running_mean"] == 0), name
    # And independently of export.parity: onnxruntime on a real picture against the torch model.
    model = build_model(
        checkpoint["model_name"], {**checkpoint["config"], "pretrained_backbone": False}
    )
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    size = int(card["input_size"])
    picture = cv2.resize(generate_scene(0, "seen", 0).image, (size, size))  # RGB
    mean, std = np.array(card["preprocess"]["mean"]), np.array(card["preprocess"]["std"])
    image = ((picture / 255.0 - mean) / std).transpose(2, 0, 1)[None].astype(np.float32)
    tokens = torch.randn(1, 6, int(card["text"]["dim"]), generator=torch.Generator().manual_seed(3))
    mask = torch.ones(1, 6)
    with torch.inference_mode():
        expected = model.decode(model.encode_image(torch.from_numpy(image)), tokens, mask)
    encoder = ort.InferenceSession(str(DEFAULT_MODEL_DIR / "image_encoder.onnx"))
    decoder = ort.InferenceSession(str(DEFAULT_MODEL_DIR / "grasp_decoder.onnx"))
    feature_names = card["outputs"]["image_encoder"]
    features = dict(zip(feature_names, encoder.run(feature_names, {"image": image}), strict=True))
    rects, scores, presence = decoder.run(
        ["rects", "scores", "presence"],
        {**features, "text_tokens": tokens.numpy(), "text_mask": mask.numpy()},
    )
    np.testing.assert_allclose(rects, expected["pred_rects"].numpy(), atol=1e-3)
    np.testing.assert_allclose(scores, expected["pred_scores"].numpy(), atol=1e-4)
    np.testing.assert_allclose(presence, expected["pred_presence"].numpy(), atol=1e-4)


@pytest.mark.slow
def test_import_check_evaluate_finetune_export_serve(tmp_path: Path) -> None:
    source = tmp_path / "cornell"
    source.mkdir()
    cornell_fixture(source)
    names = tmp_path / "names.csv"
    names.write_text("pcd0100,blue box\npcd0101,orange box\n")
    data = tmp_path / "data" / "mine"
    assert (
        data_main(
            [
                "import",
                "--format",
                "cornell",
                str(source),
                "--out",
                str(data),
                "--names",
                str(names),
            ]
        )
        == 0
    )
    assert data_main(["check", str(data)]) == 0

    before = tmp_path / "before.json"
    assert (
        evaluate_main(
            ["--data", str(data), "--model", str(DEFAULT_MODEL_DIR), "--json", str(before)]
        )
        == 0
    )
    assert json.loads(before.read_text())["n"] == 2

    run = tmp_path / "runs" / "finetune"
    assert (
        train_main(
            [
                "--config",
                str(REPO_ROOT / "configs" / "finetune.toml"),
                f"data.path={data}",
                f"run.out_dir={run}",
                f"train.init_from={DEFAULT_MODEL_DIR}",
                "train.steps=2",
                "train.batch_size=2",
                "train.log_every=1",
                "data.workers=0",
            ]
        )
        == 0
    )
    tuned = torch.load(run / "model.pt", map_location="cpu", weights_only=False)
    # What train.init_from starts from: the folder's checkpoint.pt, else its graphs read back.
    shipped = load_weights(DEFAULT_MODEL_DIR)["state_dict"]
    assert tuned["recipe"]["data"]["path"] == str(data)
    # The frozen extractor and the BatchNorm statistics stay, the grasping module moves.
    for key in ("backbone.features.5.conv.0.0.weight", "proposal_head.neck.smooth.0.1.running_var"):
        assert torch.equal(tuned["state_dict"][key], shipped[key]), key
    assert not torch.equal(
        tuned["state_dict"]["scoring_head.score.0.weight"], shipped["scoring_head.score.0.weight"]
    )

    exported = tmp_path / "models" / "mine"
    assert (
        export_main(
            [
                "--checkpoint",
                str(run / "model.pt"),
                "--out",
                str(exported),
                "--quantize-text",
                "int8",
            ]
        )
        == 0
    )
    card = json.loads((exported / "card.json").read_text())
    assert set(card["files"]) >= {"checkpoint.pt", "image_encoder.onnx", "grasp_decoder.onnx"}
    assert card["training"]["data"].startswith(f"Fine-tuned from {DEFAULT_MODEL_DIR} on")
    # Trained on the folder's 640x480 pictures fitted as squares, so served the same way (the
    # shipped model, trained on square scenes, is served by the frame fit).
    assert card["preprocess"]["resize"] == "letterbox"
    assert json.loads((DEFAULT_MODEL_DIR / "card.json").read_text())["preprocess"]["resize"] == (
        "frame"
    )
    written = load_weights(exported)  # the folder's checkpoint.pt, fp32
    for key, value in tuned["state_dict"].items():
        assert torch.equal(written["state_dict"][key], value.float()), key

    after = tmp_path / "after.json"
    assert evaluate_main(["--data", str(data), "--model", str(exported), "--json", str(after)]) == 0
    assert json.loads(after.read_text())["source"]["model"] == str(exported)

    image = (data / "image" / "pcd0100.jpg").read_bytes()
    with start_server(exported, log_dir=tmp_path / "logs") as server, server.client() as client:
        response = client.post(
            "/grasp",
            files={"image": ("pcd0100.jpg", image, "image/jpeg")},
            data={"prompt": "Give me the blue box.", "top_k": "3"},
        )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["model"]["name"] == "mine"
    assert (body["image"]["width"], body["image"]["height"]) == (320, 240)
    assert len(body["grasps"]) <= 3
