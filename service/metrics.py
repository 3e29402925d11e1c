"""Prometheus metrics of one app instance (its own registry, so several apps can coexist).

Requests by route and status, request and per-stage latency histograms, text-cache hits and
misses, model inputs (the shift vote's copies count), in-flight requests, queued inferences,
rejections by reason and readiness. Served by service/routers/metrics.py at ``GET /metrics``.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from maskgrasp.pipeline_types import STAGES

LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10)


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "maskgrasp_requests",
            "HTTP requests by route template, method and status",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.request_latency = Histogram(
            "maskgrasp_request_duration_seconds",
            "Time from the first byte of a request to its answer",
            ["route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.stage_latency = Histogram(
            "maskgrasp_stage_duration_seconds",
            "Time spent per stage of POST /grasp (decode, text, model, postprocess, total)",
            ["stage"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        # The stages' children, looked up once (labels() takes a lock and builds a key).
        self.stages = {stage: self.stage_latency.labels(stage) for stage in (*STAGES, "total")}
        self.cache_hits = Counter(
            "maskgrasp_text_cache_hits",
            "Prompts whose embedding came from the cache",
            registry=self.registry,
        )
        self.cache_misses = Counter(
            "maskgrasp_text_cache_misses",
            "Prompts that ran the text encoder",
            registry=self.registry,
        )
        self.model_inputs = Counter(
            "maskgrasp_model_inputs",
            "Image-encoder inputs prepared for requests: one per picture, K for votes = K",
            registry=self.registry,
        )
        self.in_flight = Gauge(
            "maskgrasp_in_flight_requests", "Requests being handled now", registry=self.registry
        )
        self.queued = Gauge(
            "maskgrasp_queued_inferences",
            "Requests waiting for an inference slot",
            registry=self.registry,
        )
        self.rejected = Counter(
            "maskgrasp_rejected_requests",
            "Requests refused by overload protection, by reason",
            ["reason"],
            registry=self.registry,
        )
        self.ready = Gauge(
            "maskgrasp_ready", "1 when the model is loaded and warmed up", registry=self.registry
        )
