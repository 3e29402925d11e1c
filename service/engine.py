"""The inference engine behind ``POST /grasp``: model loading, admission control, the stages.

- Loading runs in a thread at startup (the server answers /healthz meanwhile): verify and open
  the exported folder, encode the warm prompts, run a warmup; any failure leaves the engine
  "failed" with the reason, which /readyz reports, instead of crashing the process.
- Admission: at most `max_concurrent_inferences` requests run inference at once (each uses the
  session's intra-op threads) and at most `max_queued_requests` wait; beyond that the answer is
  503 `overloaded` with Retry-After at once, from service/admission.py's middleware before the
  body is read. The whole wait + run is bounded by the request timeout (504); a slot (and the
  request's admission ticket) is given back only when its thread has really finished.
- Inference runs off the event loop in a dedicated thread pool: decode, text (LRU cache),
  grasp network (image encoded once for every prompt), postprocess, optional depth poses.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maskgrasp.runtime import GraspRuntime, PromptResult
from service import pose
from service.admission import Admission, Ticket
from service.errors import ApiError
from service.images import configure_pillow, decode_for_model
from service.metrics import ServiceMetrics
from service.parsing import GraspQuery
from service.settings import Settings
from service.text_cache import TextEmbeddingCache, normalise_prompt

logger = logging.getLogger("service.engine")


@dataclass
class Outcome:
    width: int
    height: int
    results: list[PromptResult]
    text_cached: list[bool]
    poses: list[list[pose.GraspPose] | None]
    timing_ms: dict[str, float]
    attention: list[np.ndarray | None] = field(default_factory=list)  # [Hf,Wf] per prompt


class Engine:
    def __init__(self, settings: Settings, metrics: ServiceMetrics) -> None:
        self.settings = settings
        self.metrics = metrics
        self.state = "loading"
        self.reason = "the model is loading"
        self.runtime: GraspRuntime | None = None
        self.latency_ms: dict[str, float] = {}
        self.startup_s: float | None = None
        self.cache = TextEmbeddingCache(settings.text_cache_size)
        self.executor = ThreadPoolExecutor(
            max_workers=settings.max_concurrent_inferences, thread_name_prefix="inference"
        )
        self._slots = asyncio.Semaphore(settings.max_concurrent_inferences)
        self.admission = Admission(
            settings.max_concurrent_inferences + settings.max_queued_requests
        )
        self._loader: threading.Thread | None = None
        configure_pillow(settings.max_image_pixels)

    # --- lifecycle ---------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self.state == "ready"

    def start_loading(self) -> None:
        self._loader = threading.Thread(target=self.load, name="model-loader", daemon=True)
        self._loader.start()

    def load(self) -> None:
        started = time.perf_counter()
        try:
            runtime = GraspRuntime(
                self.settings.model_dir,
                intra_op_threads=self.settings.resolved_intra_op_threads(),
                check_hashes=self.settings.check_model_hashes,
                presence_threshold=self.settings.presence_threshold,
            )
            for prompt in self.settings.warm_prompts:
                key = normalise_prompt(prompt)
                if key:
                    self.cache.put(key, runtime.encode_text([key])[0])
            self.latency_ms = runtime.warmup(self.settings.warmup_runs)
        except Exception as error:  # any failure must leave a reason, never a crash
            self.state, self.reason = "failed", f"model not loaded: {error}"
            logger.error("model folder %s refused: %s", self.settings.model_dir, error)
            return
        self.runtime = runtime
        self.startup_s = time.perf_counter() - started
        self.state, self.reason = "ready", "ready"
        self.metrics.ready.set(1)
        logger.info(
            "model %s %s ready in %.2f s (grasp network %.1f ms, %d threads)",
            runtime.card.get("name"),
            runtime.card.get("version"),
            self.startup_s,
            self.latency_ms.get("grasp_network_ms", float("nan")),
            runtime.intra_op_threads,
        )

    def wait_loaded(self, timeout_s: float | None = None) -> None:
        if self._loader is not None:
            self._loader.join(timeout_s)

    def shutdown(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=False)

    # --- admission ---------------------------------------------------------------------------

    def overloaded(self) -> ApiError:
        self.metrics.rejected.labels("overloaded").inc()
        retry = {"Retry-After": str(self.settings.retry_after_s)}
        return ApiError(503, "overloaded", "too many requests in flight; retry later", retry)

    async def run(self, query: GraspQuery, started: float, ticket: Ticket | None) -> Outcome:
        """Wait for a slot (bounded queue), run `infer` in the pool; 503/504 as documented.

        `ticket` is the request's admission (service/admission.py); without one (a caller
        that bypasses the middleware) the engine takes its own or answers 503 `overloaded`.
        """
        if not self.ready:
            raise ApiError(503, "not_ready", self.reason, {"Retry-After": "1"})
        own_ticket = ticket is None
        if ticket is None:
            ticket = self.admission.try_enter()
            if ticket is None:
                raise self.overloaded()
        try:
            return await self._run_admitted(query, started, ticket)
        finally:
            if own_ticket:
                ticket.release()

    async def _run_admitted(self, query: GraspQuery, started: float, ticket: Ticket) -> Outcome:
        deadline = started + self.settings.request_timeout_s
        self.metrics.queued.inc()
        try:
            async with asyncio.timeout(max(0.0, deadline - time.perf_counter())):
                await self._slots.acquire()
        except TimeoutError:
            self.metrics.rejected.labels("timeout").inc()
            raise ApiError(504, "timeout", "timed out waiting for an inference slot") from None
        finally:
            self.metrics.queued.dec()
        loop = asyncio.get_running_loop()
        try:
            future = loop.run_in_executor(self.executor, self.infer, query)
        except RuntimeError:  # the pool is shutting down
            self._slots.release()
            raise ApiError(503, "not_ready", "the service is shutting down") from None
        # The slot and the admission are freed when the thread is done, even if this request
        # has timed out meanwhile.
        ticket.hold()

        def thread_done(_: object) -> None:
            self._slots.release()
            ticket.release()

        future.add_done_callback(thread_done)
        try:
            return await asyncio.wait_for(
                asyncio.shield(future), max(0.0, deadline - time.perf_counter())
            )
        except TimeoutError:
            self.metrics.rejected.labels("timeout").inc()
            raise ApiError(504, "timeout", "the inference took too long") from None

    # --- the stages (in a pool thread) --------------------------------------------------------

    def text_embeddings(
        self, runtime: GraspRuntime, prompts: list[str]
    ) -> tuple[list[np.ndarray], list[bool]]:
        keys = [normalise_prompt(prompt) for prompt in prompts]
        found = {key: self.cache.get(key) for key in dict.fromkeys(keys)}
        missing = [key for key, embedding in found.items() if embedding is None]
        if missing:
            for key, embedding in zip(missing, runtime.encode_text(missing), strict=True):
                self.cache.put(key, embedding)
                found[key] = embedding
        cached = [key not in missing for key in keys]
        self.metrics.cache_hits.inc(sum(cached))
        self.metrics.cache_misses.inc(len(cached) - sum(cached))
        return [found[key] for key in keys], cached  # type: ignore[misc]

    def infer(self, query: GraspQuery) -> Outcome:
        runtime = self.runtime
        if runtime is None:
            raise ApiError(503, "not_ready", self.reason)
        settings = self.settings
        times = [time.perf_counter()]
        image, width, height = decode_for_model(
            query.image_bytes,
            settings.max_image_pixels,
            settings.max_image_side,
            runtime.input_size,
        )
        depth_m, intrinsics = None, None
        if query.depth_bytes is not None:
            try:
                intrinsics = pose.CameraIntrinsics.from_fields(dict(query.intrinsics))
                depth_m = pose.decode_depth(
                    query.depth_bytes,
                    depth_scale=intrinsics.depth_scale if intrinsics else 0.001,
                    max_pixels=settings.max_image_pixels,
                    max_bytes=settings.max_body_bytes,
                )
                pose.check_aligned(depth_m, width, height)
            except pose.DepthError as error:
                raise ApiError(error.status_code, error.code, error.message) from None
        model_input, letterbox = runtime.preprocess(image, original_size=(width, height))
        times.append(time.perf_counter())
        try:
            embeddings, cached = self.text_embeddings(runtime, query.prompts)
            tokens, mask = runtime.pad_text(embeddings)
            times.append(time.perf_counter())
            outputs = runtime.run_grasp_network(model_input, tokens, mask)
        except ApiError:
            raise
        except Exception as error:  # onnxruntime failures: this request only
            logger.exception("inference failed")
            raise ApiError(500, "inference_failed", f"inference failed: {error}") from None
        times.append(time.perf_counter())
        gripper_filter = None
        if depth_m is not None and intrinsics is not None and query.max_opening_m is not None:
            gripper_filter = pose.metric_gripper_filter(depth_m, intrinsics, query.max_opening_m)
        results = [
            runtime.postprocess(
                outputs,
                row,
                letterbox,
                prompt=prompt,
                top_k=query.top_k,
                nms_iou=settings.nms_iou,
                max_opening_px=query.max_opening_px,
                min_jaw_px=query.min_jaw_px,
                gripper_filter=gripper_filter,
            )
            for row, prompt in enumerate(query.prompts)
        ]
        poses: list[list[pose.GraspPose] | None] = [
            pose.grasp_poses(result.grasps, depth_m, intrinsics)
            if depth_m is not None and intrinsics is not None
            else None
            for result in results
        ]
        times.append(time.perf_counter())
        stages = ("decode", "text", "model", "postprocess")
        timing = {name: (times[i + 1] - times[i]) * 1000.0 for i, name in enumerate(stages)}
        attention = outputs.get("attention")
        return Outcome(
            width=width,
            height=height,
            results=results,
            text_cached=cached,
            poses=poses,
            timing_ms=timing,
            attention=[
                attention[row] if attention is not None else None for row in range(len(results))
            ],
        )

    def describe(self) -> dict[str, Any]:
        """What /v1/model adds to the card: measured latency, threads, cache counters."""
        runtime = self.runtime
        return {
            "measured_latency_ms": self.latency_ms,
            "startup_s": self.startup_s,
            "runtime": {
                "intra_op_threads": runtime.intra_op_threads if runtime else None,
                "max_concurrent_inferences": self.settings.max_concurrent_inferences,
                "max_queued_requests": self.settings.max_queued_requests,
                "presence_threshold": runtime.presence_threshold if runtime else None,
            },
            "text_cache": self.cache.stats(),
        }
