"""The engine behind ``POST /grasp``: loading, admission, the prepare threads, the batching
queue and the inference threads.

It only calls maskgrasp.pipeline; every stage (decode, text, model, postprocess, poses) is
written there once. A request flows one way: router → engine (prepare, queue, batch) →
pipeline → engine → router.

- Loading runs in a thread at startup (the server answers /healthz meanwhile): verify and open
  the exported folder, encode the warm prompts, run a warmup; any failure leaves the engine
  "failed" with the reason, which /readyz reports, instead of crashing the process.
- Admission: at most `max_concurrent_inferences` model runs at once (that many inference
  threads) and `max_queued_requests` requests besides; beyond that the answer is 503
  `overloaded` with Retry-After at once, from service/admission.py's middleware before the body
  is read. The whole request is bounded by the request timeout (504); its admission ticket is
  given back only when the threads working on it have really finished.
- Prepare (a small thread pool): decode + letterbox (the training decoder), depth, text
  embeddings (LRU cache); the preparing thread puts the request in the batching queue itself.
- Inference threads take the next batch from the queue as soon as a run ends, with no event
  loop round trip in between (service/batching.py); the loop only submits requests and settles
  answers (one wake-up per batch). When another batch waits, a run's postprocess is handed to
  a prepare thread (maskgrasp.pipeline's `run_model` / `finish`, the two halves of `run`), so
  the model starts the next batch at once. A lone request (nothing else admitted or in the
  threads) is prepared, run and postprocessed by an inference thread: one thread hop.
- Dynamic batching: a batch is the oldest queued request and, while more admitted requests are
  on their way, whatever arrives within MASKGRASP_BATCH_WINDOW_MS, up to
  MASKGRASP_MAX_BATCH_SIZE requests; one pipeline run (one image-encoder run over the frames,
  one decoder run over every frame × prompt row) serves them all. A window of 0 (the default:
  batching does not pay on a CPU, service/settings.py) runs every request alone, its decoding
  overlapping the previous request's model run. When a batch fails, each of its requests is
  rerun alone, so one bad request gets its 500 and its batch-mates their answers.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from maskgrasp.pipeline import GraspPipeline
from maskgrasp.pipeline_types import (
    DECODE,
    MODEL,
    POSTPROCESS,
    TEXT,
    PromptResult,
    Query,
    RequestOptions,
)
from maskgrasp.sessions import SessionSettings
from service import depth, pose
from service.admission import Admission, Ticket
from service.batching import Answer, BatchQueue, Job, Outcome, Prepared
from service.errors import ApiError
from service.images import configure_pillow, decode_upload
from service.metrics import ServiceMetrics
from service.parsing import GraspQuery
from service.settings import Settings
from service.text_cache import TextEmbeddingCache

logger = logging.getLogger("service.engine")
PREPARE_THREADS = 2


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
        self.admission = Admission(
            settings.max_concurrent_inferences + settings.max_queued_requests
        )
        self.batches: BatchQueue[Job] = BatchQueue(
            settings.batch_window_ms / 1000.0,
            settings.max_batch_size,
            lambda: self.admission.admitted,
        )
        self._submitted = 0  # requests handed to the threads and not yet settled (event loop)
        self._inference_threads = [
            threading.Thread(target=self._infer_forever, name=f"inference-{index}", daemon=True)
            for index in range(settings.max_concurrent_inferences)
        ]
        for thread in self._inference_threads:
            thread.start()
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
        """Finish what was submitted (prepare, then every queued batch), then stop the threads."""
        self.prepare_pool.shutdown(wait=True, cancel_futures=False)
        self.batches.close()
        for thread in self._inference_threads:
            thread.join()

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
        loop = asyncio.get_running_loop()
        job = Job(query, started + self.settings.request_timeout_s, loop, loop.create_future())
        # Alone (nothing else admitted or in the threads): an inference thread prepares and
        # runs it, one thread hop; otherwise a prepare thread decodes it while the model runs.
        alone = self.admission.admitted <= 1 and self._submitted == 0
        try:
            if alone:
                job.staged = True
                self.batches.put(job)
            else:
                self.prepare_pool.submit(self._prepare_and_queue, job)
        except RuntimeError:  # shutting down
            raise ApiError(503, "not_ready", "the service is shutting down") from None
        # The admission is given back when the threads are done with the request (_settle),
        # even if it has timed out meanwhile.
        ticket.hold()
        job.ticket = ticket
        self._submitted += 1
        self.metrics.queued.inc()
        try:
            return await asyncio.wait_for(
                asyncio.shield(job.future), max(0.0, job.deadline - time.perf_counter())
            )
        except TimeoutError:
            self.metrics.rejected.labels("timeout").inc()
            raise ApiError(504, "timeout", "the inference took too long") from None
        finally:
            self.metrics.queued.dec()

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
                added = pose.depth_options(
                    query.depth_bytes,
                    dict(query.intrinsics),
                    (header.width, header.height),
                    query.max_opening_m,
                    max_pixels=settings.max_image_pixels,
                    max_bytes=settings.max_body_bytes,
                )
            except depth.DepthError as error:
                raise ApiError(error.status_code, error.code, error.message) from None
            options.gripper_filter, options.poses = added.gripper_filter, added.poses
        frame = pipeline.prepare(image, query.votes)
        self.metrics.model_inputs.inc(frame.votes)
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

    # --- the batching queue (threads; service/batching.py) -----------------------------------

    def _prepare_and_queue(self, job: Job) -> None:
        """A prepare-pool thread: prepare, then hand the job to the inference threads."""
        try:
            job.prepared = self.prepare(job.query)
            job.staged = True
            self.batches.put(job)
        except RuntimeError as error:  # the queue closed: shutting down
            job.staged = False
            self._answer([(job, ApiError(503, "not_ready", f"shutting down: {error}"))])
        except Exception as error:  # 4xx (ApiError), or anything else: the route's 500
            self._answer([(job, error)])

    def _infer_forever(self) -> None:
        """An inference thread: take a batch, run it, take the next (answers: `_finish`)."""
        while (batch := self.batches.take()) is not None:
            try:
                self._serve(batch)
            except BaseException as error:  # never lose a job, nor this thread
                logger.exception("inference thread failed")
                self._answer([(job, error) for job in batch])

    def _serve(self, batch: list[Job]) -> None:
        answers: list[tuple[Job, Answer]] = []
        live: list[Job] = []
        now = time.perf_counter()
        for job in batch:
            if job.deadline <= now:  # answered 504 already: do not spend the model on it
                answers.append((job, None))
                continue
            if job.prepared is None:  # a lone request: prepared here
                try:
                    job.prepared = self.prepare(job.query)
                except Exception as error:  # 4xx (ApiError), or the route's 500
                    answers.append((job, error))
                    continue
            live.append(job)
        if not live:
            self._answer(answers)
            return
        prepared = [job.prepared for job in live if job.prepared is not None]
        pipeline = self.pipeline
        if pipeline is None or not self.batches.waiting():
            # Nothing waits for the model: postprocess here, no second thread hop.
            answers += zip(live, self._infer_batch(prepared), strict=True)
            self._answer(answers)
            return
        try:
            outputs, timing = pipeline.run_model([job.query for job in prepared])
        except Exception:  # onnxruntime failures: _infer_batch finds the request that fails
            answers += zip(live, self._infer_batch(prepared), strict=True)
            self._answer(answers)
            return
        # The next batch waits: postprocess this one in a prepare thread meanwhile.
        try:
            self.prepare_pool.submit(self._finish, live, prepared, outputs, timing, answers)
        except RuntimeError:  # shutting down
            self._finish(live, prepared, outputs, timing, answers)

    def _finish(
        self,
        live: list[Job],
        prepared: list[Prepared],
        outputs: dict[str, np.ndarray],
        timing: dict[str, float],
        answers: list[tuple[Job, Answer]],
    ) -> None:
        assert self.pipeline is not None
        try:
            results = self.pipeline.finish([job.query for job in prepared], outputs, timing)
            answers += zip(live, self._outcomes(prepared, results, timing), strict=True)
        except Exception:  # rerun alone, as for a failed run: the others keep their answers
            logger.exception("postprocess failed")
            reruns = [answer for job in prepared for answer in self._infer_batch([job])]
            answers += zip(live, reruns, strict=True)
        self._answer(answers)

    def _answer(self, answers: list[tuple[Job, Answer]]) -> None:
        """From a thread: settle these jobs on their event loops (one wake-up per loop)."""
        by_loop: dict[asyncio.AbstractEventLoop, list[tuple[Job, Answer]]] = {}
        for job, answer in answers:
            by_loop.setdefault(job.loop, []).append((job, answer))
        for loop, settled in by_loop.items():
            try:
                loop.call_soon_threadsafe(self._settle, settled)
            except RuntimeError:  # that loop is closed: nobody waits for these answers
                self.batches.settled(sum(job.staged for job, _ in settled))

    def _settle(self, answers: list[tuple[Job, Answer]]) -> None:
        """On the event loop: give the answers, the admission tickets and the counts back."""
        self.batches.settled(sum(job.staged for job, _ in answers))
        now = time.perf_counter()
        for job, answer in answers:
            self._submitted -= 1
            if job.ticket is not None:
                job.ticket.release()
            future = job.future
            if future.done():
                continue
            if answer is None or job.deadline <= now:  # its 504 is sent; nobody reads this
                future.cancel()
            elif isinstance(answer, BaseException):
                future.set_exception(answer)
            else:
                future.set_result(answer)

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
        return list(self._outcomes(jobs, answers, timing))

    def _outcomes(
        self, jobs: list[Prepared], answers: list[list[PromptResult]], timing: dict[str, float]
    ) -> list[Outcome]:
        return [
            Outcome(
                width=job.query.frame.width,
                height=job.query.frame.height,
                letterbox=job.query.frame.letterbox,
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
                votes=job.query.frame.votes,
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
