"""Sync and async HTTP clients for the maskgrasp service (httpx + Pillow + numpy, no torch).

    from maskgrasp_client import GraspClient
    with GraspClient("http://127.0.0.1:8000") as client:
        result = client.grasp("scene.jpg", "pick up the red mug by its handle", top_k=3)
        print(result.best)

`AsyncGraspClient` has the same methods as coroutines. Both retry on 503 (honouring
Retry-After) and on connection errors with exponential backoff, and raise `GraspError`
carrying the service's JSON error code on any other error answer.
"""

from __future__ import annotations

import asyncio
import base64
import io
import random
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import httpx
import numpy as np
from PIL import Image

from maskgrasp_client.types import GraspError, GraspResult

ImageInput = str | Path | bytes | bytearray | np.ndarray
Intrinsics = Mapping[str, float] | Sequence[float]
Encoding = Literal["auto", "multipart", "json"]

# Transport failures worth another try: the server restarting, a dropped keep-alive socket.
RETRYABLE_TRANSPORT_ERRORS: tuple[type[Exception], ...] = (
    httpx.ConnectError,
    httpx.ConnectTimeout,
    httpx.RemoteProtocolError,
    httpx.ReadError,
    httpx.WriteError,
)


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how long to wait: attempt n waits `backoff_s * 2**n` (jittered, capped),
    or the server's Retry-After when that is longer (still capped)."""

    max_retries: int = 3
    backoff_s: float = 0.1
    max_backoff_s: float = 5.0
    retry_on_status: tuple[int, ...] = (503,)

    def delay(self, attempt: int, retry_after: float | None) -> float:
        exponential = self.backoff_s * (2**attempt) * (0.5 + random.random() / 2)
        wait = max(exponential, retry_after or 0.0)
        return min(wait, self.max_backoff_s)


@dataclass(frozen=True)
class PreparedRequest:
    """What `POST /grasp` sends: either `json` or `data` + `files` (multipart)."""

    json: dict[str, Any] | None = None
    data: dict[str, Any] | None = None
    files: list[tuple[str, tuple[str, bytes, str]]] | None = None


def encode_image(image: ImageInput, image_format: str = "PNG") -> tuple[bytes, str, str]:
    """(bytes, filename, content type) of an image given as a path, encoded bytes or an array.

    Arrays are H×W (grey), H×W×3 (RGB) or H×W×4 (RGBA), uint8 or uint16 (grey only), and are
    encoded with Pillow; PNG keeps them lossless, JPEG makes them small.
    """
    if isinstance(image, (str, Path)):
        path = Path(image)
        payload = path.read_bytes()
        return payload, path.name, _sniff_content_type(payload)
    if isinstance(image, (bytes, bytearray)):
        payload = bytes(image)
        content_type = _sniff_content_type(payload)
        return payload, "image" + _extension(content_type), content_type
    array = np.asarray(image)
    if array.dtype != np.uint8 and not (array.dtype == np.uint16 and array.ndim == 2):
        raise ValueError(f"image arrays must be uint8 (or uint16 grey), not {array.dtype}")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (3, 4)):
        raise ValueError(f"image arrays must be HxW, HxWx3 or HxWx4, not {array.shape}")
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format=image_format)
    content_type = f"image/{image_format.lower()}"
    return buffer.getvalue(), "image" + _extension(content_type), content_type


def encode_depth(depth: ImageInput) -> tuple[bytes, str, str]:
    """Depth as a 16-bit PNG in millimetres (arrays in metres are converted), or as given."""
    if isinstance(depth, np.ndarray) and depth.dtype != np.uint16:
        millimetres = np.clip(np.nan_to_num(depth.astype(np.float64)) * 1000.0, 0, 65535)
        depth = millimetres.round().astype(np.uint16)
    return encode_image(depth, "PNG")


