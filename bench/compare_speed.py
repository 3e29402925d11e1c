"""bench.compare's speed and size of one model: parameters, GFLOPs, batch-1 latency of the grasp
network in PyTorch eager and in onnxruntime (the exported folder's graphs or a fresh export, run
by maskgrasp.grasp_network.GraspNetwork with the service's session settings).

    from bench.compare_speed import measure_model
    measure_model(model, exported_folder_or_None, runs=50, warmup=10)
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from maskgrasp.timing import median_ms

THREADS = 2
LATENCY_TEXT_TOKENS = 12  # a typical instruction ("pick up the red mug by its handle.") + CLS/SEP


def measure_model(model: Any, exported: Path | None, runs: int, warmup: int) -> dict[str, Any]:
    """Parameters, GFLOPs, eager and onnxruntime batch-1 latency of the grasp network."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from maskgrasp.model.registry import count_parameters

    size, text_dim = int(model.config.input_size), int(model.config.text_dim)
    generator = torch.Generator().manual_seed(0)
    image = torch.randn(1, 3, size, size, generator=generator)
    tokens = torch.randn(1, LATENCY_TEXT_TOKENS, text_dim, generator=generator)
    mask = torch.ones(1, LATENCY_TEXT_TOKENS)

    def forward() -> None:
        model.decode(model.encode_image(image), tokens, mask)

    with torch.inference_mode():
        counter = FlopCounterMode(display=False)
        with counter:
            forward()
        eager = median_ms(forward, runs, warmup)
    counts = count_parameters(model)["total"]
    onnx = measure_onnxruntime(model, exported, image, tokens, mask, runs, warmup)
    return {
        "params": counts,
        "gflops": counter.get_total_flops() / 1e9,
        "input_size": size,
        "latency_ms": {"eager": eager, "onnxruntime": onnx["ms"]},
        "onnx_source": onnx["source"],
    }


def measure_onnxruntime(
    model: Any, exported: Path | None, image: Any, tokens: Any, mask: Any, runs: int, warmup: int
) -> dict[str, Any]:
    from export.pipeline import export_grasp_graphs
    from maskgrasp.grasp_network import GraspNetwork
    from maskgrasp.model.registry import input_fit
    from maskgrasp.sessions import SessionSettings

    with tempfile.TemporaryDirectory(prefix="compare-onnx-") as scratch:
        if exported is not None and (exported / "grasp_decoder.onnx").is_file():
            folder, source = exported, str(exported)
        else:
            folder, source = Path(scratch), "exported on the fly by bench.compare"
            # The export's own graphs, as `python -m export` writes them (timed, not checked:
            # a briefly trained model's near-tied proposals need not pass the parity rule).
            export_grasp_graphs(
                model,
                folder,
                int(image.shape[-1]),
                int(tokens.shape[-1]),
                resize=input_fit(model),
                verify=False,
            )
        # The pipeline's own graph runner and session factory, CPU, as the service sets it.
        network = GraspNetwork(
            folder / "image_encoder.onnx",
            folder / "grasp_decoder.onnx",
            SessionSettings(intra_op_threads=THREADS, providers=("cpu",)),
        )
        image_array, tokens_array = image.numpy(), tokens.numpy()
        mask_array = mask.numpy().astype(np.float32)

        def run() -> None:
            network.run(image_array, [1], tokens_array, mask_array)

        return {"ms": median_ms(run, runs, warmup), "source": source}
