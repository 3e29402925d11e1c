"""The engine behind ``POST /grasp``: loading, admission, the dynamic-batching queue, the executor.

It only calls maskgrasp.pipeline; every stage (decode, text, model, postprocess, poses) is
written there once. A request flows one way: router → engine (prepare, queue, batch) →
pipeline → engine → router.

- Loading runs in a thread at startup (the server answers /healthz meanwhile): verify and open
  the exported folder, encode the warm prompts, run a warmup; any failure leaves the engine
  "failed" with the reason, which /readyz reports, instead of crashing the process.
- Admission: at most `max_concurrent_inferences` model runs at once and `max_queued_requests`
  requests besides; beyond that the answer is 503 `overloaded` with Retry-After at once, from
  service/admission.py's middleware before the body is read. The whole request is bounded by
  the request timeout (504); its admission ticket is given back only when the threads working
  on it have really finished.
- Prepare (a small thread pool): decode + letterbox (the training decoder), depth, text
  embeddings (LRU cache). Then the request joins the batching queue.
- Dynamic batching (the event loop's batcher task): the first queued request opens a batch;
  while more admitted requests are on their way it waits up to MASKGRASP_BATCH_WINDOW_MS for
  them, up to MASKGRASP_MAX_BATCH_SIZE requests, then one pipeline run (one image-encoder run
  over the frames, one decoder run over every frame × prompt row) serves them all. A lone
  request (nothing else admitted) never waits and is prepared and run in one thread hop; a
  window of 0 (the default: batching does not pay on this 2-core CPU, service/settings.py)
  runs every request alone, its decoding overlapping the previous request's model run. When a batch fails, each of its
  requests is rerun alone, so one bad request gets its 500 and its batch-mates their answers.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maskgrasp.pipeline import (
    DECODE,
    MODEL,
    POSTPROCESS,
    TEXT,
    GraspPipeline,
    PromptResult,
    Query,
    RequestOptions,
)
from maskgrasp.sessions import SessionSettings
from service import pose
from service.admission import Admission, Ticket
from service.errors import ApiError
from service.images import configure_pillow, decode_upload
from service.metrics import ServiceMetrics
from service.parsing import GraspQuery
from service.settings import Settings
from service.text_cache import TextEmbeddingCache

logger = logging.getLogger("service.engine")
PREPARE_THREADS = 2


@dataclass
class Outcome:
    width: int
    height: int
    results: list[PromptResult]
    text_cached: list[bool]
    poses: list[list[pose.GraspPose] | None]
    timing_ms: dict[str, float]
    attention: list[np.ndarray | None] = field(default_factory=list)  # [Hf,Wf] per prompt
    batch_size: int = 1


@dataclass
class Prepared:
    """A request decoded, letterboxed and with its text embeddings: ready for the model."""

    query: Query
    text_cached: list[bool]
    timing_ms: dict[str, float]


@dataclass
class Job:
    """A prepared request waiting for (or in) a batch."""

    prepared: Prepared
    deadline: float
    future: asyncio.Future[Outcome]


class Engine:
    def __init__(self, settings: Settings, metrics: ServiceMetrics) -> None:
        self.settings = settings
        self.metrics = metrics
        self.state = "loading"
        self.reason = "the model is loading"
        self.pipeline: GraspPipeline | None = None
        self.latency_ms: dict[str, float] = {}
        self.startup_s: float | None = None
        self.cache = TextEmbeddingCache(settings.text_cache_size)
        self.prepare_pool = ThreadPoolExecutor(PREPARE_THREADS, thread_name_prefix="prepare")
        self.executor = ThreadPoolExecutor(
            max_workers=settings.max_concurrent_inferences, thread_name_prefix="inference"
        )
        self.admission = Admission(
            settings.max_concurrent_inferences + settings.max_queued_requests
        )
        self._queue: asyncio.Queue[Job] | None = None
        self._batcher: asyncio.Task[None] | None = None
        self._slots: asyncio.Semaphore | None = None
        self._in_batches = 0  # requests taken from the queue whose batch has not finished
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
        settings = self.settings
        try:
            providers = tuple(settings.providers.split(",")) if settings.providers else None
            pipeline = GraspPipeline(
                settings.model_dir,
                SessionSettings(settings.resolved_intra_op_threads(), providers=providers),
                check_hashes=settings.check_model_hashes,
                presence_threshold=settings.presence_threshold,
            )
            pipeline.text_embeddings(
                [prompt for prompt in settings.warm_prompts if self.cache.key(prompt)], self.cache
            )
            self.latency_ms = pipeline.warmup(settings.warmup_runs)
        except Exception as error:  # any failure must leave a reason, never a crash
            self.state, self.reason = "failed", f"model not loaded: {error}"
            logger.error("model folder %s refused: %s", settings.model_dir, error)
            return
        self.pipeline = pipeline
        self.startup_s = time.perf_counter() - started
        self.state, self.reason = "ready", "ready"
        self.metrics.ready.set(1)
        logger.info(
            "model %s %s ready in %.2f s (grasp network %.1f ms, %d threads, %s)",
            pipeline.card.name,
            pipeline.card.version,
            self.startup_s,
            self.latency_ms.get("grasp_network_ms", float("nan")),
            pipeline.intra_op_threads,
            pipeline.provider,
        )

    def wait_loaded(self, timeout_s: float | None = None) -> None:
        if self._loader is not None:
            self._loader.join(timeout_s)

    def shutdown(self) -> None:
        if self._batcher is not None:
            self._batcher.cancel()
        self.prepare_pool.shutdown(wait=True, cancel_futures=False)
        self.executor.shutdown(wait=True, cancel_futures=False)

    # --- admission ---------------------------------------------------------------------------

    def overloaded(self) -> ApiError:
        self.metrics.rejected.labels("overloaded").inc()
        retry = {"Retry-After": str(self.settings.retry_after_s)}
        return ApiError(503, "overloaded", "too many requests in flight; retry later", retry)

    async def run(self, query: GraspQuery, started: float, ticket: Ticket | None) -> Outcome:
        """Prepare, queue, batch, answer; 503/504 as documented.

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
        loop = asyncio.get_running_loop()
        slots = self._ensure_batcher()
        if self.admission.admitted <= 1 and not self._in_batches and not slots.locked():
            # Alone: nothing to batch with, so prepare and run in one thread hop.
            await slots.acquire()
            return await self._run_alone(query, deadline, ticket, slots)
        try:
            prepared = loop.run_in_executor(self.prepare_pool, self.prepare, query)
        except RuntimeError:  # the pool is shutting down
            raise ApiError(503, "not_ready", "the service is shutting down") from None
        # The admission is given back when the preparing thread and the batch are done, even if
        # this request has timed out meanwhile.
        ticket.hold()
        prepared.add_done_callback(lambda _: ticket.release())
        self.metrics.queued.inc()
        try:
            ready = await asyncio.wait_for(
                asyncio.shield(prepared), max(0.0, deadline - time.perf_counter())
            )
            job = Job(ready, deadline, loop.create_future())
            ticket.hold()
            job.future.add_done_callback(lambda _: ticket.release())
            self._enqueue(job)
            return await asyncio.wait_for(
                asyncio.shield(job.future), max(0.0, deadline - time.perf_counter())
            )
        except TimeoutError:
            self.metrics.rejected.labels("timeout").inc()
            raise ApiError(504, "timeout", "the inference took too long") from None
        finally:
            self.metrics.queued.dec()

    async def _run_alone(
        self, query: GraspQuery, deadline: float, ticket: Ticket, slots: asyncio.Semaphore
    ) -> Outcome:
        loop = asyncio.get_running_loop()
        self._in_batches += 1
        try:
            future = loop.run_in_executor(self.executor, self._prepare_and_infer, query)
        except RuntimeError:  # the pool is shutting down
            self._in_batches -= 1
            slots.release()
            raise ApiError(503, "not_ready", "the service is shutting down") from None
        ticket.hold()

        def thread_done(_: object) -> None:
            self._in_batches -= 1
            slots.release()
            ticket.release()

        future.add_done_callback(thread_done)
        self.metrics.queued.inc()
        try:
            return await asyncio.wait_for(
                asyncio.shield(future), max(0.0, deadline - time.perf_counter())
            )
        except TimeoutError:
            self.metrics.rejected.labels("timeout").inc()
            raise ApiError(504, "timeout", "the inference took too long") from None
        finally:
            self.metrics.queued.dec()

    def _prepare_and_infer(self, query: GraspQuery) -> Outcome:
        (answer,) = self._infer_batch([self.prepare(query)])
        if isinstance(answer, ApiError):
            raise answer
        return answer

    # --- prepare (a pool thread) -------------------------------------------------------------

    def prepare(self, query: GraspQuery) -> Prepared:
        """Decode, depth, letterbox and text embeddings of one request; 4xx as ApiError."""
        pipeline = self.pipeline
        if pipeline is None:
            raise ApiError(503, "not_ready", self.reason)
        settings = self.settings
        started = time.perf_counter()
        image, header = decode_upload(
            query.image_bytes, settings.max_image_pixels, settings.max_image_side
        )
        options = RequestOptions(
            top_k=query.top_k,
            nms_iou=settings.nms_iou,
            max_opening_px=query.max_opening_px,
            min_jaw_px=query.min_jaw_px,
        )
        if query.depth_bytes is not None:
            try:
                intrinsics = pose.CameraIntrinsics.from_fields(dict(query.intrinsics))
                depth_m = pose.decode_depth(
                    query.depth_bytes,
                    depth_scale=intrinsics.depth_scale if intrinsics else 0.001,
                    max_pixels=settings.max_image_pixels,
                    max_bytes=settings.max_body_bytes,
                )
                pose.check_aligned(depth_m, header.width, header.height)
            except pose.DepthError as error:
                raise ApiError(error.status_code, error.code, error.message) from None
            if intrinsics is not None:
                camera = intrinsics
                if query.max_opening_m is not None:
                    options.gripper_filter = pose.metric_gripper_filter(
                        depth_m, camera, query.max_opening_m
                    )
                options.poses = lambda grasps: pose.grasp_poses(grasps, depth_m, camera)
        frame = pipeline.prepare(image)
        decoded = time.perf_counter()
        try:
            embeddings, cached = pipeline.text_embeddings(query.prompts, self.cache)
        except Exception as error:  # onnxruntime failures: this request only
            logger.exception("text encoding failed")
            raise ApiError(500, "inference_failed", f"inference failed: {error}") from None
        self.metrics.cache_hits.inc(sum(cached))
        self.metrics.cache_misses.inc(len(cached) - sum(cached))
        timing = {
            DECODE: (decoded - started) * 1000.0,
            TEXT: (time.perf_counter() - decoded) * 1000.0,
        }
        return Prepared(Query(frame, list(query.prompts), options, embeddings), cached, timing)

    # --- the batching queue (event loop) -----------------------------------------------------

    def _ensure_batcher(self) -> asyncio.Semaphore:
        """The queue, model-run slots and batcher task of the running event loop."""
        if self._queue is None or self._batcher is None or self._batcher.done():
            self._queue = asyncio.Queue()
            self._slots = asyncio.Semaphore(self.settings.max_concurrent_inferences)
            self._in_batches = 0
            self._batcher = asyncio.get_running_loop().create_task(self._batch_forever())
        assert self._slots is not None
        return self._slots

    def _enqueue(self, job: Job) -> None:
        self._ensure_batcher()
        assert self._queue is not None
        self._queue.put_nowait(job)

    def _more_coming(self, queue: asyncio.Queue[Job], batch: list[Job]) -> bool:
        """Admitted requests neither queued nor in a batch yet (being read or prepared)."""
        return self.admission.admitted - self._in_batches - queue.qsize() - len(batch) > 0

    async def _batch_forever(self) -> None:
        assert self._queue is not None and self._slots is not None
        queue, slots = self._queue, self._slots
        loop = asyncio.get_running_loop()
        window_s = self.settings.batch_window_ms / 1000.0
        limit = self.settings.max_batch_size if window_s > 0 else 1
        while True:
            await slots.acquire()
            batch = [await queue.get()]
            closes = loop.time() + window_s
            while len(batch) < limit:
                if not queue.empty():
                    batch.append(queue.get_nowait())
                    continue
                remaining = closes - loop.time()
                if remaining <= 0 or not self._more_coming(queue, batch):
                    break
                try:
                    batch.append(await asyncio.wait_for(queue.get(), remaining))
                except TimeoutError:
                    break
            now = time.perf_counter()
            for job in batch:
                if job.deadline <= now:  # answered 504 already: do not spend the model on it
                    job.future.cancel()
            live = [job for job in batch if not job.future.done()]
            if not live:
                slots.release()
                continue
            self._in_batches += len(live)
            try:
                future = loop.run_in_executor(
                    self.executor, self._infer_batch, [job.prepared for job in live]
                )
            except RuntimeError:  # the pool is shutting down
                self._in_batches -= len(live)
                slots.release()
                for job in live:
                    job.future.set_exception(ApiError(503, "not_ready", "shutting down"))
                continue
            future.add_done_callback(functools.partial(self._deliver, live))

    def _deliver(self, jobs: list[Job], done: asyncio.Future[list[Outcome | ApiError]]) -> None:
        assert self._slots is not None
        self._in_batches -= len(jobs)
        self._slots.release()
        error = done.exception()
        answers: list[Outcome | ApiError] = (
            [ApiError(500, "inference_failed", f"inference failed: {error}")] * len(jobs)
            if error is not None
            else done.result()
        )
        now = time.perf_counter()
        for job, answer in zip(jobs, answers, strict=True):
            if job.future.done():
                continue
            if job.deadline <= now:  # its 504 is sent; nobody reads this answer
                job.future.cancel()
                continue
            if isinstance(answer, ApiError):
                job.future.set_exception(answer)
            else:
                job.future.set_result(answer)

    # --- the model run (an inference thread) -------------------------------------------------

    def _infer_batch(self, jobs: list[Prepared]) -> list[Outcome | ApiError]:
        pipeline = self.pipeline
        assert pipeline is not None
        try:
            answers, timing = pipeline.run([job.query for job in jobs])
        except Exception as error:  # onnxruntime failures
            if len(jobs) > 1:  # find the request that fails: the others keep their answers
                return [answer for job in jobs for answer in self._infer_batch([job])]
            logger.exception("inference failed")
            return [ApiError(500, "inference_failed", f"inference failed: {error}")]
        return [
            Outcome(
                width=job.query.frame.width,
                height=job.query.frame.height,
                results=results,
                text_cached=job.text_cached,
                poses=[result.poses for result in results],
                timing_ms={
                    DECODE: job.timing_ms[DECODE],
                    TEXT: job.timing_ms[TEXT],
                    MODEL: timing[MODEL],
                    POSTPROCESS: timing[POSTPROCESS],
                },
                attention=[result.attention for result in results],
                batch_size=len(jobs),
            )
            for job, results in zip(jobs, answers, strict=True)
        ]

    def describe(self) -> dict[str, Any]:
        """What /v1/model adds to the card: measured latency, threads, provider, batching."""
        pipeline = self.pipeline
        settings = self.settings
        return {
            "measured_latency_ms": self.latency_ms,
            "startup_s": self.startup_s,
            "runtime": {
                "intra_op_threads": pipeline.intra_op_threads if pipeline else None,
                "execution_provider": pipeline.provider if pipeline else None,
                "max_concurrent_inferences": settings.max_concurrent_inferences,
                "max_queued_requests": settings.max_queued_requests,
                "batch_window_ms": settings.batch_window_ms,
                "max_batch_size": settings.max_batch_size,
                "presence_threshold": pipeline.presence_threshold if pipeline else None,
            },
            "text_cache": self.cache.stats(),
        }
