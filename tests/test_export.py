"""Export tests: folder layout and card, onnxruntime-vs-PyTorch parity, int8 text encoder,
refusal on a parity failure, and the command line on every registered model.

    python -m pytest -q tests/test_export.py
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from conftest import build_tiny_grasp_model
from tokenizers import Tokenizer

from export.__main__ import main as export_main
from export.parity import ParityError
from export.pipeline import ExportOptions, export_model_folder, load_text_transformer

PROMPTS = ["pick up the red mug by its handle", "give me the banana", "the knife"]


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_folder_holds_the_contract_files_and_card(tiny_model_dir: Path) -> None:
    card = json.loads((tiny_model_dir / "card.json").read_text())
    for name in ("image_encoder.onnx", "grasp_decoder.onnx", "text_encoder.onnx"):
        assert (tiny_model_dir / name).is_file()
    assert (tiny_model_dir / "tokenizer" / "tokenizer.json").is_file()
    assert card["name"] == "tiny" and card["interim"] is True and card["input_size"] == 64
    assert card["outputs"]["grasp_decoder"] == ["rects", "scores", "presence", "attention"]
    assert card["text"]["dim"] == 32 and card["text"]["precision"] == "fp32"
    for component in ("image_encoder", "grasp_decoder", "grasp_network", "text_encoder"):
        counts = card["params"][component]
        assert counts["total"] == counts["trainable"] + counts["frozen"]
    model = build_tiny_grasp_model()
    assert card["params"]["grasp_network"]["total"] == sum(p.numel() for p in model.parameters())
    # The rect head runs inside encode_image, the text projection only inside decode.
    assert card["params"]["grasp_decoder"]["total"] == sum(
        p.numel() for p in [*model.text_projection.parameters(), *model.presence_head.parameters()]
    )
    assert isinstance(card["opset"], int) and card["opset"] >= 18
    assert card["versions"]["torch"] == torch.__version__
    assert card["versions"]["onnxruntime"] == ort.__version__
    listed = set(card["files"])
    on_disk = {
        p.relative_to(tiny_model_dir).as_posix()
        for p in tiny_model_dir.rglob("*")
        if p.is_file() and p.name != "card.json"
    }
    assert listed == on_disk
    for relative, entry in card["files"].items():
        digest = hashlib.sha256((tiny_model_dir / relative).read_bytes()).hexdigest()
        assert digest == entry["sha256"], relative


def test_onnxruntime_matches_pytorch_on_new_inputs(tiny_model_dir: Path) -> None:
    model = build_tiny_grasp_model()
    card = json.loads((tiny_model_dir / "card.json").read_text())
    generator = torch.Generator().manual_seed(1234)
    image = torch.randn(4, 3, 64, 64, generator=generator)
    tokens = torch.randn(4, 7, 32, generator=generator)
    mask = torch.ones(4, 7)
    mask[1, 3:] = 0
    with torch.inference_mode():
        expected = model.decode(model.encode_image(image), tokens, mask)
    encoder = _session(tiny_model_dir / "image_encoder.onnx")
    decoder = _session(tiny_model_dir / "grasp_decoder.onnx")
    feature_names = card["outputs"]["image_encoder"]
    features = encoder.run(feature_names, {"image": image.numpy()})
    inputs = dict(zip(feature_names, features, strict=True))
    inputs.update(text_tokens=tokens.numpy(), text_mask=mask.numpy())
    rects, scores, presence, attention = decoder.run(
        ["rects", "scores", "presence", "attention"], inputs
    )
    assert np.abs(rects - expected["pred_rects"].numpy()).max() <= 1e-4
    assert np.abs(scores - expected["pred_scores"].numpy()).max() <= 1e-4
    assert np.abs(presence - expected["pred_presence"].numpy()).max() <= 1e-4
    assert np.abs(attention - expected["pred_attention"].numpy()).max() <= 1e-4
    np.testing.assert_array_equal(
        np.argsort(-scores, axis=1), np.argsort(-expected["pred_scores"].numpy(), axis=1)
    )
    assert card["parity"]["grasp_network"]["same_ranking"] is True
    assert max(card["parity"]["grasp_network"]["max_abs_diff"].values()) <= 1e-4


def test_text_encoder_matches_transformers_on_prompts(
    tiny_model_dir: Path, tiny_text_encoder_dir: Path
) -> None:
    transformer, _, _ = load_text_transformer(tiny_text_encoder_dir)
    tokenizer = Tokenizer.from_file(str(tiny_model_dir / "tokenizer" / "tokenizer.json"))
    encodings = tokenizer.encode_batch(PROMPTS)
    length = max(len(e.ids) for e in encodings)
    ids = np.zeros((len(PROMPTS), length), np.int64)
    attention_mask = np.zeros_like(ids)
    for row, encoding in enumerate(encodings):
        ids[row, : len(encoding.ids)] = encoding.ids
        attention_mask[row, : len(encoding.ids)] = 1
    token_types = np.zeros_like(ids)
    produced = _session(tiny_model_dir / "text_encoder.onnx").run(
        None, {"input_ids": ids, "attention_mask": attention_mask, "token_type_ids": token_types}
    )[0]
    with torch.inference_mode():
        expected = transformer(
            input_ids=torch.from_numpy(ids),
            attention_mask=torch.from_numpy(attention_mask),
            token_type_ids=torch.from_numpy(token_types),
        ).last_hidden_state.numpy()
    real = attention_mask.astype(bool)
    assert np.abs(produced - expected).max(-1)[real].max() <= 1e-4


def test_int8_text_encoder_is_smaller_and_recorded(
    tmp_path: Path, tiny_text_encoder_dir: Path, tiny_model_dir: Path
) -> None:
    options = ExportOptions(name="tiny-int8", quantize_text="int8")
    card = export_model_folder(
        build_tiny_grasp_model(), tiny_text_encoder_dir, tmp_path / "int8", options
    )
    fp32_bytes = (tiny_model_dir / "text_encoder.onnx").stat().st_size
    int8_bytes = (tmp_path / "int8" / "text_encoder.onnx").stat().st_size
    assert int8_bytes < fp32_bytes / 2
    assert card["text"]["precision"] == "int8"
    deviation = card["text"]["int8_deviation"]
    assert 0 < deviation["max_abs_diff_vs_fp32"] < 1.0
    assert deviation["min_cosine_vs_fp32"] > 0.9
    assert not (tmp_path / "int8" / "text_encoder.int8.onnx").exists()


def test_weight_only_int8_keeps_fp32_arithmetic_and_small_drift() -> None:
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    from export.weight_int8 import quantize_weights_int8

    rng = np.random.default_rng(0)
    table = (rng.normal(size=(300, 64)) * rng.uniform(0.1, 3, (300, 1))).astype(np.float32)
    weight = rng.normal(size=(64, 96)).astype(np.float32)
    graph = helper.make_graph(
        [
            helper.make_node("Gather", ["table", "ids"], ["embedded"]),
            helper.make_node("MatMul", ["embedded", "weight"], ["out"]),
        ],
        "g",
        [helper.make_tensor_value_info("ids", TensorProto.INT64, [None])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [None, 96])],
        [numpy_helper.from_array(table, "table"), numpy_helper.from_array(weight, "weight")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    fp32_bytes = model.ByteSize()
    ids = rng.integers(0, 300, 50)
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    expected = session.run(None, {"ids": ids})[0]
    assert quantize_weights_int8(model) == 2
    assert model.ByteSize() < fp32_bytes / 3
    # int8 storage only: no operator quantises activations at run time.
    assert {node.op_type for node in model.graph.node} == {
        "Gather",
        "MatMul",
        "Cast",
        "Mul",
        "Reshape",
    }
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    produced = session.run(None, {"ids": ids})[0]
    relative = np.abs(produced - expected).max() / np.abs(expected).max()
    assert 0 < relative < 0.02


def test_parity_failure_writes_no_card(tmp_path: Path, tiny_text_encoder_dir: Path) -> None:
    model = build_tiny_grasp_model()
    original_decode = model.decode

    def noisy_decode(features, tokens, mask):  # type: ignore[no-untyped-def]
        # Random noise is drawn anew by each runtime: onnxruntime cannot agree with torch.
        outputs = dict(original_decode(features, tokens, mask))
        outputs["pred_scores"] = outputs["pred_scores"] + torch.rand_like(outputs["pred_scores"])
        return outputs

    model.decode = noisy_decode  # type: ignore[method-assign]
    with pytest.raises(ParityError):
        export_model_folder(model, tiny_text_encoder_dir, tmp_path / "noisy", ExportOptions())
    assert not (tmp_path / "noisy").exists()
    assert not list(tmp_path.glob(".export-*"))


def test_command_line_exports_every_registered_model(
    tmp_path: Path, tiny_text_encoder_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from maskgrasp.model.registry import build_model, config_dict, registered_models

    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"seen": 0.1, "unseen": 0.2}))
    calibration = tmp_path / "calibration.json"
    calibration.write_text(json.dumps({"presence_threshold": 0.4, "score_temperature": 2.0}))
    names = registered_models()
    assert "maskgrasp" in names
    # The correspondence ablation is maskgrasp's network under another loss weight: the same
    # graphs, so one export stands for both.
    twin, original = build_model("maskgrasp_no_cor", {}), build_model("maskgrasp", {})
    assert type(twin) is type(original) and config_dict(twin) == config_dict(original)
    for name in [name for name in names if name != "maskgrasp_no_cor"]:
        # The offline ImageNet backbone, as every real export has: a random one gives nearly
        # constant feature maps whose ties flip the in-graph proposal top-k between runtimes.
        wanted = {"text_dim": 32, "pretrained_backbone": True}
        known = config_dict(build_model(name, {}))  # each model's own config fields
        model = build_model(name, {key: value for key, value in wanted.items() if key in known})
        # Fresh initialisations hold exact ties (zero biases, flat maps after ReLU) that an
        # in-graph top-k may order either way; a trained model has none. Jitter breaks them.
        torch.manual_seed(0)
        with torch.no_grad():
            for parameter in model.parameters():
                parameter.add_(torch.randn_like(parameter) * 0.02)
        checkpoint = tmp_path / f"{name}.pt"
        torch.save(
            {
                "model_name": name,
                "config": config_dict(model),
                "state_dict": model.state_dict(),
                "step": 7,
                "text_encoder": {"name": "tiny", "path": str(tiny_text_encoder_dir)},
            },
            checkpoint,
        )
        out_dir = tmp_path / "models" / name
        status = export_main(
            ["--checkpoint", str(checkpoint), "--out", str(out_dir), "--interim"]
            + ["--metrics", str(metrics), "--calibration", str(calibration)]
        )
        assert status == 0, f"{name}: {capsys.readouterr().err[-2000:]}"
        card = json.loads((out_dir / "card.json").read_text())
        assert card["architecture"] == name and card["name"] == name
        assert card["metrics"] == {"seen": 0.1, "unseen": 0.2}
        assert card["calibration"]["presence_threshold"] == 0.4
        assert card["calibration"]["score_temperature"] == 2.0
        assert card["training"]["step"] == 7 and card["interim"] is True
        assert max(card["parity"]["grasp_network"]["max_abs_diff"].values()) <= 1e-4
    # Exports are reproducible: the same checkpoint gives the same graphs byte for byte, in
    # another process with another hash seed too (the exporter's debug metadata, which held
    # object addresses and hash-ordered shape constraints, is dropped).
    again = tmp_path / "again" / "maskgrasp"
    command = [sys.executable, "-m", "export", "--checkpoint", str(tmp_path / "maskgrasp.pt")]
    environment = {**os.environ, "PYTHONHASHSEED": "12345"}
    done = subprocess.run(
        [*command, "--out", str(again)],
        env=environment,
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    first = tmp_path / "models" / "maskgrasp"
    for graph in sorted(path.name for path in first.glob("*.onnx")):
        assert (first / graph).read_bytes() == (again / graph).read_bytes(), graph


def test_the_card_counts_the_samples_each_stage_saw() -> None:
    from export.card import samples_seen
    from maskgrasp.recipe import load_recipe

    repo = Path(__file__).resolve().parents[1]
    long = load_recipe(repo / "configs" / "maskgrasp_long.toml")
    assert samples_seen({"recipe": long}) == {"grasp": 384_000, "segmentation": 2_400}
    assert samples_seen({"recipe": long, "world_size": 2})["grasp"] == 768_000
    ablation = load_recipe(repo / "configs" / "maskgrasp_no_cor.toml")  # extractor_from
    assert samples_seen({"recipe": ablation})["segmentation"] == 0
    baseline = load_recipe(repo / "configs" / "baseline_ggcnn_text.toml")
    assert samples_seen({"recipe": baseline}) == {"grasp": 1_200 * 16, "segmentation": 0}
    assert samples_seen({"step": 0}) == {}  # a random initialisation has no recipe


def test_card_counts_every_maskgrasp_parameter_in_the_graph_that_applies_it() -> None:
    """nn.MultiheadAttention applies its out_proj itself: it is the decoder's, not unused."""
    from export.card import parameter_counts
    from maskgrasp.model.config import MaskGraspConfig
    from maskgrasp.model.maskgrasp import MaskGrasp

    model = MaskGrasp(MaskGraspConfig(pretrained_backbone=False)).eval()
    counts = parameter_counts(model, torch.nn.Linear(2, 2), 224, 384)
    assert counts["unused_by_graphs"]["total"] == 0
    assert (
        counts["image_encoder"]["total"] + counts["grasp_decoder"]["total"]
        == counts["grasp_network"]["total"]
    )