def prepare_grasp_request(
    image: ImageInput,
    prompt: str | Sequence[str],
    *,
    top_k: int | None = None,
    votes: int | None = None,
    depth: ImageInput | None = None,
    intrinsics: Intrinsics | None = None,
    max_opening_px: float | None = None,
    min_jaw_px: float | None = None,
    max_opening_m: float | None = None,
    encoding: Encoding = "auto",
    image_format: str = "PNG",
) -> PreparedRequest:
    """Build the body of `POST /grasp`. `auto` sends multipart (no base64 overhead) unless
    a depth image goes along. A list of prompts, even of one, gets the multi-prompt answer.

    `intrinsics` is `{"fx", "fy", "cx", "cy"[, "depth_scale"]}` or `(fx, fy, cx, cy)`, in
    original-image pixels; `depth` an aligned depth image (array in metres or a 16-bit PNG).
    `votes` asks for the shift vote (the service's default otherwise: 1, no vote).
    """
    image_bytes, image_name, image_type = encode_image(image, image_format)
    prompts = [prompt] if isinstance(prompt, str) else list(prompt)
    if not prompts:
        raise ValueError("give at least one prompt")
    options: dict[str, Any] = {
        "top_k": top_k,
        "votes": votes,
        "max_opening_px": max_opening_px,
        "min_jaw_px": min_jaw_px,
        "max_opening_m": max_opening_m,
        **(_intrinsics_dict(intrinsics) if intrinsics is not None else {}),
    }
    options = {key: value for key, value in options.items() if value is not None}
    if encoding == "auto":
        encoding = "multipart" if depth is None else "json"
    if encoding == "json":
        body: dict[str, Any] = {"image": base64.b64encode(image_bytes).decode("ascii")}
        if isinstance(prompt, str):
            body["prompt"] = prompt
        else:
            body["prompts"] = prompts
        if depth is not None:
            body["depth"] = base64.b64encode(encode_depth(depth)[0]).decode("ascii")
        return PreparedRequest(json={**body, **options})
    files = [("image", (image_name, image_bytes, image_type))]
    if depth is not None:
        files.append(("depth", ("depth.png", encode_depth(depth)[0], "image/png")))
    data: dict[str, Any] = {key: str(value) for key, value in options.items()}
    # Repeated `prompt` fields ask for the multi-prompt answer, one entry per prompt.
    data["prompt"] = prompt if isinstance(prompt, str) else prompts
    return PreparedRequest(data=data, files=files)


def error_from_response(response: httpx.Response) -> GraspError:
    """A `GraspError` from an error answer in the `{"error": {"code", "message"}}` shape."""
    code, message, request_id = f"http_{response.status_code}", response.reason_phrase, None
    body: Any = None
    try:
        body = response.json()
    except ValueError:
        body = response.text
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        code = str(body["error"].get("code", code))
        message = str(body["error"].get("message", message))
        request_id = body["error"].get("request_id") or body.get("request_id")
    return GraspError(
        response.status_code,
        code,
        message,
        request_id=request_id or response.headers.get("x-request-id"),
        retry_after=_retry_after(response),
        body=body,
    )


class _ClientBase:
    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        connect_timeout_s: float = 5.0,
        retry: RetryPolicy | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.retry = retry or RetryPolicy()
        self.headers = {"Accept": "application/json"}
        if api_key:
            self.headers["X-API-Key"] = api_key
        self.timeout = httpx.Timeout(timeout_s, connect=connect_timeout_s)

    def _should_retry(self, attempt: int, response: httpx.Response | None) -> bool:
        if attempt >= self.retry.max_retries:
            return False
        return response is None or response.status_code in self.retry.retry_on_status


class GraspClient(_ClientBase):
    """Blocking client; one connection pool, use it as a context manager or call `close()`."""

    def __init__(self, base_url: str, **options: Any) -> None:
        super().__init__(base_url, **options)
        self._http = httpx.Client(
            base_url=self.base_url, headers=self.headers, timeout=self.timeout
        )

    def __enter__(self) -> GraspClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def grasp(self, image: ImageInput, prompt: str | Sequence[str], **options: Any) -> GraspResult:
        """Ranked grasps for the prompt(s); options as in `prepare_grasp_request`."""
        prepared = prepare_grasp_request(image, prompt, **options)
        return GraspResult.from_json(self._send("POST", "/grasp", prepared).json())

    def visualize(self, image: ImageInput, prompt: str, **options: Any) -> bytes:
        """A PNG of the image with the grasps drawn on it."""
        prepared = prepare_grasp_request(image, prompt, **options)
        return self._send("POST", "/grasp/visualize", prepared).content

    def health(self) -> dict[str, Any]:
        return self._send("GET", "/healthz").json()

    def ready(self) -> dict[str, Any]:
        return self._send("GET", "/readyz").json()

    def model_info(self) -> dict[str, Any]:
        return self._send("GET", "/v1/model").json()

    def _send(
        self, method: str, path: str, prepared: PreparedRequest | None = None
    ) -> httpx.Response:
        attempt = 0
        while True:
            try:
                response = self._http.request(method, path, **_request_kwargs(prepared))
            except RETRYABLE_TRANSPORT_ERRORS as error:
                if not self._should_retry(attempt, None):
                    raise GraspError(0, "connection_error", str(error)) from error
                time.sleep(self.retry.delay(attempt, None))
                attempt += 1
                continue
            except httpx.TimeoutException as error:
                raise GraspError(0, "timeout", str(error)) from error
            if response.is_success:
                return response
            if not self._should_retry(attempt, response):
                raise error_from_response(response)
            time.sleep(self.retry.delay(attempt, _retry_after(response)))
            attempt += 1


