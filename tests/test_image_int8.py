"""int8 image encoder (export.image_int8) and the agreement check of bench.quantization.

The shipped encoder is quantised for real (two generated validation scenes as calibration
data), loaded through maskgrasp.pipeline, and compared with the fp32 graph's output shapes;
the agreement count and the rule are checked on hand-made answers with a known result.

    python -m pytest -q tests/test_image_int8.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import onnx
import pytest

from bench.quantization import main as quantization_main
from bench.quantization import rule_verdict, same_grasp, top1_agreement
from export.image_int8 import FP32_FILE, INT8_FILE, Int8Options, build_int8_folder, conv_chain
from maskgrasp.card import ModelCard
from maskgrasp.data.synth import generate_folder
from maskgrasp.pipeline import GraspPipeline

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MODEL = REPO / "models" / "default"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Validation scenes for calibration and a seen/unseen test folder (seeds unlike v1's)."""
    root = tmp_path_factory.mktemp("scenes")
    generate_folder(root / "val", scenes=2, seed=77, split="all", workers=1)
    for split in ("seen", "unseen"):
        generate_folder(root / "test" / split, scenes=2, seed=78, split=split, workers=1)
    return root


@pytest.fixture(scope="module")
def int8_folder(tmp_path_factory: pytest.TempPathFactory, scenes: Path) -> Path:
    out = tmp_path_factory.mktemp("int8") / "model"
    build_int8_folder(DEFAULT_MODEL, scenes / "val", out, Int8Options(images=2))
    return out


def test_card_names_the_int8_encoder_and_files_verify(int8_folder: Path) -> None:
    card = ModelCard.read(int8_folder)
    card.verify_files(int8_folder)
    assert card.graphs["image_encoder"] == INT8_FILE
    assert FP32_FILE in card.files  # kept for comparison
    record = card.document["image_encoder"]
    assert record["precision"] == "int8" and record["quantisation"]["images"] == 2
    # The source folder is untouched.
    assert ModelCard.read(DEFAULT_MODEL).graphs["image_encoder"] == FP32_FILE


def test_quantised_encoder_runs_with_fp32_output_shapes(int8_folder: Path) -> None:
    graph = onnx.load(str(int8_folder / INT8_FILE))
    ops = {node.op_type for node in graph.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    fp32, int8 = GraspPipeline(DEFAULT_MODEL), GraspPipeline(int8_folder)
    picture = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    images = np.stack([fp32.prepare(picture).model_input] * 2)  # [2,3,S,S]
    reference = fp32.image_encoder.run(fp32.feature_names, {"image": images})
    quantised = int8.image_encoder.run(int8.feature_names, {"image": images})
    for a, b in zip(reference, quantised, strict=True):
        assert a.shape == b.shape and b.dtype == np.float32
        assert np.isfinite(b).all()
    [result] = int8.predict(picture, ["the red mug"])
    assert result.grasps.ndim == 2 and result.grasps.shape[1] == 5


def test_conv_chain_is_the_backbone_with_its_activations_and_sums() -> None:
    graph = onnx.load(str(DEFAULT_MODEL / FP32_FILE)).graph
    chain = set(conv_chain(graph, ["model.backbone"], ["Conv", "Clip", "Relu", "Add"]))
    nodes = {node.name: node for node in graph.node}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    backbone = {n.name for n in convs if any(i.startswith("model.backbone") for i in n.input)}
    assert backbone and backbone <= chain
    assert not any(nodes[name].op_type == "Conv" for name in chain - backbone)  # no head conv
    residual_sums = [name for name in chain if nodes[name].op_type == "Add"]
    assert residual_sums and all(
        nodes[name].op_type in ("Clip", "Relu", "Add") for name in chain - backbone
    )


def test_agreement_on_a_known_case() -> None:
    rect = np.array([50.0, 60.0, 30.0, 10.0, 0.2])
    other = np.array([150.0, 60.0, 30.0, 10.0, 0.2])
    turned = rect.copy()
    turned[4] += math.pi / 2
    pair = np.stack([rect, other])  # [2,5]
    reference = [
        (pair, np.array([2.0, 1.0]), 0.0),  # top-1 = rect
        (pair, np.array([2.0, 1.0]), 0.0),
        (pair, np.array([2.0, 1.0]), 0.0),
        (pair, np.array([2.0, 1.0]), 0.0),  # absent prompt: not counted
    ]
    candidate = [
        (pair[::-1].copy(), np.array([1.0, 2.0]), 0.0),  # same rect in another slot: agrees
        (pair, np.array([1.0, 2.0]), 0.0),  # the other rectangle won: disagrees
        (np.stack([turned, other]), np.array([2.0, 1.0]), 0.0),  # same centre, turned 90°
        (pair, np.array([1.0, 2.0]), 0.0),
    ]
    assert top1_agreement(reference, candidate, [True, True, True, False]) == (1, 3)
    assert same_grasp(rect, rect) and not same_grasp(rect, turned)


def test_rule_verdict_boundaries() -> None:
    assert rule_verdict(0.01, 0.97)["holds"]
    assert not rule_verdict(0.0101, 0.99)["holds"]
    assert not rule_verdict(-0.02, 0.969)["holds"]
    assert rule_verdict(0.0, 0.95)["same_top1_margin"] == pytest.approx(-0.02)


def test_bench_reports_both_encoders_and_the_rule(
    tmp_path: Path, scenes: Path, int8_folder: Path
) -> None:
    out = tmp_path / "report.json"
    argv = ["--reference-model", str(DEFAULT_MODEL), "--model", str(int8_folder)]
    argv += ["--data", str(scenes / "test"), "--timing-runs", "3", "--json", str(out)]
    assert quantization_main(argv) == 0
    report = json.loads(out.read_text())
    present = report["seen"]["present_prompts"] + report["unseen"]["present_prompts"]
    assert report["present_prompts"] == present > 0
    assert 0.0 <= report["same_top1"] <= 1.0
    for variant in ("reference", "candidate"):
        low, high = report["seen"][variant]["success_ci95"]
        assert low <= report["seen"][variant]["success"] <= high
    assert report["H_loss"] == pytest.approx(report["H_reference"] - report["H_candidate"])
    assert report["timing"]["image_encoder_ratio"] > 0 and not report["timing"]["spinning"]
    expected = 0 if report["rule"]["holds"] else 3
    assert quantization_main([*argv, "--timing-runs", "0", "--require-rule"]) == expected
