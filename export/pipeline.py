"""Write a complete exported model folder: graphs, tokenizer, parity checks and card.json.

``export_model_folder(model, text_encoder_dir, out_dir, options)`` works for any model with the
registry interface (docs/interfaces.md). It exports into a staging folder, checks onnxruntime
against PyTorch on inputs other than the export example (export.parity), and only then writes
card.json and moves the files into `out_dir`; a failed check leaves no card behind.

Run ``python -m export --checkpoint FILE --out models/NAME/`` (see export/__main__.py).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from export import card as card_module
from export import graphs, parity, weight_int8
from export.graphs import GraspModel, TextTransformer
from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD
from maskgrasp.geometry import FRAME, FRAME_MULTIPLE, SQUARE
from maskgrasp.model.registry import input_antialias, input_fit
from maskgrasp.preprocess import RESAMPLING

# Typical instructions, to measure what int8 does to real prompts (not only random token ids).
SAMPLE_PROMPTS = [
    "pick up the red mug by its handle",
    "give me the banana",
    "grasp the scissors by the blade",
    "the small blue cup on the left",
    "hand me the knife",
    "take the green bottle next to the bowl",
]
TOKENIZER_FILES = [
    "tokenizer.json",
    "tokenizer_config.json",
    "vocab.txt",
    "special_tokens_map.json",
]


@dataclass
class ExportOptions:
    name: str = "default"
    version: str = "0.1.0"
    architecture: str = "maskgrasp"
    interim: bool = False
    quantize_text: str | None = None  # None (ship fp32) or "int8"
    max_tokens: int = 32
    metrics: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    # Written as checkpoint.pt beside the graphs (listed in the card), so a fine-tune can
    # start from the exported weights: export.readback.load_weights.
    checkpoint: dict[str, Any] | None = None
    # The prefilter it is served with (card preprocess.antialias); None: the one it trained with.
    antialias: float | None = None


def load_text_transformer(text_encoder_dir: Path) -> tuple[TextTransformer, bool, int]:
    """The frozen Hugging Face encoder, whether it takes token_type_ids, and its width D.

    Loaded the way maskgrasp.text.TextEncoder loads it (a CLIP folder gives its text tower).
    """
    from transformers import AutoConfig, AutoModel, AutoTokenizer, CLIPTextModel

    config = AutoConfig.from_pretrained(str(text_encoder_dir))
    if config.model_type in ("clip", "clip_text_model"):
        transformer = CLIPTextModel.from_pretrained(str(text_encoder_dir))
    else:
        transformer = AutoModel.from_pretrained(str(text_encoder_dir))
    tokenizer = AutoTokenizer.from_pretrained(str(text_encoder_dir))
    uses_token_types = "token_type_ids" in tokenizer.model_input_names
    hidden = getattr(transformer.config, "hidden_size", None)
    return transformer.eval(), uses_token_types, int(hidden or transformer.config.d_model)


def _example_text_inputs(
    batch: int, tokens: int, vocab_size: int, uses_token_types: bool, generator: torch.Generator
) -> list[torch.Tensor]:
    input_ids = torch.randint(1000, max(1001, vocab_size - 1), (batch, tokens), generator=generator)
    attention_mask = torch.ones(batch, tokens, dtype=torch.long)
    attention_mask[0, tokens - 2 :] = 0  # a padded row, so masking is traced too
    inputs = [input_ids, attention_mask]
    if uses_token_types:
        inputs.append(torch.zeros(batch, tokens, dtype=torch.long))
    return inputs


def _example_text_mask(batch: int, tokens: int) -> torch.Tensor:
    mask = torch.ones(batch, tokens)
    mask[0, tokens // 2 :] = 0
    return mask


def _copy_tokenizer(text_encoder_dir: Path, destination: Path, max_tokens: int) -> None:
    from tokenizers import Tokenizer

    destination.mkdir(parents=True, exist_ok=True)
    for file_name in TOKENIZER_FILES:
        if (text_encoder_dir / file_name).exists():
            shutil.copy2(text_encoder_dir / file_name, destination / file_name)
    # The shipped tokenizer.json pads every prompt to 128 tokens (~9x slower text stage);
    # the runtime pads a batch itself, so store it unpadded and truncated at max_tokens.
    tokenizer = Tokenizer.from_file(str(text_encoder_dir / "tokenizer.json"))
    tokenizer.no_padding()
    tokenizer.enable_truncation(max_length=max_tokens)
    tokenizer.save(str(destination / "tokenizer.json"))


def _tokenised_prompts(tokenizer_dir: Path, names: list[str]) -> dict[str, np.ndarray]:
    from tokenizers import Tokenizer

    tokenizer = Tokenizer.from_file(str(tokenizer_dir / "tokenizer.json"))
    encodings = tokenizer.encode_batch(SAMPLE_PROMPTS)
    length = max(len(encoding.ids) for encoding in encodings)
    arrays = {name: np.zeros((len(encodings), length), np.int64) for name in names}
    for row, encoding in enumerate(encodings):
        arrays["input_ids"][row, : len(encoding.ids)] = encoding.ids
        arrays["attention_mask"][row, : len(encoding.ids)] = 1
    return arrays


@dataclass
class GraspGraphs:
    feature_names: list[str]
    output_keys: list[str]
    parity: dict[str, Any]


def spatial_feature_axes(
    model: GraspModel, input_size: int, features: dict[str, torch.Tensor]
) -> dict[str, tuple[int, ...]]:
    """Axes of each image feature that change with the input's height or width."""
    taller = model.encode_image(torch.zeros(1, 3, input_size + FRAME_MULTIPLE, input_size))
    wider = model.encode_image(torch.zeros(1, 3, input_size, input_size + FRAME_MULTIPLE))
    axes = {}
    for name, value in features.items():
        changed = tuple(
            axis
            for axis in range(1, value.ndim)
            if {taller[name].shape[axis], wider[name].shape[axis]} != {value.shape[axis]}
        )
        if changed:
            axes[name] = changed
    return axes


