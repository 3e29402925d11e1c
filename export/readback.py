"""Read an exported model folder's weights back into a training checkpoint.

    python -m export.readback models/default --out runs/default/checkpoint.pt

Folders exported by ``python -m export`` carry ``checkpoint.pt`` (fp32, no optimiser, no text
encoder; listed with its sha256 in card.json); ``load_weights`` returns it. A folder without one
(the shipped models/default predates it) is read back from its ONNX initialisers and card.json
into the same format as maskgrasp.train's ``model_checkpoint`` (model_name, config, state_dict,
step, text_encoder, recipe, ...). The initialiser names do not all map to the state dict:

* ``model.<key>`` → the state-dict entry ``<key>``, same shape;
* a generated name feeding a MatMul whose result gets ``model.<linear>.bias`` added → the
  transposed weight of that nn.Linear (the exporter stores ``x @ W.T`` as ``x @ W'``);
* ``model.<conv>.weight`` with ``model.<conv>.weight_bias``: the exporter folded the
  BatchNorm2d that follows the convolution into it, and only the product survives. The
  convolution gets the folded weight and the BatchNorm becomes the identity plus the folded
  bias (weight 1, bias = folded bias, running mean 0, running variance 1 - eps): the same
  function in eval mode, but not the original statistics, so fine-tuning from a read-back
  checkpoint keeps BatchNorm in eval mode (``train.freeze_batchnorm = true``);
* weights no graph uses (the segmentation head's foreground and embedding convolutions, used
  only by segmentation pre-training) stay at their seeded initialisation, listed under
  ``readback.missing``.

The read-back model is checked against onnxruntime with export.parity before it is returned.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import onnx
import torch
from onnx import numpy_helper
from torch import nn

from export.graphs import DECODER_OUTPUTS
from export.parity import check_grasp_network
from maskgrasp.card import ModelCard

CHECKPOINT_FILE = "checkpoint.pt"
GRAPH_FILES = ("image_encoder.onnx", "grasp_decoder.onnx")
PREFIX = "model."


class ReadbackError(ValueError):
    """The folder's graphs do not map onto the architecture its card names."""


def _conv_batchnorm_pairs(model: nn.Module) -> dict[str, str]:
    """{conv module name: the BatchNorm2d right after it in the same Sequential}."""
    pairs: dict[str, str] = {}
    for name, module in model.named_modules():
        if not isinstance(module, nn.Sequential):
            continue
        children = list(module.named_children())
        for (first_name, first), (second_name, second) in itertools.pairwise(children):
            if isinstance(first, nn.Conv2d) and isinstance(second, nn.BatchNorm2d):
                prefix = f"{name}." if name else ""
                pairs[prefix + first_name] = prefix + second_name
    return pairs


def _linear_weight_key(bias_key: str) -> str:
    if bias_key.endswith("in_proj_bias"):  # nn.MultiheadAttention's packed projection
        return bias_key.removesuffix("in_proj_bias") + "in_proj_weight"
    return bias_key.removesuffix("bias") + "weight"


def graph_tensors(path: Path) -> dict[str, torch.Tensor]:
    """{state-dict key: tensor} recoverable from one graph (folded convs as `<conv>.folded_*`)."""
    graph = onnx.load(str(path)).graph
    arrays = {item.name: numpy_helper.to_array(item) for item in graph.initializer}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    tensors: dict[str, torch.Tensor] = {}
    for name, array in arrays.items():
        if name.startswith(PREFIX):
            tensors[name[len(PREFIX) :]] = torch.from_numpy(array.copy())
            continue
        for node in consumers.get(name, []):
            if node.op_type != "MatMul" or list(node.input).index(name) != 1:
                continue
            for follower in consumers.get(node.output[0], []):
                biases = [i for i in follower.input if i.startswith(PREFIX)]
                if follower.op_type == "Add" and len(biases) == 1:
                    key = _linear_weight_key(biases[0][len(PREFIX) :])
                    tensors[key] = torch.from_numpy(array.T.copy())
    return tensors


