"""``GET /healthz`` (the process answers) and ``GET /readyz`` (model loaded and warmed up).

/readyz answers 503 with the reason (loading, or why the model folder was refused) until the
engine is ready; /healthz stays 200 throughout, so an orchestrator can tell "alive but broken"
from "dead".
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from service.errors import COMMON_ERRORS, ErrorBody

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str


class Readiness(BaseModel):
    status: str
    model: str
    version: str


@router.get("/healthz", response_model=Health, responses={401: COMMON_ERRORS[401]})
async def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Readiness,
    responses={
        401: COMMON_ERRORS[401],
        503: {"model": ErrorBody, "description": "not_ready: loading, or the model was refused"},
    },
)
async def readyz(request: Request) -> JSONResponse:
    engine = request.app.state.engine
    if not engine.ready:
        return JSONResponse(
            {"error": {"code": "not_ready", "message": engine.reason}},
            status_code=503,
            headers={"Retry-After": "1"},
        )
    card = engine.pipeline.card
    return JSONResponse({"status": "ready", "model": card.name, "version": card.version})
