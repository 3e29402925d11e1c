"""The ONNX graphs of an exported model: image encoder, grasp decoder and text encoder.

Every model of the registry exposes ``encode_image(image) -> dict`` and
``decode(features, text_tokens, text_mask) -> dict`` (docs/interfaces.md). The wrappers below
turn those dicts into fixed, named graph inputs and outputs, and ``torch.onnx.export`` with
``dynamo=True`` at its default opset writes them with dynamic batch (and token) axes; a model
that takes camera frames as they are (card preprocess.resize "frame") also gets dynamic input
height and width, in multiples of 32, and its decoder the image features' spatial axes.
Decoding, NMS and letterbox mapping stay outside the graphs, in maskgrasp/geometry.py.

Used by export.pipeline; run ``python -m export --help`` for the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from maskgrasp.geometry import FRAME_MULTIPLE

# Graph output names of the decoder, in this order; `attention` only when the model gives it.
DECODER_OUTPUTS = {
    "pred_rects": "rects",
    "pred_scores": "scores",
    "pred_presence": "presence",
    "pred_attention": "attention",
}
TEXT_OUTPUT = "token_embeddings"
# Any nn.Module with the registry interface (encode_image, decode, config; docs/interfaces.md),
# and a Hugging Face encoder: typed loosely because nn.Module's attributes are dynamic.
GraspModel = Any
TextTransformer = Any


class ImageEncoderGraph(nn.Module):
    """image [B,3,Hi,Wi] → the model's image features, as a tuple in `feature_names` order."""

    def __init__(self, model: GraspModel, feature_names: list[str]) -> None:
        super().__init__()
        self.model = model
        self.feature_names = feature_names

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        features = self.model.encode_image(image)
        return tuple(features[name] for name in self.feature_names)


class GraspDecoderGraph(nn.Module):
    """(image features..., text_tokens [B,K,D], text_mask [B,K] float) → rects, scores, ..."""

    def __init__(self, model: GraspModel, feature_names: list[str], output_keys: list[str]):
        super().__init__()
        self.model = model
        self.feature_names = feature_names
        self.output_keys = output_keys

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        *feature_values, text_tokens, text_mask = inputs
        features = dict(zip(self.feature_names, feature_values, strict=True))
        outputs = self.model.decode(features, text_tokens, text_mask)
        return tuple(outputs[key] for key in self.output_keys)


class TextEncoderGraph(nn.Module):
    """A Hugging Face encoder: (input_ids, attention_mask[, token_type_ids]) → token embeddings."""

    def __init__(self, transformer: TextTransformer, uses_token_types: bool) -> None:
        super().__init__()
        self.transformer = transformer
        self.uses_token_types = uses_token_types

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        names = ["input_ids", "attention_mask"] + (
            ["token_type_ids"] if self.uses_token_types else []
        )
        keyword_inputs = dict(zip(names, inputs, strict=True))
        return self.transformer(**keyword_inputs).last_hidden_state


def decoder_output_keys(decoder_outputs: dict[str, torch.Tensor]) -> list[str]:
    """The model outputs that become graph outputs; the three required ones must be there."""
    missing = [
        key for key in ("pred_rects", "pred_scores", "pred_presence") if key not in decoder_outputs
    ]
    if missing:
        raise ValueError(f"model.decode() lacks the required outputs {missing}")
    return [key for key in DECODER_OUTPUTS if key in decoder_outputs]


def _save(program: torch.onnx.ONNXProgram | None, path: Path) -> None:
    if program is None:
        raise RuntimeError(f"torch.onnx.export returned no program for {path.name}")
    # The exporter annotates every node with debugging metadata that includes Python object
    # addresses (`<function sym_float at 0x7f...>`) and the graph with its shape constraints
    # printed in hash order (PYTHONHASHSEED), so two exports of one checkpoint differed byte
    # for byte; without them an export is reproducible and its card's sha256 stable.
    program.model.graph.metadata_props.clear()
    nodes = list(program.model.graph.all_nodes())
    for function in program.model.functions.values():
        function.metadata_props.clear()
        nodes += function.all_nodes()
    for node in nodes:
        node.metadata_props.clear()
    # One self-contained file per graph: simpler to hash, ship and load than external data.
    program.save(str(path), external_data=False)


def export_image_encoder(
    model: GraspModel,
    feature_names: list[str],
    example_image: torch.Tensor,
    path: Path,
    any_input_shape: bool = False,
) -> None:
    """`any_input_shape`: height and width are graph axes too (multiples of FRAME_MULTIPLE)."""
    batch = torch.export.Dim("batch", min=1, max=1024)
    axes: dict[int, Any] = {0: batch}
    if any_input_shape:
        axes[2] = FRAME_MULTIPLE * torch.export.Dim("height_blocks", min=2, max=64)
        axes[3] = FRAME_MULTIPLE * torch.export.Dim("width_blocks", min=2, max=64)
    program = torch.onnx.export(
        ImageEncoderGraph(model, feature_names).eval(),
        (example_image,),
        dynamo=True,
        input_names=["image"],
        output_names=feature_names,
        dynamic_shapes=(axes,),
        optimize=True,
        verbose=False,
    )
    _save(program, path)


def export_grasp_decoder(
    model: GraspModel,
    feature_names: list[str],
    output_keys: list[str],
    example_features: dict[str, torch.Tensor],
    example_tokens: torch.Tensor,
    example_mask: torch.Tensor,
    path: Path,
    spatial_axes: dict[str, tuple[int, ...]] | None = None,
) -> None:
    """`spatial_axes`: per image feature, the axes that follow the input's height and width."""
    batch = torch.export.Dim("batch", min=1, max=1024)
    tokens = torch.export.Dim("tokens", min=1, max=512)
    feature_values = tuple(example_features[name] for name in feature_names)

    def feature_axes(name: str) -> dict[int, Any]:
        axes: dict[int, Any] = {0: batch}
        for axis in (spatial_axes or {}).get(name, ()):
            axes[axis] = torch.export.Dim(f"{name}_{axis}", min=2, max=4096)
        return axes

    dynamic_shapes = tuple(feature_axes(name) for name in feature_names) + (
        {0: batch, 1: tokens},
        {0: batch, 1: tokens},
    )
    program = torch.onnx.export(
        GraspDecoderGraph(model, feature_names, output_keys).eval(),
        (*feature_values, example_tokens, example_mask),
        dynamo=True,
        input_names=[*feature_names, "text_tokens", "text_mask"],
        output_names=[DECODER_OUTPUTS[key] for key in output_keys],
        # forward(*inputs): torch.export wants one entry per parameter, the varargs as a tuple.
        dynamic_shapes=(dynamic_shapes,),
        optimize=True,
        verbose=False,
    )
    _save(program, path)


def export_text_encoder(
    transformer: TextTransformer,
    uses_token_types: bool,
    example_inputs: list[torch.Tensor],
    path: Path,
) -> list[str]:
    """Writes the text encoder graph; returns its input names."""
    names = ["input_ids", "attention_mask"] + (["token_type_ids"] if uses_token_types else [])
    batch = torch.export.Dim("batch", min=1, max=1024)
    tokens = torch.export.Dim("tokens", min=1, max=512)
    program = torch.onnx.export(
        TextEncoderGraph(transformer, uses_token_types).eval(),
        tuple(example_inputs),
        dynamo=True,
        input_names=names,
        output_names=[TEXT_OUTPUT],
        dynamic_shapes=(tuple({0: batch, 1: tokens} for _ in names),),
        optimize=True,
        verbose=False,
    )
    _save(program, path)
    return names
