"""Admission control for the inference routes, decided before a byte of the body is read.

`Admission` counts the requests admitted to ``POST /grasp`` and ``POST /grasp/visualize``
(running an inference plus waiting for one); its capacity is MASKGRASP_MAX_CONCURRENT_INFERENCES
+ MASKGRASP_MAX_QUEUED_REQUESTS. `AdmissionMiddleware` (pure ASGI) takes a `Ticket` as the very
first thing such a request meets and answers 503 `overloaded` with Retry-After at once when none
is left, or 503 `not_ready` while the model loads: a shed request costs the event loop a few
header lookups, never a body read or a JSON parse. The ticket is held through the request and,
when an inference thread was started, until that thread has finished too (a timed-out request
answers 504 but its thread still occupies the CPU). Everything here runs on the event loop
thread, so the counters need no lock.

Used by service/app.py (``app.add_middleware(AdmissionMiddleware, engine=engine,
direct={"/grasp": serve_grasp})``); the routes find their ticket with ``ticket_of(request.scope)``.
`direct` maps a path to a pure-ASGI handler that an admitted POST there is given straight to
(service/routers/grasp.py's `serve_grasp`), past the router: FastAPI still declares the route.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import error_response

INFERENCE_PATHS = frozenset({"/grasp", "/grasp/visualize"})
TICKET_KEY = "admission_ticket"


class Ticket:
    """One admitted request; its place is given back when every holder has released it."""

    def __init__(self, on_free: Callable[[], None]) -> None:
        self._holders = 1
        self._on_free = on_free

    def hold(self) -> None:
        self._holders += 1

    def release(self) -> None:
        self._holders -= 1
        if self._holders == 0:
            self._on_free()


class Admission:
    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.admitted = 0

    def try_enter(self) -> Ticket | None:
        if self.admitted >= self.capacity:
            return None
        self.admitted += 1
        return Ticket(self._leave)

    def _leave(self) -> None:
        self.admitted -= 1


def ticket_of(scope: Scope) -> Ticket | None:
    ticket = scope.get("state", {}).get(TICKET_KEY)
    return ticket if isinstance(ticket, Ticket) else None


class AdmissionMiddleware:
    """503 at once for POST on the inference routes when the model is not ready or full."""

    def __init__(self, app: ASGIApp, engine: Any, direct: dict[str, ASGIApp] | None = None) -> None:
        self.app = app
        self.engine = engine  # service.engine.Engine (not imported: it imports this module)
        self.direct = direct or {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope.get("method") != "POST"
            or scope["path"] not in INFERENCE_PATHS
        ):
            await self.app(scope, receive, send)
            return
        # The metrics label the answer by route even when it never reaches the router.
        scope.setdefault("state", {})["route_template"] = scope["path"]
        engine = self.engine
        if not engine.ready:
            response = error_response(503, "not_ready", engine.reason, {"Retry-After": "1"})
            await response(scope, receive, send)
            return
        ticket = engine.admission.try_enter()
        if ticket is None:
            error = engine.overloaded()
            response = error_response(error.status_code, error.code, error.message, error.headers)
            await response(scope, receive, send)
            return
        scope["state"][TICKET_KEY] = ticket
        try:
            await self.direct.get(scope["path"], self.app)(scope, receive, send)
        finally:
            ticket.release()
