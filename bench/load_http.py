"""How bench.load sends requests: `Sample`, the closed and open loops, two minimal HTTP/1.1
clients (h11 over asyncio streams), and `spawn_server` (`--spawn`: the service on a free port).

The overload burst sends each request on its own connection (`raw_post`), as that many
separate clients would; closed loops give each worker one keep-alive connection
(`KeepAliveConnection`) unless `--client httpx`. httpx's pool would time the load generator
instead (see bench/load.py's docstring).
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import h11
import httpx

from maskgrasp_client import AsyncGraspClient, PreparedRequest


@dataclass
class Sample:
    status: int  # 0 = transport failure
    latency_ms: float
    timing_ms: dict[str, float] | None


@dataclass(frozen=True)
class RawRequest:
    """One POST /grasp as h11 request headers and body bytes, built once for a burst."""

    host: str
    port: int
    headers: list[tuple[bytes, bytes]]
    body: bytes


def raw_request(url: str, body: PreparedRequest, headers: dict[str, str]) -> RawRequest:
    """Encoded by httpx exactly as the client would send it (multipart or JSON)."""
    encoding: dict[str, Any] = (
        {"json": body.json} if body.json is not None else {"data": body.data, "files": body.files}
    )
    request = httpx.Request("POST", url.rstrip("/") + "/grasp", headers=headers, **encoding)
    content = request.read()
    return RawRequest(request.url.host, request.url.port or 80, list(request.headers.raw), content)


async def raw_post(request: RawRequest) -> Sample:
    """The request on a fresh connection, timed from connecting to the end of the answer."""
    start = time.perf_counter()
    writer = None
    try:
        reader, writer = await asyncio.open_connection(request.host, request.port)
        connection = h11.Connection(h11.CLIENT)
        head = h11.Request(method="POST", target="/grasp", headers=request.headers)
        writer.write(
            connection.send(head)
            + connection.send(h11.Data(data=request.body))
            + connection.send(h11.EndOfMessage())
        )
        status, payload = 0, b""
        while True:
            event = connection.next_event()
            if event is h11.NEED_DATA:
                connection.receive_data(await reader.read(65536))
            elif isinstance(event, h11.Response):
                status = event.status_code
            elif isinstance(event, h11.Data):
                payload += event.data
            elif isinstance(event, h11.EndOfMessage | h11.ConnectionClosed):
                break
    except (OSError, h11.ProtocolError):
        return Sample(0, (time.perf_counter() - start) * 1000, None)
    finally:
        if writer is not None:
            writer.close()
    latency = (time.perf_counter() - start) * 1000
    timing = json.loads(payload).get("timing_ms") if status == 200 else None
    return Sample(status, latency, timing)


class KeepAliveConnection:
    """One keep-alive HTTP/1.1 connection of a closed-loop worker (h11 over asyncio streams).

    httpx's AsyncClient spends ~2.7 ms of client CPU per request here (measured: process time
    of the load generator over 300 requests at concurrency 1), on the same 2 cores as the
    server: it would lengthen the c=1 p50 and take CPU from the service at c=8. This client
    sends the same bytes (built by httpx once, `raw_request`) for a fraction of that."""

    def __init__(self) -> None:
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._connection = h11.Connection(h11.CLIENT)

    async def post(self, request: RawRequest) -> Sample:
        start = time.perf_counter()
        try:
            status, payload = await self._exchange(request)
        except (OSError, h11.ProtocolError, asyncio.IncompleteReadError):
            self.close()
            return Sample(0, (time.perf_counter() - start) * 1000, None)
        latency = (time.perf_counter() - start) * 1000
        timing = json.loads(payload).get("timing_ms") if status == 200 else None
        return Sample(status, latency, timing)

    async def _exchange(self, request: RawRequest) -> tuple[int, bytes]:
        if self._writer is None:
            self._reader, self._writer = await asyncio.open_connection(request.host, request.port)
            self._connection = h11.Connection(h11.CLIENT)
        assert self._reader is not None
        connection = self._connection
        head = h11.Request(method="POST", target="/grasp", headers=request.headers)
        self._writer.write(
            connection.send(head)
            + connection.send(h11.Data(data=request.body))
            + connection.send(h11.EndOfMessage())
        )
        status, chunks = 0, []
        while True:
            event = connection.next_event()
            if event is h11.NEED_DATA:
                data = await self._reader.read(65536)
                if not data:
                    raise OSError("the server closed the connection")
                connection.receive_data(data)
            elif isinstance(event, h11.Response):
                status = event.status_code
            elif isinstance(event, h11.Data):
                chunks.append(bytes(event.data))
            elif isinstance(event, h11.EndOfMessage):
                break
            elif isinstance(event, h11.ConnectionClosed):
                raise OSError("the server closed the connection")
        if connection.our_state is h11.DONE and connection.their_state is h11.DONE:
            connection.start_next_cycle()
        else:  # the server asked to close (Connection: close): a new one next time
            self.close()
        return status, b"".join(chunks)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._reader = self._writer = None


async def timed_post(client: AsyncGraspClient, body: PreparedRequest) -> Sample:
    start = time.perf_counter()
    try:
        response = await client.send_prepared(body)
    except httpx.HTTPError:
        return Sample(0, (time.perf_counter() - start) * 1000, None)
    latency = (time.perf_counter() - start) * 1000
    timing = None
    if response.status_code == 200:
        timing = response.json().get("timing_ms")
    return Sample(response.status_code, latency, timing)


async def closed_loop(
    client: AsyncGraspClient,
    body_for: Callable[[int], PreparedRequest],
    concurrency: int,
    total: int,
    lean: bool = False,
) -> tuple[list[Sample], float]:
    """`concurrency` workers, each sending its next request as soon as the last one answered:
    through httpx (`client`), or, `lean`, each on its own keep-alive connection
    (bench.load_http.KeepAliveConnection: the same bytes, a fraction of httpx's client CPU)."""
    next_index = iter(range(total))
    samples: list[Sample] = []
    # One encoding per distinct body; the body is kept with it, so its id is not reused.
    encoded: dict[int, tuple[PreparedRequest, RawRequest]] = {}

    def raw_for(body: PreparedRequest) -> RawRequest:
        if id(body) not in encoded:
            encoded[id(body)] = (body, raw_request(client.base_url, body, client.headers))
        return encoded[id(body)][1]

    async def worker() -> None:
        connection = KeepAliveConnection() if lean else None
        for index in next_index:
            body = body_for(index)
            if connection is None:
                samples.append(await timed_post(client, body))
            else:
                samples.append(await connection.post(raw_for(body)))
        if connection is not None:
            connection.close()

    start = time.perf_counter()
    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return samples, time.perf_counter() - start


async def open_loop(
    client: AsyncGraspClient,
    body_for: Callable[[int], PreparedRequest],
    rate: float,
    duration: float,
) -> tuple[list[Sample], float]:
    """Requests started at a fixed rate whatever the answers do (no coordinated omission)."""
    tasks: list[asyncio.Task[Sample]] = []
    start = time.perf_counter()
    for index in range(int(rate * duration)):
        delay = start + index / rate - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.create_task(timed_post(client, body_for(index))))
    samples = list(await asyncio.gather(*tasks))
    return samples, time.perf_counter() - start


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def spawn_server(
    env_pairs: list[str], timeout_s: float = 60.0
) -> tuple[subprocess.Popen[bytes], str]:
    """`python -m service` on a free loopback port with extra MASKGRASP_* settings."""
    port = free_port()
    env = {**os.environ, **dict(pair.split("=", 1) for pair in env_pairs)}
    command = [sys.executable, "-m", "service", "--host", "127.0.0.1", "--port", str(port)]
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"server exited: {process.stderr.read().decode()[-2000:]}")  # type: ignore[union-attr]
        try:
            if httpx.get(url + "/readyz", timeout=1.0).status_code == 200:
                return process, url
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.terminate()
    raise RuntimeError(f"server not ready after {timeout_s} s")
