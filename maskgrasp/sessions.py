"""The one onnxruntime session factory: threads, spinning, execution providers, optimisation.

Every onnxruntime session of the project is made here (the pipeline, export's parity checks,
the benches), so all of them run a graph the same way:

- threads: `intra_op_threads` (default: this process's share of the cores), one inter-op
  thread, sequential execution;
- spinning off by default: idle pool threads sleep instead of spinning, so they do not take
  the core the service's event loop (or a second session) needs; measured here it also
  lowered the shipped model's batch-1 time from ~20 to ~15 ms on 2 shared cores;
- providers: ``MASKGRASP_PROVIDERS`` (comma-separated, e.g. ``CUDAExecutionProvider`` or
  ``cuda,cpu``) in order of preference, only those this onnxruntime build has, always ending
  with the CPU provider as the fallback; unknown names are an error, uninstalled ones a warning;
- graph optimisation: ORT_ENABLE_ALL.

    python -m maskgrasp.sessions GRAPH.onnx   # the providers a session would get, and its inputs
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import onnxruntime as ort

logger = logging.getLogger("maskgrasp.sessions")
CPU = "CPUExecutionProvider"
PROVIDERS_ENV = "MASKGRASP_PROVIDERS"
SHORT_NAMES = {
    "cpu": CPU,
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "dnnl": "DnnlExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "rocm": "ROCMExecutionProvider",
}


def default_intra_op_threads(workers: int = 1) -> int:
    """One worker's share of the cores, so several workers do not oversubscribe them."""
    cpu_count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cpu_count or 1) // max(1, workers))


def resolve_providers(requested: Sequence[str] | str | None = None) -> list[str]:
    """Providers in preference order, filtered to the installed ones, CPU always last.

    `requested` defaults to ``MASKGRASP_PROVIDERS``; names may be onnxruntime's or short
    (cuda, tensorrt, openvino, cpu). An unknown name raises ValueError.
    """
    if requested is None:
        requested = os.environ.get(PROVIDERS_ENV, "")
    names = requested.split(",") if isinstance(requested, str) else list(requested)
    available = set(ort.get_available_providers())
    known = {*SHORT_NAMES.values(), *available}
    chosen: list[str] = []
    for raw in names:
        name = SHORT_NAMES.get(raw.strip().lower(), raw.strip())
        if not name:
            continue
        if name not in known and not name.endswith("ExecutionProvider"):
            raise ValueError(
                f"{PROVIDERS_ENV}: unknown execution provider {raw!r}; "
                f"short names {sorted(SHORT_NAMES)} or onnxruntime's names"
            )
        if name not in available:
            logger.warning("execution provider %s is not in this onnxruntime build; skipped", name)
            continue
        if name not in chosen:
            chosen.append(name)
    if CPU in chosen:
        chosen.remove(CPU)
    return [*chosen, CPU]


@dataclass(frozen=True)
class SessionSettings:
    intra_op_threads: int | None = None  # None: default_intra_op_threads()
    spinning: bool = False
    providers: tuple[str, ...] | None = None  # None: MASKGRASP_PROVIDERS, then CPU

    def resolved_threads(self) -> int:
        return self.intra_op_threads or default_intra_op_threads()

    def resolved_providers(self) -> list[str]:
        return resolve_providers(self.providers)


def create_session(
    path: str | Path, settings: SessionSettings | None = None
) -> ort.InferenceSession:
    """An InferenceSession for one graph file; onnxruntime's own errors propagate."""
    settings = settings or SessionSettings()
    options = ort.SessionOptions()
    options.intra_op_num_threads = settings.resolved_threads()
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry(
        "session.intra_op.allow_spinning", "1" if settings.spinning else "0"
    )
    return ort.InferenceSession(str(path), options, providers=settings.resolved_providers())


def active_provider(session: ort.InferenceSession) -> str:
    """The provider that runs the session's graph first (CPU when nothing else loaded)."""
    providers = session.get_providers()
    return providers[0] if providers else CPU


if __name__ == "__main__":
    session = create_session(sys.argv[1])
    print("providers", session.get_providers())
    print("inputs", [(value.name, value.shape) for value in session.get_inputs()])
