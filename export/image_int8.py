"""int8 image encoder: onnxruntime static quantisation calibrated on validation scenes.

    python -m export.image_int8 --model models/default --calibration-data data/bench_v1/val \
        --out build/default_int8 [--images 256] [--format qdq|qoperator] [--method minmax|entropy|percentile]
        [--modules model.backbone|all] [--ops Conv,Clip,Relu,Add] [--per-tensor] [--reduce-range]

Writes a complete model folder at --out: a copy of --model (or --model itself, when --out is the
same folder) plus `image_encoder_int8.onnx`, with the card's `graphs.image_encoder` naming the
int8 file, its checksum in `files`, and the quantisation settings under `image_encoder`. The fp32
encoder stays in the folder (the card lists it) so the two can be compared and swapped back.

Calibration images are the validation folder's scenes (never test scenes), decoded by
maskgrasp.imageio and resampled by maskgrasp.preprocess, exactly as training and the service.
The default settings are the ones bench.quantization measured best on this CPU (docs/results.md):
QDQ, per-channel int8 weights, uint8 activations, MinMax over 256 images, the backbone's
convolutions with their activations and residual sums (the heads and everything after the
proposals' top-k stay fp32).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quant_pre_process,
    quantize_static,
)

from maskgrasp.card import ModelCard, sha256_of
from maskgrasp.geometry import SQUARE
from maskgrasp.imageio import read_image
from maskgrasp.preprocess import NO_ANTIALIAS, model_input

INT8_FILE = "image_encoder_int8.onnx"
FP32_FILE = "image_encoder.onnx"
FORMATS = {"qdq": QuantFormat.QDQ, "qoperator": QuantFormat.QOperator}
METHODS = {
    "minmax": CalibrationMethod.MinMax,
    "entropy": CalibrationMethod.Entropy,
    "percentile": CalibrationMethod.Percentile,
}
TYPES = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}


@dataclass(frozen=True)
class Int8Options:
    """How the encoder is quantised (recorded in the card)."""

    # Weight-name prefixes of the convolutions to quantise, with the activations and residual
    # sums between them (`conv_chain`); empty: every node of an `ops` type.
    modules: tuple[str, ...] = ("model.backbone",)
    ops: tuple[str, ...] = ("Conv", "Clip", "Relu", "Add")
    format: str = "qdq"
    per_channel: bool = True
    reduce_range: bool = False
    method: str = "minmax"
    activation_type: str = "uint8"
    weight_type: str = "int8"
    images: int = 256

    def __post_init__(self) -> None:
        for value, allowed, what in (
            (self.format, FORMATS, "format"),
            (self.method, METHODS, "method"),
            (self.activation_type, TYPES, "activation type"),
            (self.weight_type, TYPES, "weight type"),
        ):
            if value not in allowed:
                raise ValueError(f"unknown {what} {value!r}; choose from {sorted(allowed)}")
        if self.images < 1:
            raise ValueError("calibration needs at least one image")


def conv_chain(graph: onnx.GraphProto, prefixes: Sequence[str], ops: Sequence[str]) -> list[str]:
    """Names of the Conv nodes whose weights start with a prefix, and of the `ops` nodes
    (activations, residual Adds) whose every computed input comes from that chain.

    Quantising the activations and sums too keeps a block int8 from one convolution to the
    next; a chain of convolutions alone pays a dequantise + quantise pair at every Add.
    """
    constants = {init.name for init in graph.initializer}
    constants |= {out for node in graph.node if node.op_type == "Constant" for out in node.output}
    chain: list[str] = []
    produced: set[str] = set()
    for node in graph.node:  # ONNX graphs are topologically sorted
        computed = [name for name in node.input if name and name not in constants]
        if node.op_type == "Conv":
            member = any(name.startswith(tuple(prefixes)) for name in node.input)
        else:
            member = node.op_type in ops and bool(computed) and set(computed) <= produced
        if member:
            chain.append(node.name)
            produced.update(node.output)
    return chain


def calibration_images(folder: Path, count: int) -> list[Path]:
    """The first `count` scene images of a validation folder, in a stable (sorted) order."""
    paths = sorted((folder / "image").glob("*.jpg"))
    if not paths:
        raise FileNotFoundError(f"no calibration images in {folder / 'image'}")
    return paths[:count]


class ImageFolderReader(CalibrationDataReader):
    """Feeds the encoder's `image` input from image files, one [1,3,Hi,Wi] batch at a time,
    resized and prefiltered as the card says (maskgrasp.preprocess)."""

    def __init__(
        self,
        paths: Sequence[Path],
        size: int,
        mean: Any,
        std: Any,
        resize: str = SQUARE,
        antialias: float = NO_ANTIALIAS,
    ) -> None:
        self.paths, self.size, self.resize = list(paths), size, resize
        self.antialias = antialias
        self.mean, self.std = np.asarray(mean, np.float32), np.asarray(std, np.float32)
        self._iterator: Iterator[Path] = iter(self.paths)

    def get_next(self) -> dict[str, np.ndarray] | None:
        path = next(self._iterator, None)
        if path is None:
            return None
        rgb = read_image(path)
        image = model_input(rgb, self.size, self.mean, self.std, self.resize, self.antialias)[0]
        return {"image": image}

    def rewind(self) -> None:
        self._iterator = iter(self.paths)


def quantize_encoder(
    source: Path, target: Path, reader: CalibrationDataReader, options: Int8Options
) -> None:
    """fp32 encoder graph → int8 graph (shape inference and graph clean-up first)."""
    with tempfile.TemporaryDirectory() as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        # ONNX shape inference lets the quantiser see every tensor's type (the symbolic one
        # fails on this graph); the optimisation folds what onnxruntime would fold anyway,
        # before ranges are measured.
        quant_pre_process(str(source), str(prepared), skip_symbolic_shape=True)
        graph = onnx.load(str(prepared)).graph
        chain = conv_chain(graph, options.modules, options.ops) if options.modules else None
        if chain is not None and not chain:
            raise ValueError(f"no convolution has weights under {list(options.modules)}")
        quantize_static(
            str(prepared),
            str(target),
            reader,
            quant_format=FORMATS[options.format],
            op_types_to_quantize=list(options.ops) or None,
            nodes_to_quantize=chain,
            per_channel=options.per_channel,
            reduce_range=options.reduce_range,
            activation_type=TYPES[options.activation_type],
            weight_type=TYPES[options.weight_type],
            calibrate_method=METHODS[options.method],
        )


def install_encoder(folder: Path, int8_graph: Path, record: dict[str, Any]) -> dict[str, Any]:
    """Put an int8 encoder into a model folder and make the card name it; returns the card."""
    card_path = folder / "card.json"
    card: dict[str, Any] = json.loads(card_path.read_text())
    target = folder / INT8_FILE
    if int8_graph.resolve() != target.resolve():
        shutil.copyfile(int8_graph, target)
    card.setdefault("graphs", {})["image_encoder"] = INT8_FILE
    card.setdefault("files", {})[INT8_FILE] = {
        "sha256": sha256_of(target),
        "bytes": target.stat().st_size,
    }
    card["image_encoder"] = record
    ModelCard.from_dict(card)  # the card must stay one the pipeline reads
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return card


def build_int8_folder(
    model: Path, calibration_data: Path, out: Path, options: Int8Options
) -> dict[str, Any]:
    """Quantise `model`'s fp32 encoder into the model folder `out`; returns the new card."""
    card = ModelCard.read(model)
    if out.resolve() != model.resolve():
        if out.exists():
            shutil.rmtree(out)
        shutil.copytree(model, out)
    paths = calibration_images(calibration_data, options.images)
    reader = ImageFolderReader(
        paths, card.input_size, card.mean, card.std, card.resize, card.antialias
    )
    with tempfile.TemporaryDirectory() as scratch:
        graph = Path(scratch) / INT8_FILE
        quantize_encoder(out / FP32_FILE, graph, reader, options)
        record = {
            "precision": "int8",
            "fp32_graph": FP32_FILE,
            "quantisation": {**asdict(options), "images": len(paths)},
            "calibration_data": str(calibration_data),
        }
        return install_encoder(out, graph, record)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export.image_int8", description=__doc__)
    parser.add_argument("--model", type=Path, required=True, help="exported fp32 model folder")
    parser.add_argument("--calibration-data", type=Path, required=True, help="validation folder")
    parser.add_argument("--out", type=Path, required=True, help="model folder to write")
    defaults = Int8Options()
    parser.add_argument("--images", type=int, default=defaults.images)
    parser.add_argument("--format", choices=sorted(FORMATS), default=defaults.format)
    parser.add_argument(
        "--modules",
        default=",".join(defaults.modules),
        help="weight-name prefixes of the convolutions to quantise; 'all' = by --ops alone",
    )
    parser.add_argument("--ops", default=",".join(defaults.ops), help="op types; 'all' = every")
    parser.add_argument("--method", choices=sorted(METHODS), default=defaults.method)
    parser.add_argument("--per-tensor", action="store_true", help="one weight scale per tensor")
    parser.add_argument("--reduce-range", action="store_true", help="7-bit weights")
    parser.add_argument(
        "--activation-type", choices=sorted(TYPES), default=defaults.activation_type
    )
    args = parser.parse_args(argv)
    if (args.model / FP32_FILE).is_file() is False:
        print(f"{args.model} has no {FP32_FILE}", file=sys.stderr)
        return 2
    options = Int8Options(
        modules=() if args.modules == "all" else tuple(m for m in args.modules.split(",") if m),
        format=args.format,
        ops=() if args.ops == "all" else tuple(op for op in args.ops.split(",") if op),
        per_channel=not args.per_tensor,
        reduce_range=args.reduce_range,
        method=args.method,
        activation_type=args.activation_type,
        images=args.images,
    )
    card = build_int8_folder(args.model, args.calibration_data, args.out, options)
    size = card["files"][INT8_FILE]["bytes"] / 1e6
    print(f"wrote {args.out / INT8_FILE} ({size:.1f} MB), card names it as the image encoder")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
