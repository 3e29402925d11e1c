"""The documented request body of ``POST /grasp`` and ``POST /grasp/visualize``, both encodings.

Written by hand because one route takes multipart/form-data and application/json, and written
to say exactly what service/parsing.py accepts, so that a schema-valid body is never refused
with 422 and a schema-invalid one never accepted (schemathesis checks both directions, see
tests/test_fuzz_schemathesis.py). What a schema cannot say is left to the status codes: that
the bytes are a decodable image (400/413/415) or an aligned depth image.

The limits come from the settings the server runs with: ``grasp_request_body(settings)``;
service/app.py puts it into the served openapi.json.
"""

from __future__ import annotations

import copy
from typing import Any

from service.parsing import INTRINSIC_FIELDS
from service.settings import Settings

# What str.strip() removes (str.isspace), spelled out so that every regex dialect agrees.
WHITESPACE = (
    "\\t\\n\\x0b\\x0c\\r\\x1c-\\x1f \\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029"
    "\\u202f\\u205f\\u3000"
)
CONTROL = "\\x00-\\x1f\\x7f-\\x9f"  # Unicode category Cc


def prompt_pattern(max_chars: int) -> str:
    """Anything that strips to 1..max_chars characters, none of them a control character."""
    first_last = f"[^{WHITESPACE}{CONTROL}]"
    inner = f"[^{CONTROL}]"
    core = f"{first_last}(?:{inner}{{0,{max_chars - 2}}}{first_last})?"
    if max_chars == 1:
        core = first_last
    return f"[{WHITESPACE}]*{core}[{WHITESPACE}]*"


def prompt_schema(settings: Settings) -> dict[str, Any]:
    return {
        "type": "string",
        "pattern": f"^{prompt_pattern(settings.max_prompt_chars)}$",
        "description": f"the instruction: 1 to {settings.max_prompt_chars} characters after "
        "stripping surrounding whitespace, no control characters (nor lone surrogates)",
    }


def _limits(settings: Settings) -> dict[str, dict[str, Any]]:
    return {
        "top_k": {
            "type": "integer",
            "minimum": 1,
            "maximum": settings.max_top_k,
            "description": f"grasps per prompt after NMS (default {settings.default_top_k})",
        },
        "votes": {
            "type": "integer",
            "minimum": 1,
            "maximum": settings.max_votes,
            "description": "shift vote: answer from this many copies of the input shifted by a "
            "few pixels, the grasp most of them rank high first; steadier top-1, about `votes` "
            f"times the model's work (default {settings.default_votes})",
        },
        "max_opening_px": {
            "type": "number",
            "exclusiveMinimum": 0,
            "description": "drop grasps wider than this (pixels)",
        },
        "min_jaw_px": {
            "type": "number",
            "minimum": 0,
            "description": "drop grasps whose jaw is shorter (pixels)",
        },
        "max_opening_m": {
            "type": "number",
            "exclusiveMinimum": 0,
            "description": "metric opening limit; needs depth and fx, fy, cx, cy",
        },
        "fx": {"type": "number", "exclusiveMinimum": 0, "description": "focal length, pixels"},
        "fy": {"type": "number", "exclusiveMinimum": 0, "description": "focal length, pixels"},
        "cx": {"type": "number", "description": "principal point column, pixels"},
        "cy": {"type": "number", "description": "principal point row, pixels"},
        "depth_scale": {
            "type": "number",
            "exclusiveMinimum": 0,
            "description": "metres per 16-bit PNG unit (default 0.001)",
        },
    }


# One of `prompt` / `prompts`, never both; max_opening_m needs depth, depth needs intrinsics.
_CHOICE = {"oneOf": [{"required": ["prompt"]}, {"required": ["prompts"]}]}
_DEPENDENCIES = {
    "dependentRequired": {
        "max_opening_m": ["depth"],
        "depth": ["fx", "fy", "cx", "cy"],
    }
}
assert set(INTRINSIC_FIELDS) <= set(_limits(Settings.model_construct()))


def json_request_schema(settings: Settings, visualize: bool = False) -> dict[str, Any]:
    properties: dict[str, Any] = {
        "image": {
            "type": "string",
            "description": "base64 JPEG/PNG/WebP/BMP (a data: URL is accepted too)",
        },
        "prompt": prompt_schema(settings),
        "prompts": {
            "type": "array",
            "items": prompt_schema(settings),
            "minItems": 1,
            "maxItems": settings.max_prompts,
            "description": "several instructions for one image; the answer carries `results`",
        },
        **_limits(settings),
        "depth": {
            "type": "string",
            "description": "base64 depth aligned to the image: 16-bit PNG or float32 .npy",
        },
        "attention": {
            "type": "boolean",
            "description": "overlay the prompt's attention heat map (POST /grasp/visualize; "
            "POST /grasp ignores it)",
        },
    }
    if visualize:
        properties.pop("prompts")
    schema: dict[str, Any] = {
        "title": "GraspJsonRequest",
        "type": "object",
        "required": ["image"],
        "properties": properties,
        "additionalProperties": False,
        **_DEPENDENCIES,
        "description": "The application/json body; fields may be left out but not null.",
    }
    if not visualize:
        schema.update(_CHOICE)
    else:
        schema["required"] = ["image", "prompt"]
    return schema


def form_request_schema(settings: Settings, visualize: bool = False) -> dict[str, Any]:
    """Several prompts are repeated `prompt` fields here (a form's own way to send a list).

    The `prompts` field (one JSON array) is accepted too but left out of the schema: "one of
    `prompt` or `prompts`" needs a `not`/`oneOf` over form fields, which schemathesis 4.32
    neither honours nor negates for multipart bodies.
    """
    prompt: dict[str, Any] = prompt_schema(settings)
    if not visualize:
        prompt = {
            "type": "array",
            "items": prompt,
            "minItems": 1,
            "maxItems": settings.max_prompts,
            "description": f"one field per prompt, 1 to {settings.max_prompts}: one gives the "
            "single answer, several give `results` (as a `prompts` field holding a JSON "
            "array of strings does)",
        }
    properties: dict[str, Any] = {
        "image": {"type": "string", "format": "binary", "description": "JPEG, PNG, WebP or BMP"},
        "prompt": prompt,
        **_limits(settings),
        "depth": {"type": "string", "format": "binary", "description": "16-bit PNG or .npy"},
    }
    if visualize:
        properties["attention"] = {
            "type": "boolean",
            "description": "overlay the prompt's attention heat map (as the query parameter)",
        }
    return {
        "type": "object",
        "required": ["image", "prompt"],
        "properties": properties,
        **_DEPENDENCIES,
        "description": "Fields not listed here are ignored.",
    }


def grasp_request_body(settings: Settings, visualize: bool = False) -> dict[str, Any]:
    return copy.deepcopy(
        {
            "required": True,
            "content": {
                "multipart/form-data": {"schema": form_request_schema(settings, visualize)},
                "application/json": {"schema": json_request_schema(settings, visualize)},
            },
        }
    )
