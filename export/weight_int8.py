"""Weight-only int8 for an ONNX graph: int8 in the file, fp32 arithmetic at run time.

Why not onnxruntime's `quantize_dynamic`: it also quantises every MatMul's activations at run
time, and on MiniLM that drift (token embeddings off by up to ~0.5) changed the top-1 grasp on
~3-4% of test prompts; targets.md allows 1%. Here only the stored weights are rounded:

* each MatMul weight [K,N] is stored as int8 with one fp32 scale per block of `BLOCK` rows of
  K and per column (symmetric, max-abs / 127);
* each Gather table [V,D] (the word-embedding table is half of MiniLM's bytes) with one
  scale per row.

The graph rebuilds each weight as Reshape(Cast(int8) * scale), which onnxruntime's constant
folding turns back into an fp32 initializer when the session is created, so inference runs
at fp32 speed on weights ~3.5x smaller on disk (MiniLM: 91 → 26 MB); measured drift on
MiniLM: max 0.056 per token-embedding value.

    python -m export.weight_int8 IN.onnx OUT.onnx
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import onnx
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

# 16 rows per scale: with 32 the shipped model's top-1 grasp moved on 1.3% of test prompts,
# with 16 on 0.5% (bench.quantization's criterion, 635 prompts), for 1.3 MB more.
BLOCK = 16
# Small tensors (biases, LayerNorm, position tables of a tiny config) are left in fp32.
MIN_ELEMENTS = 4096


def _symmetric_int8(
    values: NDArray[np.float32], axis: int
) -> tuple[NDArray[np.int8], NDArray[np.float32]]:
    """int8 values and the max-abs / 127 scale over `axis` (kept as a size-1 axis)."""
    scale = np.abs(values).max(axis=axis, keepdims=True) / 127.0
    scale = np.where(scale == 0, 1.0, scale).astype(np.float32)
    quantised = np.clip(np.round(values / scale), -127, 127).astype(np.int8)
    return quantised, scale


def _matmul_weight_nodes(
    name: str, weight: NDArray[np.float32]
) -> tuple[list[onnx.NodeProto], list[onnx.TensorProto]]:
    rows, columns = weight.shape
    block = BLOCK if rows % BLOCK == 0 else rows
    blocked = weight.reshape(rows // block, block, columns)  # [K/b, b, N]
    quantised, scale = _symmetric_int8(blocked, axis=1)  # [K/b,b,N] int8, [K/b,1,N]
    tensors = [
        numpy_helper.from_array(quantised, f"{name}__int8"),
        numpy_helper.from_array(scale, f"{name}__scale"),
        numpy_helper.from_array(np.array([rows, columns], np.int64), f"{name}__shape"),
    ]
    nodes = [
        helper.make_node("Cast", [f"{name}__int8"], [f"{name}__float"], to=TensorProto.FLOAT),
        helper.make_node("Mul", [f"{name}__float", f"{name}__scale"], [f"{name}__blocked"]),
        helper.make_node("Reshape", [f"{name}__blocked", f"{name}__shape"], [name]),  # [K,N]
    ]
    return nodes, tensors


def _gather_table_nodes(
    name: str, table: NDArray[np.float32]
) -> tuple[list[onnx.NodeProto], list[onnx.TensorProto]]:
    quantised, scale = _symmetric_int8(table, axis=1)  # [V,D] int8, [V,1]
    tensors = [
        numpy_helper.from_array(quantised, f"{name}__int8"),
        numpy_helper.from_array(scale, f"{name}__scale"),
    ]
    nodes = [
        helper.make_node("Cast", [f"{name}__int8"], [f"{name}__float"], to=TensorProto.FLOAT),
        helper.make_node("Mul", [f"{name}__float", f"{name}__scale"], [name]),
    ]
    return nodes, tensors


def quantize_weights_int8(model: onnx.ModelProto) -> int:
    """Rewrites `model` in place; returns how many weights were stored as int8."""
    graph = model.graph
    uses: dict[str, list[tuple[str, int]]] = {}
    for node in graph.node:
        for position, name in enumerate(node.input):
            uses.setdefault(name, []).append((node.op_type, position))
    new_nodes: list[onnx.NodeProto] = []
    replaced = 0
    for initializer in list(graph.initializer):
        weight = numpy_helper.to_array(initializer)
        used = uses.get(initializer.name, [])
        if weight.dtype != np.float32 or weight.ndim != 2 or weight.size < MIN_ELEMENTS or not used:
            continue
        if all(use == ("MatMul", 1) for use in used):
            nodes, tensors = _matmul_weight_nodes(initializer.name, weight)
        elif all(use == ("Gather", 0) for use in used):
            nodes, tensors = _gather_table_nodes(initializer.name, weight)
        else:
            continue
        graph.initializer.remove(initializer)
        graph.initializer.extend(tensors)
        new_nodes.extend(nodes)
        replaced += 1
    # The rebuilt weights come first so the graph stays topologically sorted.
    existing = list(graph.node)
    del graph.node[:]
    graph.node.extend(new_nodes + existing)
    onnx.checker.check_model(model)
    return replaced


def quantize_file(source: Path, target: Path) -> int:
    model = onnx.load(str(source))
    replaced = quantize_weights_int8(model)
    onnx.save(model, str(target))
    return replaced


if __name__ == "__main__":
    count = quantize_file(Path(sys.argv[1]), Path(sys.argv[2]))
    print(f"{count} weights stored as int8 in {sys.argv[2]}")