def export_grasp_graphs(
    model: GraspModel,
    folder: Path,
    input_size: int,
    text_dim: int,
    seed: int = 0,
    resize: str = SQUARE,
    verify: bool = True,
) -> GraspGraphs:
    """image_encoder.onnx + grasp_decoder.onnx into `folder`, parity-checked (ParityError)
    unless `verify` is off (graphs written only to be timed)."""
    generator = torch.Generator().manual_seed(seed)
    example_image = torch.randn(2, 3, input_size, input_size, generator=generator)
    example_tokens = torch.randn(2, 8, text_dim, generator=generator)
    example_mask = _example_text_mask(2, 8)
    with torch.inference_mode():
        example_features = model.encode_image(example_image)
        feature_names = sorted(example_features)
        output_keys = graphs.decoder_output_keys(
            model.decode(example_features, example_tokens, example_mask)
        )
        spatial_axes = (
            spatial_feature_axes(model, input_size, example_features) if resize == FRAME else {}
        )
    # Tensors made under inference_mode cannot be traced; plain copies can.
    example_features = {name: value.clone() for name, value in example_features.items()}
    graphs.export_image_encoder(
        model, feature_names, example_image, folder / "image_encoder.onnx", resize == FRAME
    )
    graphs.export_grasp_decoder(
        model,
        feature_names,
        output_keys,
        example_features,
        example_tokens,
        example_mask,
        folder / "grasp_decoder.onnx",
        spatial_axes,
    )
    report = (
        parity.check_grasp_network(
            model, folder, feature_names, output_keys, input_size, text_dim, seed + 1, resize
        )
        if verify
        else {}
    )
    return GraspGraphs(feature_names, output_keys, report)


def export_model_folder(
    model: GraspModel, text_encoder_dir: Path, out_dir: Path, options: ExportOptions
) -> dict[str, Any]:
    """Export `model` and the text encoder into `out_dir`; returns the card written there."""
    model = model.eval()
    input_size = int(model.config.input_size)
    # Served as trained: a model fine-tuned on an imported folder keeps the square fit.
    resize = input_fit(model, options.provenance.get("recipe"))
    antialias = (
        input_antialias(options.provenance.get("recipe"))
        if options.antialias is None
        else options.antialias
    )
    generator = torch.Generator().manual_seed(options.seed)
    transformer, uses_token_types, text_dim = load_text_transformer(text_encoder_dir)
    vocab_size = int(transformer.config.vocab_size)
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".export-", dir=out_dir.parent))
    try:
        grasp_graphs = export_grasp_graphs(
            model, staging, input_size, text_dim, options.seed, resize
        )
        feature_names, output_keys = grasp_graphs.feature_names, grasp_graphs.output_keys
        grasp_report = grasp_graphs.parity
        text_inputs = _example_text_inputs(2, 9, vocab_size, uses_token_types, generator)
        text_input_names = graphs.export_text_encoder(
            transformer, uses_token_types, text_inputs, staging / "text_encoder.onnx"
        )
        _copy_tokenizer(text_encoder_dir, staging / "tokenizer", options.max_tokens)

        text_report = parity.check_text_encoder(
            transformer,
            staging / "text_encoder.onnx",
            text_input_names,
            vocab_size,
            options.seed + 2,
        )
        text_file = "text_encoder.onnx"
        if options.quantize_text == "int8":
            weight_int8.quantize_file(
                staging / "text_encoder.onnx", staging / "text_encoder.int8.onnx"
            )
            text_report["int8"] = parity.compare_text_encoders(
                staging / "text_encoder.onnx",
                staging / "text_encoder.int8.onnx",
                text_input_names,
                vocab_size,
                options.seed + 3,
                prompt_inputs=_tokenised_prompts(staging / "tokenizer", text_input_names),
            )
            # Ship only the int8 graph, under the contract's file name.
            (staging / "text_encoder.onnx").unlink()
            (staging / "text_encoder.int8.onnx").rename(staging / text_file)
        elif options.quantize_text is not None:
            raise ValueError(f"unknown --quantize-text {options.quantize_text!r} (only 'int8')")

        if options.checkpoint is not None:
            torch.save(options.checkpoint, staging / "checkpoint.pt")
        card = card_module.build_card(
            model=model,
            transformer=transformer,
            folder=staging,
            options=options,
            input_size=input_size,
            feature_names=feature_names,
            output_names=[graphs.DECODER_OUTPUTS[key] for key in output_keys],
            text_input_names=text_input_names,
            text_dim=text_dim,
            text_encoder_name=text_encoder_dir.name,
            parity_report={"grasp_network": grasp_report, "text_encoder": text_report},
            preprocess={
                "mean": list(IMAGENET_MEAN),
                "std": list(IMAGENET_STD),
                "color": "RGB",
                "resize": resize,
                "antialias": antialias,
                "resampling": RESAMPLING,
            },
        )
        (staging / "card.json").write_text(json.dumps(card, indent=2) + "\n")
        if out_dir.exists():
            shutil.rmtree(out_dir)
        staging.rename(out_dir)
        return card
    finally:
        if staging.exists():
            shutil.rmtree(staging)
