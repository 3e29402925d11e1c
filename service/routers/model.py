"""``GET /v1/model``: the model card of the served folder plus what the service measured.

The card is card.json as exported (docs/interfaces.md); `service` adds the warmup latency,
startup time, thread settings, the active execution provider
(`service.runtime.execution_provider`, from MASKGRASP_PROVIDERS with CPU fallback), the
batching settings and text-cache counters.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict

from service.errors import COMMON_ERRORS, ApiError, ErrorBody

router = APIRouter(tags=["model"])


class ModelInfo(BaseModel):
    model_config = ConfigDict(extra="allow")

    card: dict[str, Any]
    service: dict[str, Any]


@router.get(
    "/v1/model",
    response_model=ModelInfo,
    responses={**COMMON_ERRORS, 503: {"model": ErrorBody, "description": "not_ready"}},
)
async def model_info(request: Request) -> dict[str, Any]:
    engine = request.app.state.engine
    if not engine.ready:
        raise ApiError(503, "not_ready", engine.reason, {"Retry-After": "1"})
    return {"card": engine.pipeline.card.document, "service": engine.describe()}
