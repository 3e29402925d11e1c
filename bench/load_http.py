"""One timed request of bench.load: `Sample`, and the minimal HTTP/1.1 client of the burst.

The overload burst sends each request on its own connection (h11 over asyncio streams), as
that many separate clients would; httpx's pool would time the load generator instead (see
bench/load.py's docstring).
"""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass
from typing import Any

import h11
import httpx

from maskgrasp_client import PreparedRequest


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
