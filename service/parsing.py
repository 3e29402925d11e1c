"""Parse a ``POST /grasp`` body (multipart/form-data or application/json) into a GraspQuery.

One route takes both encodings, so it parses the body itself (FastAPI's own parameters cannot
express "either"); the OpenAPI request body is written out in service/request_schema.py. Field rules
are the same for both: prompts non-empty, at most MASKGRASP_MAX_PROMPT_CHARS characters and no
control characters; top_k in 1..MASKGRASP_MAX_TOP_K, votes in 1..MASKGRASP_MAX_VOTES; gripper
limits positive and finite.
Also used by the visualize router: ``query = await parse_grasp_request(request, settings)``.
"""

from __future__ import annotations

import json
import math
import unicodedata
from dataclasses import dataclass, field
from typing import Any

from fastapi import Request
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from service.errors import ApiError
from service.images import decode_base64_image
from service.schemas import GraspJsonRequest
from service.settings import Settings

INTRINSIC_FIELDS = ("fx", "fy", "cx", "cy", "depth_scale")
NUMBER_FIELDS = ("max_opening_px", "min_jaw_px", "max_opening_m", *INTRINSIC_FIELDS)
COUNT_FIELDS = ("top_k", "votes")
MULTIPART_FIELDS = {"image", "prompt", "prompts", "depth", *COUNT_FIELDS, *NUMBER_FIELDS}
# Python refuses to turn longer digit strings into an int (a quadratic-time guard).
MAX_INTEGER_DIGITS = 4300


class OversizedInteger:
    """A JSON integer too long to convert: no field accepts it, so validation answers 422."""

    def __init__(self, digits: str) -> None:
        self.digits = len(digits)

    def __repr__(self) -> str:
        return f"<an integer of {self.digits} digits>"


def _parse_integer(text: str) -> int | OversizedInteger:
    if len(text.lstrip("-")) > MAX_INTEGER_DIGITS:
        return OversizedInteger(text)
    return int(text)


@dataclass
class GraspQuery:
    image_bytes: bytes
    prompts: list[str]
    multi: bool
    top_k: int
    votes: int = 1  # the shift vote's copies (maskgrasp.vote)
    max_opening_px: float | None = None
    min_jaw_px: float | None = None
    max_opening_m: float | None = None
    depth_bytes: bytes | None = None
    intrinsics: dict[str, float] = field(default_factory=dict)
    extras: dict[str, str] = field(default_factory=dict)  # other form fields (visualize options)
    attention: bool | None = None  # JSON `attention` (visualize only)


def invalid(message: str) -> ApiError:
    return ApiError(422, "validation_error", message)


def check_prompt(prompt: Any, settings: Settings) -> str:
    if not isinstance(prompt, str):
        raise invalid("each prompt must be a string")
    stripped = prompt.strip()
    if not stripped:
        raise invalid("the prompt is empty")
    if len(stripped) > settings.max_prompt_chars:
        raise invalid(f"the prompt is over {settings.max_prompt_chars} characters")
    # Control characters and lone surrogates: refused rather than fed to the tokenizer.
    if any(unicodedata.category(char) in ("Cc", "Cs") for char in stripped):
        raise invalid("the prompt contains control characters")
    return stripped


def check_prompts(
    single: list[Any], many: list[Any] | None, settings: Settings
) -> tuple[list[str], bool]:
    if single and many is not None:
        raise invalid("give either `prompt` or `prompts`, not both")
    raw = many if many is not None else single
    if not raw:
        raise invalid("a prompt is required (`prompt` or `prompts`)")
    if len(raw) > settings.max_prompts:
        raise invalid(f"at most {settings.max_prompts} prompts per request")
    multi = many is not None or len(single) > 1
    return [check_prompt(prompt, settings) for prompt in raw], multi


def check_count(name: str, value: Any, default: int, maximum: int) -> int:
    """An integer field in 1..maximum (`top_k`, `votes`); left out: `default` (capped)."""
    if value is None or value == "":
        return min(default, maximum)
    if isinstance(value, bool):
        raise invalid(f"{name} must be an integer")
    try:
        number = int(value) if isinstance(value, int) else int(str(value).strip())
    except ValueError:
        raise invalid(f"{name} must be an integer") from None
    if not 1 <= number <= maximum:
        raise invalid(f"{name} must be between 1 and {maximum}")
    return number


def check_number(name: str, value: Any) -> float | None:
    if value is None or value == "":
        return None
    if isinstance(value, bool):
        raise invalid(f"{name} must be a number")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise invalid(f"{name} must be a number") from None
    if not math.isfinite(number):
        raise invalid(f"{name} must be finite")
    if name in ("max_opening_px", "max_opening_m", "fx", "fy", "depth_scale") and number <= 0:
        raise invalid(f"{name} must be positive")
    if name == "min_jaw_px" and number < 0:
        raise invalid(f"{name} must not be negative")
    return number


