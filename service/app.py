"""The app factory: ``create_app(settings)`` → a FastAPI app serving one exported model.

The lifespan starts loading the model in a thread (the server answers /healthz at once and
/readyz with 503 until the model is verified, loaded and warmed up) and, at shutdown, waits for
the inferences in flight. Routers: grasp, visualize, health, model, metrics and the demo page. Middleware, outermost
first: CORS (when configured), ServiceMiddleware (request id, metrics, API key, body limit, the
JSON 500 for anything unexpected) and AdmissionMiddleware (503 before the body is read); outside
them all, ReplicaHeaderMiddleware (X-Maskgrasp-Replica on every answer).
``create_app_from_env`` is uvicorn's factory for
``python -m service`` (several workers need an import string).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from service.admission import AdmissionMiddleware
from service.engine import Engine
from service.errors import install_error_handlers
from service.metrics import ServiceMetrics
from service.middleware import ReplicaHeaderMiddleware, ServiceMiddleware
from service.request_schema import grasp_request_body
from service.routers import grasp, health, metrics, model, page, visualize
from service.settings import Settings

API_VERSION = "1.0.0"
DESCRIPTION = """\
Language-driven grasp detection (MaskGrasp, mask-guided attention) served with onnxruntime.
Grasp convention: maskgrasp/geometry.py's module docstring. Every error answers
`{"error": {"code": "...", "message": "..."}}`. Limits, thresholds and auth are configured with
MASKGRASP_* environment variables (service/settings.py).
"""
logger = logging.getLogger("service")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    service_metrics = ServiceMetrics()
    engine = Engine(settings, service_metrics)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine.start_loading()
        try:
            yield
        finally:
            engine.shutdown()

    app = FastAPI(
        title="maskgrasp",
        version=API_VERSION,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.engine = engine
    app.state.settings = settings
    install_error_handlers(app)
    for router in (
        grasp.router,
        visualize.router,
        health.router,
        model.router,
        metrics.router,
        page.router,
    ):
        app.include_router(router)
    # add_middleware puts each new one outside the previous ones.
    app.add_middleware(AdmissionMiddleware, engine=engine, direct={"/grasp": grasp.serve_grasp})
    app.add_middleware(ServiceMiddleware, settings=settings, metrics=service_metrics)
    if settings.cors_origins:
        # Outermost, so preflights and error answers carry the CORS headers too.
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "Content-Type"],
            expose_headers=["X-Request-ID", "Retry-After", "X-Maskgrasp-Replica"],
        )
    app.add_middleware(ReplicaHeaderMiddleware, replica_id=settings.resolved_replica_id())
    _document_request_bodies(app, settings)
    return app


def _document_request_bodies(app: FastAPI, settings: Settings) -> None:
    """The hand-written request bodies (both encodings, this server's limits) in the schema."""
    original = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = original()
            for path, one_prompt in (("/grasp", False), ("/grasp/visualize", True)):
                operation = schema["paths"][path]["post"]
                operation["requestBody"] = grasp_request_body(settings, one_prompt)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app_from_env() -> FastAPI:
    return create_app(Settings())
