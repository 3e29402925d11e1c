"""``POST /grasp``: ranked grasps for one image and one or several prompts.

The body is multipart/form-data or application/json (service/parsing.py); the answer has the
single shape for one `prompt` and carries `results` for `prompts` or repeated `prompt` fields.
Grasp coordinates follow maskgrasp/geometry.py's docstring (pixels of the original image).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException
from starlette.responses import Response
from starlette.types import Receive, Scope, Send

from maskgrasp.pipeline_types import PromptResult
from service import pose
from service.admission import ticket_of
from service.engine import Engine, Outcome
from service.errors import GRASP_ERRORS, ApiError, error_response, http_error_response
from service.parsing import parse_grasp_request
from service.schemas import GraspResponse, MultiGraspResponse

router = APIRouter(tags=["grasp"])

DESCRIPTION = """\
Detect grasps for the object a prompt names. Send the image as a multipart `image` file or as
base64 in a JSON body. One `prompt` gives one answer; `prompts` (JSON array, or repeated
multipart `prompt` fields) encode the image once and give `results`, one entry per prompt.

Grasps are in pixels of the original image, whatever its size (the model input is an
aspect-preserving letterbox); the convention is maskgrasp/geometry.py's: `center` (x column,
y row, origin top-left, y down), `width` = opening along the closing axis, `height` = jaw size,
`angle_rad` = direction of the closing axis from +x, counter-clockwise as displayed, in
[-pi/2, pi/2). `score` and `presence` are calibrated probabilities (card.json calibration).

Not in this scene: when `presence` is below `presence_threshold` (card calibration, or
MASKGRASP_PRESENCE_THRESHOLD), `found` is false and `grasps` is empty.

Order of decoding: proposals outside the image are discarded; grasps the gripper cannot execute
(`max_opening_px`, `min_jaw_px`, and `max_opening_m` with depth + intrinsics) are dropped and
counted in `dropped_by_gripper_limits`; rotated NMS (IoU > MASKGRASP_NMS_IOU) then keeps the
`top_k` best (default 5, at most MASKGRASP_MAX_TOP_K). With `depth` (aligned 16-bit PNG or
.npy) and `fx`, `fy`, `cx`, `cy` each grasp also carries a 3D `pose` (service/pose.py).

Overload: beyond MASKGRASP_MAX_CONCURRENT_INFERENCES running and MASKGRASP_MAX_QUEUED_REQUESTS
waiting, the answer is 503 `overloaded` with Retry-After, at once.
"""


def grasp_json(grasp: np.ndarray, score: float, rank: int, corners: np.ndarray) -> dict[str, Any]:
    x, y, width, height, angle = (float(value) for value in grasp)
    return {
        "rank": rank,
        "score": float(score),
        "center": {"x": x, "y": y},
        "width": width,
        "height": height,
        "angle_deg": math.degrees(angle),
        "angle_rad": angle,
        "corners": corners.tolist(),
    }


def answer_json(
    result: PromptResult, text_cached: bool, poses: list[pose.GraspPose] | None
) -> dict[str, Any]:
    grasps = []
    for index, (grasp, score) in enumerate(zip(result.grasps, result.scores, strict=True)):
        item = grasp_json(grasp, float(score), index + 1, result.corners[index])
        if poses is not None:
            item.update(poses[index])
        grasps.append(item)
    return {
        "prompt": result.prompt,
        "found": result.found,
        "presence": result.presence,
        "grasps": grasps,
        "text_cached": text_cached,
        "dropped_by_gripper_limits": result.dropped_by_gripper_limits,
        "candidates": result.candidates,
    }


def response_json(
    engine: Engine, outcome: Outcome, multi: bool, request: Request, total_ms: float
) -> dict[str, Any]:
    pipeline = engine.pipeline
    answers = [
        answer_json(result, cached, poses)
        for result, cached, poses in zip(
            outcome.results, outcome.text_cached, outcome.poses, strict=True
        )
    ]
    body: dict[str, Any] = {
        "request_id": request.scope.get("state", {}).get("request_id", ""),
        "model": {
            "name": pipeline.card.name if pipeline else "",
            "version": pipeline.card.version if pipeline else "",
            "interim": pipeline.card.interim if pipeline else False,
        },
        "image": {"width": outcome.width, "height": outcome.height},
        "presence_threshold": pipeline.presence_threshold if pipeline else 0.5,
        "votes": outcome.votes,
    }
    if multi:
        body["results"] = answers
    else:
        body.update(answers[0])
    body["timing_ms"] = {**outcome.timing_ms, "total": total_ms}
    return body


@router.post(
    "/grasp",
    summary="Ranked grasps for the object a prompt names",
    description=DESCRIPTION,
    response_model=None,
    responses={
        200: {"model": GraspResponse | MultiGraspResponse, "description": "ranked grasps"},
        **GRASP_ERRORS,
    },
)
async def detect_grasps(request: Request) -> JSONResponse:
    engine: Engine = request.app.state.engine
    started = request.scope.get("state", {}).get("started", time.perf_counter())
    query = await parse_grasp_request(request, engine.settings)
    outcome = await engine.run(query, started, ticket_of(request.scope))
    total_ms = (time.perf_counter() - started) * 1000.0
    stages = engine.metrics.stages
    for stage, value in outcome.timing_ms.items():
        stages[stage].observe(value / 1000.0)
    stages["total"].observe(total_ms / 1000.0)
    return JSONResponse(response_json(engine, outcome, query.multi, request, total_ms))


async def serve_grasp(scope: Scope, receive: Receive, send: Send) -> None:
    """``POST /grasp`` as a pure-ASGI handler, given each admitted request straight from
    service/admission.py's middleware (service/app.py). The route above stays FastAPI's (the
    OpenAPI schema; other methods get its 405), but its requests skip Starlette's exception
    middleware, the router and FastAPI's request handling, ~20% of the event loop's Python per
    request (py-spy, concurrency 1). The endpoint reads only the Request and parses the body
    itself, so nothing it relies on is skipped; errors get the app handlers' answers
    (service/errors.py), and anything unexpected the JSON 500 of ServiceMiddleware."""
    request = Request(scope, receive, send)
    response: Response
    try:
        response = await detect_grasps(request)
    except ApiError as error:
        response = error_response(error.status_code, error.code, error.message, error.headers)
    except HTTPException as error:  # Starlette's, e.g. a malformed multipart body
        response = http_error_response(error)
    await response(scope, receive, send)