class AsyncGraspClient(_ClientBase):
    """Asyncio client with the same methods as `GraspClient`, as coroutines."""

    def __init__(self, base_url: str, *, max_connections: int = 100, **options: Any) -> None:
        super().__init__(base_url, **options)
        limits = httpx.Limits(
            max_connections=max_connections, max_keepalive_connections=max_connections
        )
        self._http = httpx.AsyncClient(
            base_url=self.base_url, headers=self.headers, timeout=self.timeout, limits=limits
        )

    async def __aenter__(self) -> AsyncGraspClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self._http.aclose()

    async def grasp(
        self, image: ImageInput, prompt: str | Sequence[str], **options: Any
    ) -> GraspResult:
        prepared = prepare_grasp_request(image, prompt, **options)
        response = await self._send("POST", "/grasp", prepared)
        return GraspResult.from_json(response.json())

    async def visualize(self, image: ImageInput, prompt: str, **options: Any) -> bytes:
        prepared = prepare_grasp_request(image, prompt, **options)
        return (await self._send("POST", "/grasp/visualize", prepared)).content

    async def health(self) -> dict[str, Any]:
        return (await self._send("GET", "/healthz")).json()

    async def ready(self) -> dict[str, Any]:
        return (await self._send("GET", "/readyz")).json()

    async def model_info(self) -> dict[str, Any]:
        return (await self._send("GET", "/v1/model")).json()

    async def send_prepared(self, prepared: PreparedRequest) -> httpx.Response:
        """One `POST /grasp` with a body built once, no retries: what a load generator needs."""
        return await self._http.post("/grasp", **_request_kwargs(prepared))

    async def _send(
        self, method: str, path: str, prepared: PreparedRequest | None = None
    ) -> httpx.Response:
        attempt = 0
        while True:
            try:
                response = await self._http.request(method, path, **_request_kwargs(prepared))
            except RETRYABLE_TRANSPORT_ERRORS as error:
                if not self._should_retry(attempt, None):
                    raise GraspError(0, "connection_error", str(error)) from error
                await asyncio.sleep(self.retry.delay(attempt, None))
                attempt += 1
                continue
            except httpx.TimeoutException as error:
                raise GraspError(0, "timeout", str(error)) from error
            if response.is_success:
                return response
            if not self._should_retry(attempt, response):
                raise error_from_response(response)
            await asyncio.sleep(self.retry.delay(attempt, _retry_after(response)))
            attempt += 1


def _request_kwargs(prepared: PreparedRequest | None) -> dict[str, Any]:
    if prepared is None:
        return {}
    if prepared.json is not None:
        return {"json": prepared.json}
    return {"data": prepared.data, "files": prepared.files}


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return max(0.0, float(value)) if value is not None else None
    except ValueError:
        return None  # an HTTP-date; the backoff schedule takes over


def _intrinsics_dict(intrinsics: Intrinsics) -> dict[str, float]:
    if isinstance(intrinsics, Mapping):
        return {key: float(value) for key, value in intrinsics.items()}
    fx, fy, cx, cy = (float(value) for value in intrinsics)
    return {"fx": fx, "fy": fy, "cx": cx, "cy": cy}


def _sniff_content_type(payload: bytes) -> str:
    signatures = {
        b"\xff\xd8\xff": "image/jpeg",
        b"\x89PNG\r\n\x1a\n": "image/png",
        b"GIF8": "image/gif",
        b"BM": "image/bmp",
    }
    for magic, content_type in signatures.items():
        if payload.startswith(magic):
            return content_type
    if payload[:4] == b"RIFF" and payload[8:12] == b"WEBP":
        return "image/webp"
    return "application/octet-stream"


def _extension(content_type: str) -> str:
    return {"image/jpeg": ".jpg", "image/png": ".png", "image/gif": ".gif"}.get(
        content_type, "." + content_type.split("/")[-1]
    )
