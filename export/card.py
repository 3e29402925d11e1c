"""card.json of an exported model folder: what it is, how to feed it, and how it was checked.

Fields follow docs/interfaces.md ("card.json"). Parameter counts are split by graph: a module
belongs to the image encoder when it runs inside ``encode_image``, to the grasp decoder when it
runs only inside ``decode``; this works for every model of the registry, baselines included.
``sha256`` of every file lets the pipeline refuse a truncated or swapped file. The card's
format version, calibration defaults, file table and validation are maskgrasp/card.py's (the
typed ModelCard every reader uses); a card is validated by it before it is written.

Used by export.pipeline; ``python -m export --help`` runs the whole export.
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import TYPE_CHECKING, Any

import onnx
import onnxruntime
import torch
from torch import nn

from export.graphs import GraspModel, TextTransformer
from maskgrasp.card import CARD_FORMAT, Calibration, ModelCard, file_table

if TYPE_CHECKING:
    from export.pipeline import ExportOptions

DEFAULT_CALIBRATION = Calibration().to_dict()
DATA_NOTE = "Trained on procedurally generated scenes only; not validated on real images."


def training_data_note(provenance: dict[str, Any]) -> str:
    """DATA_NOTE, or what a fine-tune's recipe (data.path, train.init_from) trained on."""
    recipe = provenance.get("recipe") or {}
    folder = (recipe.get("data") or {}).get("path")
    if not folder:
        return DATA_NOTE
    start = (recipe.get("train") or {}).get("init_from")
    origin = f"Fine-tuned from {start}" if start else "Trained"
    return f"{origin} on the imported folder {folder} (docs/own-data.md)."


def samples_seen(provenance: dict[str, Any]) -> dict[str, int]:
    """Training samples (prompt × view draws) of each stage, from the checkpoint's recipe: steps
    × batch × processes. The segmentation stage counts 0 when it ran in another run
    (train.extractor_from) or the model has none."""
    recipe = provenance.get("recipe") or {}
    if not recipe:
        return {}
    world = int(provenance.get("world_size") or 1)
    train, segmentation = recipe["train"], recipe.get("segmentation") or {}
    config = (recipe.get("model") or {}).get("config") or {}
    pretrained_here = config.get("use_segmentation", True) and not train.get("extractor_from")
    has_stage = recipe["model"]["name"] == "maskgrasp" and pretrained_here
    return {
        "grasp": int(train["steps"]) * int(train["batch_size"]) * world,
        "segmentation": (
            int(segmentation.get("steps", 0)) * int(segmentation.get("batch_size", 0)) * world
            if has_stage
            else 0
        ),
    }


def _count(parameters: list[nn.Parameter]) -> dict[str, int]:
    trainable = sum(p.numel() for p in parameters if p.requires_grad)
    total = sum(p.numel() for p in parameters)
    return {"trainable": trainable, "frozen": total - trainable, "total": total}


def _modules_run_by(model: GraspModel, run: Any) -> set[int]:
    """ids of the modules whose forward is entered while `run()` executes."""
    entered: set[int] = set()
    handles = [
        module.register_forward_pre_hook(lambda module, args: entered.add(id(module)))
        for module in model.modules()
    ]
    try:
        with torch.inference_mode():
            run()
    finally:
        for handle in handles:
            handle.remove()
    return entered


