"""Pure-ASGI middleware run before routing: request id, metrics, API key, body-size limit, 500s.

- Every response carries ``X-Request-ID``; the grasp answer repeats it as `request_id`. A
  request that brings a well-formed X-Request-ID (a proxy's, e.g. Ray Serve's) keeps it, so one
  id follows the request through every hop.
- Requests are counted by route template (never the raw path, which a fuzzer could make
  unbounded), method and status; latency is observed; in-flight requests are a gauge.
- With MASKGRASP_API_KEY set, a request needs ``Authorization: Bearer KEY`` or ``X-API-Key``
  (compared with hmac.compare_digest); health endpoints stay open unless auth_health is set,
  and the demo page (``GET /``, ``GET /static/...``) is always open: a browser cannot send a
  key for the page itself, and the page sends the key from its own field with each /grasp.
- Anything a handler raises unexpectedly is answered here with the JSON 500
  (`internal_error`) and not raised further: Starlette's own handler would answer and then
  re-raise, and uvicorn closes the keep-alive connection of a request that raised.
- The body limit is enforced while the body streams in: a Content-Length over the limit is
  refused before reading, and a chunked body is cut off as soon as it passes the limit.
- `ReplicaHeaderMiddleware` (outermost) puts ``X-Maskgrasp-Replica`` on every answer, errors
  and CORS preflights included: which process answered (a uvicorn worker, a Ray Serve replica,
  a pod), so a client or a load test can see how requests spread.
"""

from __future__ import annotations

import hmac
import logging
import re
import time
import uuid
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import ApiError, error_response
from service.metrics import ServiceMetrics
from service.settings import Settings

HEALTH_PATHS = {"/healthz", "/readyz"}
REQUEST_ID = re.compile(r"[A-Za-z0-9._:-]{1,128}")
PAGE_PATHS = {"/"}
PAGE_PREFIX = "/static/"

logger = logging.getLogger("service.middleware")


class BodyTooLargeError(ApiError):
    def __init__(self, limit: int) -> None:
        super().__init__(413, "payload_too_large", f"the request body is over {limit} bytes")


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == name:
            return str(value.decode("latin-1"))
    return None


class ServiceMiddleware:
    def __init__(self, app: ASGIApp, settings: Settings, metrics: ServiceMetrics) -> None:
        self.app = app
        self.settings = settings
        self.metrics = metrics
        key = settings.api_key.get_secret_value() if settings.api_key else ""
        self.api_key = key.encode() if key else None

    def _authorised(self, scope: Scope) -> bool:
        if self.api_key is None:
            return True
        path = scope["path"]
        if path in HEALTH_PATHS and not self.settings.auth_health:
            return True
        if scope.get("method") in ("GET", "HEAD") and (
            path in PAGE_PATHS or path.startswith(PAGE_PREFIX)
        ):
            return True
        if scope.get("method") == "OPTIONS":  # CORS preflights carry no credentials
            return True
        given = _header(scope, b"x-api-key")
        authorization = _header(scope, b"authorization")
        if given is None and authorization and authorization.lower().startswith("bearer "):
            given = authorization[7:].strip()
        return given is not None and hmac.compare_digest(given.encode(), self.api_key)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        given_id = _header(scope, b"x-request-id")
        request_id = given_id if given_id and REQUEST_ID.fullmatch(given_id) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        scope["state"]["started"] = started
        status_holder = {"status": 500, "started": False}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
                status_holder["started"] = True
                headers = list(message.get("headers", []))
                headers.append((b"x-request-id", request_id.encode()))
                message = {**message, "headers": headers}
            await send(message)

        self.metrics.in_flight.inc()
        try:
            await self._dispatch(scope, receive, send_with_id)
        except Exception:
            logger.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if status_holder["started"]:
                raise  # half an answer is out: only closing the connection can tell the client
            response = error_response(500, "internal_error", "internal error; see the service log")
            await response(scope, receive, send_with_id)
        finally:
            self.metrics.in_flight.dec()
            route = scope.get("route")
            template = (
                getattr(route, "path", None)
                or scope.get("state", {}).get("route_template")
                or "unmatched"
            )
            self.metrics.requests.labels(
                template, scope.get("method", ""), str(status_holder["status"])
            ).inc()
            self.metrics.request_latency.labels(template).observe(time.perf_counter() - started)

    async def _dispatch(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not self._authorised(scope):
            response = error_response(
                401, "unauthorized", "a valid API key is required", {"WWW-Authenticate": "Bearer"}
            )
            await response(scope, receive, send)
            return
        limit = self.settings.max_body_bytes
        declared = _header(scope, b"content-length")
        if declared is not None:
            try:
                too_large = int(declared) > limit
            except ValueError:
                too_large = False  # the server itself rejects a malformed length
            if too_large:
                response = error_response(
                    413, "payload_too_large", f"the request body is over {limit} bytes"
                )
                await response(scope, receive, send)
                return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message: dict[str, Any] = dict(await receive())
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLargeError(limit)
            return message

        await self.app(scope, limited_receive, send)


REPLICA_HEADER = b"x-maskgrasp-replica"


class ReplicaHeaderMiddleware:
    """Adds ``X-Maskgrasp-Replica: <replica id>`` (Settings.resolved_replica_id) to every answer."""

    def __init__(self, app: ASGIApp, replica_id: str) -> None:
        self.app = app
        self.header = (REPLICA_HEADER, replica_id.encode("latin-1"))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_replica(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = [*message.get("headers", []), self.header]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_replica)
