"""One JSON error shape for every failure: ``{"error": {"code": "...", "message": "..."}}``.

`ApiError` carries a status, a machine-readable code and extra headers (Retry-After on 503).
`install_error_handlers(app)` maps FastAPI's validation errors, Starlette's HTTP exceptions
and anything unexpected onto that shape, so bad input never shows FastAPI's default body and
an unknown failure is a 500 in the same shape. `ERROR_RESPONSES` documents them in OpenAPI.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

logger = logging.getLogger("service.errors")


class ErrorDetail(BaseModel):
    code: str
    message: str


class ErrorBody(BaseModel):
    error: ErrorDetail


class ApiError(Exception):
    """An error answer: raised anywhere in a request, rendered by the handlers below."""

    def __init__(
        self, status_code: int, code: str, message: str, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.code = code
        self.message = message
        self.headers = headers or {}


HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    500: "internal_error",
    503: "not_ready",
    504: "timeout",
}


def error_response(
    status_code: int, code: str, message: str, headers: dict[str, str] | None = None
) -> JSONResponse:
    return JSONResponse(
        {"error": {"code": code, "message": message}}, status_code=status_code, headers=headers
    )


def http_error_response(error: StarletteHTTPException) -> JSONResponse:
    """Starlette's HTTPException (e.g. a malformed multipart body) in our shape."""
    code = HTTP_CODES.get(error.status_code, "http_error")
    message = str(error.detail) if error.detail else code
    return error_response(error.status_code, code, message, dict(error.headers or {}))


def _validation_message(error: RequestValidationError) -> str:
    parts = []
    for item in error.errors()[:5]:
        location = ".".join(str(part) for part in item.get("loc", ()) if part != "body")
        parts.append(f"{location or 'body'}: {item.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def api_error(request: Request, error: ApiError) -> JSONResponse:
        return error_response(error.status_code, error.code, error.message, error.headers)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
        return error_response(422, "validation_error", _validation_message(error))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
        return http_error_response(error)

    @app.exception_handler(Exception)
    async def unexpected_error(request: Request, error: Exception) -> JSONResponse:
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal_error", "internal error; see the service log")


def _described(description: str) -> dict[str, Any]:
    return {"model": ErrorBody, "description": description}


# Every 4xx/5xx the API can answer, for the OpenAPI schema.
COMMON_ERRORS: dict[int | str, dict[str, Any]] = {
    401: _described("missing or wrong API key (only when MASKGRASP_API_KEY is set)"),
    500: _described("internal_error / inference_failed: this request only, the next one works"),
}
GRASP_ERRORS: dict[int | str, dict[str, Any]] = {
    **COMMON_ERRORS,
    400: _described("invalid_image (undecodable image or base64) or invalid_json"),
    413: _described(
        "payload_too_large (request body over MASKGRASP_MAX_BODY_BYTES) or image_too_large "
        "(decoded pixels over MASKGRASP_MAX_IMAGE_PIXELS or a side over MASKGRASP_MAX_IMAGE_SIDE, "
        "refused from the header before decoding)"
    ),
    415: _described(
        "unsupported_media_type (body not multipart/form-data or application/json) or "
        "unsupported_image_format (not JPEG, PNG, WebP or BMP)"
    ),
    422: _described(
        "validation_error: missing/empty/over-long prompt, control characters, bad top_k, "
        "bad gripper limits, depth without intrinsics, ..."
    ),
    503: _described("not_ready (model not loaded) or overloaded (queue full; see Retry-After)"),
    504: _described("timeout: the request took longer than MASKGRASP_REQUEST_TIMEOUT_S"),
}