def build_query(
    image_bytes: bytes,
    single: list[Any],
    many: list[Any] | None,
    values: dict[str, Any],
    depth_bytes: bytes | None,
    settings: Settings,
) -> GraspQuery:
    prompts, multi = check_prompts(single, many, settings)
    numbers = {name: check_number(name, values.get(name)) for name in NUMBER_FIELDS}
    intrinsics = {name: numbers[name] for name in INTRINSIC_FIELDS if numbers[name] is not None}
    if numbers["max_opening_m"] is not None and depth_bytes is None:
        raise invalid("max_opening_m needs a depth image and intrinsics fx, fy, cx, cy")
    if depth_bytes is not None and not all(name in intrinsics for name in ("fx", "fy", "cx", "cy")):
        raise invalid("depth needs the camera intrinsics fx, fy, cx, cy")
    return GraspQuery(
        image_bytes=image_bytes,
        prompts=prompts,
        multi=multi,
        top_k=check_count("top_k", values.get("top_k"), settings.default_top_k, settings.max_top_k),
        votes=check_count("votes", values.get("votes"), settings.default_votes, settings.max_votes),
        max_opening_px=numbers["max_opening_px"],
        min_jaw_px=numbers["min_jaw_px"],
        max_opening_m=numbers["max_opening_m"],
        depth_bytes=depth_bytes,
        intrinsics=intrinsics,  # type: ignore[arg-type]
    )


async def _file_bytes(value: Any, name: str) -> bytes:
    if isinstance(value, UploadFile):
        return await value.read()
    raise invalid(f"`{name}` must be a file part")


async def parse_multipart(request: Request, settings: Settings) -> GraspQuery:
    form = await request.form(max_files=4, max_fields=64, max_part_size=settings.max_body_bytes)
    images = form.getlist("image")
    if len(images) != 1:
        raise invalid("exactly one `image` file part is required")
    image_bytes = await _file_bytes(images[0], "image")
    many: list[Any] | None = None
    if "prompts" in form:
        raw = form.get("prompts")
        try:
            many = load_json(raw) if isinstance(raw, str) else None
        except ApiError:
            many = None
        if not isinstance(many, list):
            raise invalid("`prompts` must be a JSON array of strings")
    single = [value for value in form.getlist("prompt")]
    depth = form.get("depth")
    depth_bytes = await _file_bytes(depth, "depth") if depth not in (None, "") else None
    values = {name: form.get(name) for name in NUMBER_FIELDS + COUNT_FIELDS}
    for name, value in values.items():
        if value is not None and not isinstance(value, str):
            raise invalid(f"`{name}` must be a plain field, not a file")
    query = build_query(image_bytes, single, many, values, depth_bytes, settings)
    query.extras = {
        key: value
        for key, value in form.items()
        if key not in MULTIPART_FIELDS and isinstance(value, str)
    }
    return query


def load_json(body: str | bytes) -> Any:
    """JSON bytes → Python values; 400 `invalid_json` for anything that is not JSON."""
    try:
        return json.loads(body, parse_int=_parse_integer)
    except (ValueError, UnicodeDecodeError) as error:  # JSONDecodeError is a ValueError
        raise ApiError(400, "invalid_json", f"the body is not valid JSON: {error}") from None
    except RecursionError:
        raise ApiError(400, "invalid_json", "the JSON body is nested too deeply") from None


def query_from_json(body: bytes, settings: Settings) -> GraspQuery:
    """Parse, validate and base64-decode a JSON body: CPU work, run in a worker thread."""
    payload = load_json(body)
    try:
        parsed = GraspJsonRequest.model_validate(payload)
    except ValidationError as error:
        first = error.errors()[0]
        location = ".".join(str(part) for part in first.get("loc", ())) or "body"
        raise invalid(f"{location}: {first.get('msg', 'invalid')}") from None
    except RecursionError:  # a value nested deep inside a field
        raise invalid("a field is nested too deeply") from None
    image_bytes = decode_base64_image(parsed.image)
    depth_bytes = decode_base64_image(parsed.depth) if parsed.depth is not None else None
    single = [parsed.prompt] if parsed.prompt is not None else []
    values = parsed.model_dump(include={*COUNT_FIELDS, *NUMBER_FIELDS})
    query = build_query(image_bytes, single, parsed.prompts, values, depth_bytes, settings)
    query.attention = parsed.attention
    return query


async def parse_json(request: Request, settings: Settings) -> GraspQuery:
    body = await request.body()
    # A 20 MB body takes tens of milliseconds to parse and decode: not on the event loop.
    return await run_in_threadpool(query_from_json, body, settings)


async def parse_grasp_request(request: Request, settings: Settings) -> GraspQuery:
    content_type = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if content_type == "multipart/form-data":
        return await parse_multipart(request, settings)
    if content_type == "application/json":
        return await parse_json(request, settings)
    raise ApiError(
        415,
        "unsupported_media_type",
        f"content type {content_type or '(none)'} is not accepted; "
        "send multipart/form-data or application/json",
    )
