"""Admission and connection handling on real servers, over raw sockets so that what is sent,
and when, is under the test's control.

- Overload is decided before the body is read: with one slot taken by a request whose body
  is still on its way, a second request gets 503 `overloaded` + Retry-After while its own
  body has not been sent; the first one is then served, and the slot comes back.
- An unexpected exception in a handler is a JSON 500 and the keep-alive connection carries
  the next request (an in-process uvicorn with one failing route added to the real app).

    python -m pytest -q tests/test_service_admission.py
"""

from __future__ import annotations

import io
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import h11
import httpx
import pytest
import uvicorn
from conftest import free_port, start_server
from PIL import Image

from service.app import create_app
from service.settings import Settings

BOUNDARY = "admission-test"


def multipart_body(prompt: str = "the green block") -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (48, 32), (90, 140, 30)).save(buffer, "PNG")
    return (
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="image"; filename="i.png"\r\n'
        "Content-Type: image/png\r\n\r\n".encode()
        + buffer.getvalue()
        + f'\r\n--{BOUNDARY}\r\nContent-Disposition: form-data; name="prompt"\r\n\r\n'
        f"{prompt}\r\n--{BOUNDARY}--\r\n".encode()
    )


def request_head(path: str, body_length: int) -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nHost: test\r\nContent-Length: {body_length}\r\n"
        f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\n\r\n"
    ).encode()


class RawConnection:
    """One client TCP connection: bytes out, h11-parsed answers in."""

    def __init__(self, base_url: str) -> None:
        host, port = base_url.removeprefix("http://").split(":")
        self.socket = socket.create_connection((host, int(port)), timeout=20)
        self.parser = h11.Connection(h11.CLIENT)

    def send_bytes(self, data: bytes) -> None:
        self.socket.sendall(data)

    def send_request(self, method: str, target: str) -> None:
        head = h11.Request(method=method, target=target, headers=[("Host", "test")])
        self.socket.sendall(self.parser.send(head) + self.parser.send(h11.EndOfMessage()))

    def read_answer(self) -> tuple[h11.Response, bytes]:
        response, body = None, b""
        while True:
            event = self.parser.next_event()
            if event is h11.NEED_DATA:
                self.parser.receive_data(self.socket.recv(65536))
            elif isinstance(event, h11.Response):
                response = event
            elif isinstance(event, h11.Data):
                body += event.data
            elif isinstance(event, h11.EndOfMessage):
                assert response is not None
                return response, body
            elif isinstance(event, h11.ConnectionClosed):
                raise ConnectionError("the server closed the connection")

    def next_cycle(self) -> None:
        self.parser.start_next_cycle()

    def close(self) -> None:
        self.socket.close()


def header(response: h11.Response, name: bytes) -> str | None:
    return next((v.decode() for k, v in response.headers if k.lower() == name), None)


def in_flight(base_url: str) -> float:
    for line in httpx.get(base_url + "/metrics").text.splitlines():
        if line.startswith("maskgrasp_in_flight_requests "):
            return float(line.split()[1])
    raise AssertionError("no in-flight gauge in /metrics")


def test_overload_is_answered_before_the_body_is_read(tiny_model_dir: Path) -> None:
    env = {
        "MASKGRASP_MAX_CONCURRENT_INFERENCES": "1",
        "MASKGRASP_MAX_QUEUED_REQUESTS": "0",
        "MASKGRASP_PRESENCE_THRESHOLD": "0",
    }
    body = multipart_body()
    with start_server(tiny_model_dir, env=env) as server:
        holder = RawConnection(server.base_url)
        holder.send_bytes(request_head("/grasp", len(body)) + body[:100])
        deadline = time.monotonic() + 10
        while in_flight(server.base_url) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)  # the holder's request has reached the app (and its ticket)
        assert in_flight(server.base_url) >= 2, "the first request never reached the app"
        for path in ("/grasp", "/grasp/visualize"):
            shed = RawConnection(server.base_url)
            started = time.perf_counter()
            shed.send_bytes(request_head(path, len(body)) + body[:100])
            response, answer = shed.read_answer()  # the rest of the body is never sent
            waited = time.perf_counter() - started
            shed.close()
            assert response.status_code == 503, answer
            assert json.loads(answer)["error"]["code"] == "overloaded"
            assert header(response, b"retry-after") == "1"
            assert header(response, b"x-request-id")
            assert waited < 5.0, waited
        holder.send_bytes(body[100:])
        response, answer = holder.read_answer()
        holder.close()
        assert response.status_code == 200, answer[:300]
        assert json.loads(answer)["grasps"]
        # The slot is back once the request is over.
        after = httpx.post(
            server.base_url + "/grasp",
            content=body,
            headers={"content-type": f"multipart/form-data; boundary={BOUNDARY}"},
            timeout=30,
        )
        assert after.status_code == 200, after.text[:300]
        metrics = httpx.get(server.base_url + "/metrics").text
        assert 'maskgrasp_rejected_requests_total{reason="overloaded"} 2.0' in metrics, metrics


@pytest.fixture
def failing_route_server(tiny_model_dir: Path) -> Iterator[str]:
    """The real app, loaded in-process, with one extra route whose handler raises."""
    app = create_app(Settings(model_dir=tiny_model_dir))

    async def broken_handler() -> None:
        raise RuntimeError("a bug in a handler")

    app.add_api_route("/fault", broken_handler, methods=["GET"])
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base_url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(base_url + "/readyz", timeout=2).status_code == 200:
                break
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    try:
        yield base_url
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def test_unexpected_500_keeps_the_connection_open(failing_route_server: str) -> None:
    connection = RawConnection(failing_route_server)
    try:
        connection.send_request("GET", "/fault")
        response, body = connection.read_answer()
        assert response.status_code == 500
        assert json.loads(body) == {
            "error": {"code": "internal_error", "message": "internal error; see the service log"}
        }
        assert (header(response, b"connection") or "").lower() != "close"
        connection.next_cycle()
        connection.send_request("GET", "/healthz")  # the same TCP connection
        response, _ = connection.read_answer()
        assert response.status_code == 200
    finally:
        connection.close()