def read_back(folder: Path, verify: bool = True) -> dict[str, Any]:
    """A training checkpoint rebuilt from `folder`'s ONNX graphs and card.json."""
    from maskgrasp.model.registry import build_model

    folder = Path(folder)
    card = json.loads((folder / "card.json").read_text())
    config = dict(card.get("model_config") or {})
    torch.manual_seed(0)  # the weights no graph holds start where a fresh model would
    model = build_model(card["architecture"], {**config, "pretrained_backbone": False}).eval()
    state = model.state_dict()
    found: dict[str, torch.Tensor] = {}
    for graph_file in GRAPH_FILES:
        found.update(graph_tensors(folder / graph_file))
    folded: list[str] = []
    for conv, batchnorm in _conv_batchnorm_pairs(model).items():
        folded_bias = found.pop(f"{conv}.weight_bias", None)
        if folded_bias is None:
            continue
        folded.append(batchnorm)
        module: Any = model.get_submodule(batchnorm)
        found[f"{batchnorm}.weight"] = torch.ones_like(folded_bias)
        found[f"{batchnorm}.bias"] = folded_bias
        found[f"{batchnorm}.running_mean"] = torch.zeros_like(folded_bias)
        found[f"{batchnorm}.running_var"] = torch.full_like(folded_bias, 1.0 - module.eps)
        if f"{conv}.bias" in state:
            found[f"{conv}.bias"] = torch.zeros_like(folded_bias)
    unknown = sorted(key for key in found if key not in state)
    if unknown:
        raise ReadbackError(f"{folder}: initialisers not in a {card['architecture']}: {unknown}")
    for key, tensor in found.items():
        if tuple(tensor.shape) != tuple(state[key].shape):
            raise ReadbackError(
                f"{folder}: {key} has shape {list(tensor.shape)} in the graph, "
                f"{list(state[key].shape)} in the model"
            )
        state[key] = tensor.to(state[key].dtype)
    missing = sorted(
        key for key in state if key not in found and not key.endswith("num_batches_tracked")
    )
    model.load_state_dict(state)
    parity: dict[str, Any] | None = None
    if verify:
        typed = ModelCard.read(folder)
        keys = {graph_name: key for key, graph_name in DECODER_OUTPUTS.items()}
        parity = check_grasp_network(
            model,
            folder,
            list(typed.feature_names),
            [keys[name] for name in typed.decoder_outputs],
            typed.input_size,
            typed.text_dim,
            seed=0,
            resize=typed.resize,
        )
    training = card.get("training") or {}
    recipe = training.get("recipe") or {}
    text = card.get("text") or {}
    return {
        "model_name": card["architecture"],
        "config": config,
        "state_dict": model.state_dict(),
        "stage": "grasp",
        "step": training.get("step"),
        "text_encoder": {
            "name": text.get("encoder"),
            "path": None,
            "dim": text.get("dim"),
            "max_tokens": text.get("max_tokens"),
        },
        "recipe": recipe,
        "data": {k: v for k, v in (recipe.get("data") or {}).items() if k in ("seed", "split")},
        "seed": training.get("seed"),
        "readback": {
            "source": str(folder),
            "card_version": card.get("version"),
            "folded_batchnorm": folded,
            "missing": missing,
            "parity": parity,
        },
    }


def load_weights(source: str | Path) -> dict[str, Any]:
    """A checkpoint file, or an exported folder's checkpoint.pt (read back when it has none).

    A folder's checkpoint.pt is plain data and loads with ``weights_only=True`` (folders are
    shared); a checkpoint file named directly is trusted like ``python -m export --checkpoint``.
    """
    path = Path(source)
    if not path.is_dir():
        loaded: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=False)
        return loaded
    if not (path / CHECKPOINT_FILE).is_file():
        return read_back(path)
    checkpoint: dict[str, Any] = torch.load(
        path / CHECKPOINT_FILE, map_location="cpu", weights_only=True
    )
    return checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m export.readback", description=__doc__.split("\n")[0]
    )
    parser.add_argument("folder", type=Path, help="exported model folder (models/NAME)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    args = parser.parse_args(argv)
    try:
        checkpoint = read_back(args.folder)
    except (ReadbackError, RuntimeError) as error:  # ParityError is a RuntimeError
        print(f"read-back refused: {error}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint, args.out)
    details = checkpoint["readback"]
    worst = details["parity"]["max_abs_diff"] if details["parity"] else None
    print(
        f"wrote {args.out}: {checkpoint['model_name']} step {checkpoint['step']}, "
        f"{len(details['folded_batchnorm'])} folded BatchNorms, "
        f"{len(details['missing'])} tensors in no graph, parity {json.dumps(worst)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
