"""Service configuration from MASKGRASP_* environment variables (pydantic-settings).

Every limit has a documented default; e.g. ``MASKGRASP_MAX_BODY_BYTES=4000000``,
``MASKGRASP_API_KEY=secret``, ``MASKGRASP_CORS_ORIGINS='["http://localhost:3000"]'``,
``MASKGRASP_WARM_PROMPTS='["the red mug", "a banana"]'``, ``MASKGRASP_BATCH_WINDOW_MS=0`` (no
dynamic batching), ``MASKGRASP_PROVIDERS=cuda`` (maskgrasp.sessions). ``python -m service --help`` lists
the command-line overrides. Read by service.app.create_app.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from maskgrasp.sessions import default_intra_op_threads
from maskgrasp.vote import MAX_VOTES


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MASKGRASP_", extra="ignore")

    # Model and onnxruntime
    model_dir: Path = Field(default=Path("models/default"), description="exported model folder")
    workers: int = Field(default=1, ge=1, le=64, description="uvicorn worker processes")
    intra_op_threads: int | None = Field(
        default=None,
        ge=1,
        le=256,
        description="onnxruntime threads per session; default cpus // workers",
    )
    providers: str = Field(
        default="",
        description="onnxruntime execution providers in preference order, comma-separated "
        "(cuda, tensorrt, openvino, ... or onnxruntime's names); CPU is always the fallback",
    )
    check_model_hashes: bool = Field(
        default=True, description="verify each file's sha256 at startup"
    )
    warmup_runs: int = Field(default=3, ge=1, le=50)
    presence_threshold: float | None = Field(
        default=None,
        ge=0.0,
        le=1.0,
        description="overrides the card's calibrated presence threshold",
    )

    # Network
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    api_key: SecretStr | None = Field(default=None, description="when set, requests need this key")
    auth_health: bool = Field(
        default=False, description="also require the key on /healthz and /readyz"
    )
    cors_origins: list[str] = Field(default_factory=list)
    access_log: bool = False
    graceful_shutdown_s: float = Field(default=30.0, ge=0.0)
    replica_id: str = Field(
        default="",
        max_length=128,
        pattern=r"^[A-Za-z0-9._:@#-]*$",
        description="X-Maskgrasp-Replica on every answer; default hostname-pid (a pod name in k8s)",
    )

    # Request limits
    max_body_bytes: int = Field(default=20 * 1024 * 1024, ge=1024, description="whole request body")
    max_image_pixels: int = Field(default=40_000_000, ge=1, description="decoded width × height")
    max_image_side: int = Field(default=12_000, ge=1, description="largest width or height")
    max_prompt_chars: int = Field(default=256, ge=1)
    max_prompts: int = Field(default=16, ge=1, description="prompts per request")
    default_top_k: int = Field(default=5, ge=1)
    max_top_k: int = Field(default=50, ge=1)
    # The shift vote (maskgrasp.vote): K copies of the input, about K times the model's work.
    default_votes: int = Field(default=1, ge=1, le=MAX_VOTES, description="copies per request")
    max_votes: int = Field(default=MAX_VOTES, ge=1, le=MAX_VOTES)
    nms_iou: float = Field(default=0.3, gt=0.0, le=1.0)
    request_timeout_s: float = Field(default=30.0, gt=0.0, description="answer 504 after this long")

    # Dynamic batching: requests that arrive within the window share one image-encoder and
    # one decoder run, up to max_batch_size requests. The window is only waited on while more
    # admitted requests are on their way, so a lone request never waits; 0 turns batching off.
    # Off by default: on this 2-core CPU a batch costs as much per frame as batch-1 runs (CPU
    # time per frame 16.6 / 16.6 / 16.8 / 18.1 ms at batch 1 / 2 / 4 / 8), so batching only
    # adds waiting; with it off, decoding and postprocessing overlap the model runs (README
    # "Service performance"). Batching is for accelerators (MASKGRASP_PROVIDERS).
    batch_window_ms: float = Field(default=0.0, ge=0.0, le=1000.0)
    max_batch_size: int = Field(default=8, ge=1, le=256, description="requests per model run")

    # Overload: model runs (batches) at most this many at once (that many inference threads on
    # the same sessions); beyond the queue answer 503 at once. Two: a lone request still gets
    # both intra-op threads, and under load two runs share the cores. One 2-thread run keeps
    # ~1.1-1.2 of 2 cores busy (CPU time per frame 16.6 ms vs 14.6 ms wall), two concurrent
    # runs cost 16.0 CPU-ms per frame, and the server's CPU per request at concurrency 8 was
    # the same with 1 or 2 (20.5 / 20.5 and 22.9 / 22.0 ms, bench.load's load): so one slot
    # caps throughput at 1 / model time with cores to spare, two are bounded by the CPU.
    # MASKGRASP_MAX_CONCURRENT_INFERENCES=1 runs one at a time, as before.
    # Eight waiting keeps an accepted request within ~5 model-run pairs of its arrival (the
    # load target is p99 <= 15x the single-request p50) and still serves 8 concurrent clients.
    max_concurrent_inferences: int = Field(default=2, ge=1, le=64)
    max_queued_requests: int = Field(default=8, ge=0, le=10_000)
    retry_after_s: int = Field(default=1, ge=0)

    # Text-embedding cache
    text_cache_size: int = Field(default=1024, ge=0)
    warm_prompts: list[str] = Field(default_factory=list, description="encoded at startup")

    def resolved_intra_op_threads(self) -> int:
        return self.intra_op_threads or default_intra_op_threads(self.workers)

    def resolved_replica_id(self) -> str:
        return self.replica_id or f"{socket.gethostname()}-{os.getpid()}"