def parameter_counts(
    model: GraspModel, transformer: TextTransformer, input_size: int, text_dim: int
) -> dict[str, dict[str, int]]:
    image = torch.zeros(1, 3, input_size, input_size)
    tokens, mask = torch.zeros(1, 4, text_dim), torch.ones(1, 4)
    features: dict[str, torch.Tensor] = {}

    def run_encoder() -> None:
        features.update(model.encode_image(image))

    in_encoder = _modules_run_by(model, run_encoder)
    in_decoder = _modules_run_by(model, lambda: model.decode(features, tokens, mask))
    # A submodule whose parameters its parent applies itself (nn.MultiheadAttention's out_proj
    # goes through F.multi_head_attention_forward) is never entered: it runs where its parent does.
    parent_of = {id(child): parent for parent in model.modules() for child in parent.children()}

    def graph_of(module: nn.Module) -> str:
        while module is not model:
            if id(module) in in_encoder:
                return "image_encoder"
            if id(module) in in_decoder:
                return "grasp_decoder"
            module = parent_of[id(module)]
        return "unused_by_graphs"

    buckets: dict[str, list[nn.Parameter]] = {
        "image_encoder": [],
        "grasp_decoder": [],
        "unused_by_graphs": list(model.parameters(recurse=False)),
    }
    for module in model.modules():
        if module is not model:
            buckets[graph_of(module)] += list(module.parameters(recurse=False))
    grasp_network = _count(list(model.parameters()))
    # The text encoder is frozen by design: it is never trained with the grasp network.
    text_total = sum(p.numel() for p in transformer.parameters())
    return {
        "image_encoder": _count(buckets["image_encoder"]),
        "grasp_decoder": _count(buckets["grasp_decoder"]),
        "unused_by_graphs": _count(buckets["unused_by_graphs"]),
        "grasp_network": grasp_network,
        "text_encoder": {"trainable": 0, "frozen": text_total, "total": text_total},
    }


def _graph_opset(path: Path) -> int:
    model = onnx.load(str(path), load_external_data=False)
    return max(entry.version for entry in model.opset_import if entry.domain in ("", "ai.onnx"))


def build_card(
    *,
    model: GraspModel,
    transformer: TextTransformer,
    folder: Path,
    options: ExportOptions,
    input_size: int,
    feature_names: list[str],
    output_names: list[str],
    text_input_names: list[str],
    text_dim: int,
    text_encoder_name: str,
    parity_report: dict[str, Any],
    preprocess: dict[str, Any],
) -> dict[str, Any]:
    config: Any = getattr(model, "config", None)
    config_dict = config.to_dict() if hasattr(config, "to_dict") else {}
    calibration = {**DEFAULT_CALIBRATION, **(options.calibration or {})}
    text_report = parity_report["text_encoder"]
    shipped_text = "int8" if options.quantize_text == "int8" else "fp32"
    card = {
        "card_format": CARD_FORMAT,
        "name": options.name,
        "version": options.version,
        "interim": options.interim,
        "architecture": options.architecture,
        "model_config": config_dict,
        "input_size": input_size,
        "preprocess": preprocess,
        "text": {
            "encoder": text_encoder_name,
            "dim": text_dim,
            "max_tokens": options.max_tokens,
            "inputs": text_input_names,
            "output": "token_embeddings",
            "precision": shipped_text,
            "int8_deviation": text_report.get("int8"),
            "tokenizer": "tokenizer/tokenizer.json",
        },
        "outputs": {
            "image_encoder": feature_names,
            "grasp_decoder": output_names,
            "rects": "[B,M,5] (x, y, w, h, angle_rad) in model-input pixels, maskgrasp/geometry.py",
            "scores": "[B,M] logits; probability = sigmoid(logit / score_temperature)",
            "presence": "[B] logit; probability = sigmoid(logit / presence_temperature)",
        },
        "graphs": {
            "image_encoder": "image_encoder.onnx",
            "grasp_decoder": "grasp_decoder.onnx",
            "text_encoder": "text_encoder.onnx",
        },
        "params": parameter_counts(model, transformer, input_size, text_dim),
        "metrics": options.metrics,
        "calibration": calibration,
        "parity": parity_report,
        "opset": _graph_opset(folder / "grasp_decoder.onnx"),
        "versions": {
            "torch": torch.__version__,
            "onnx": onnx.__version__,
            "onnxruntime": onnxruntime.__version__,
            "python": platform.python_version(),
        },
        "training": {
            **options.provenance,
            "samples_seen": samples_seen(options.provenance),
            "data": training_data_note(options.provenance),
        },
        "files": file_table(folder),
    }
    ModelCard.from_dict(card)  # the reader's validation: never write a card it would refuse
    return card
