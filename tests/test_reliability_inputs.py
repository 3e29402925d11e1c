"""Malformed and odd inputs against a live server: each case is one test id.

Bad input must get a 4xx in the `{"error": {"code", "message"}}` shape (the exact status and
code the service documents); odd-but-valid input must get a 200 whose answer fits the image;
after every case the server still answers. Equivalent encodings of one picture (palette PNG,
opaque RGBA, 16-bit grey, EXIF-rotated) must give the very same grasps as the plain one.
The server runs the shipped model with presence threshold 0, so every answer carries grasps.

Run: ``python -m pytest -q tests/test_reliability_inputs.py``.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from conftest import LiveServer, start_server
from PIL import Image
from test_reliability_support import (
    PROMPT,
    animated,
    assert_error_shape,
    assert_grasp_answer,
    corrupt_png_crc,
    encode,
    exif_rotated,
    grasp_rows,
    grey_array,
    multipart,
    png_16bit_grey,
    png_bomb,
    raw_multipart,
    rgb_image,
)

JSON_HEADERS = {"content-type": "application/json"}
PNG = encode(rgb_image(), "PNG")
JPEG = encode(rgb_image(), "JPEG", quality=90)
PNG_B64 = base64.b64encode(PNG).decode()


@pytest.fixture(scope="module")
def server(
    default_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    env = {"MASKGRASP_PRESENCE_THRESHOLD": "0"}
    with start_server(
        default_model_dir, env=env, log_dir=tmp_path_factory.mktemp("inputs")
    ) as live:
        yield live


@pytest.fixture
def http(server: LiveServer) -> Iterator[httpx.Client]:
    # A connection per case: a case that breaks its connection must not fail the next one.
    with server.client() as client:
        yield client


def mpo_jpeg() -> bytes:
    """A multi-picture JPEG (MPO), what many phone cameras write: a JPEG with a second frame."""
    buffer = io.BytesIO()
    rgb_image().save(buffer, "MPO", save_all=True, append_images=[rgb_image(seed=1)])
    return buffer.getvalue()


def json_body(**fields: Any) -> dict[str, Any]:
    return {"json": {"image": PNG_B64, "prompt": PROMPT, **fields}}


def raw_json(text: str | bytes) -> dict[str, Any]:
    return {"content": text.encode() if isinstance(text, str) else text, "headers": JSON_HEADERS}


# (id, request arguments for POST /grasp) → 200 with an answer for a WIDTH × HEIGHT image.
VALID: list[tuple[str, Callable[[], dict[str, Any]], tuple[int, int]]] = [
    ("jpeg", lambda: multipart(JPEG, content_type="image/jpeg"), (96, 72)),
    ("png_rgba_alpha", lambda: multipart(encode(rgb_image().convert("RGBA"), "PNG")), (96, 72)),
    ("png_grey_alpha", lambda: multipart(encode(rgb_image().convert("LA"), "PNG")), (96, 72)),
    ("jpeg_greyscale", lambda: multipart(encode(rgb_image().convert("L"), "JPEG")), (96, 72)),
    ("png_16bit_grey", lambda: multipart(png_16bit_grey()), (96, 72)),
    ("png_1bit", lambda: multipart(encode(rgb_image().convert("1"), "PNG")), (96, 72)),
    ("png_palette", lambda: multipart(encode(rgb_image().quantize(16), "PNG")), (96, 72)),
    (
        "png_palette_transparency",
        lambda: multipart(encode(rgb_image().quantize(16), "PNG", transparency=0)),
        (96, 72),
    ),
    ("jpeg_cmyk", lambda: multipart(encode(rgb_image().convert("CMYK"), "JPEG")), (96, 72)),
    (
        "jpeg_progressive",
        lambda: multipart(encode(rgb_image(), "JPEG", progressive=True)),
        (96, 72),
    ),
    (
        "jpeg_exif_rotated_displays_96x72",
        lambda: multipart(exif_rotated(rgb_image(), "JPEG")),
        (96, 72),
    ),
    ("jpeg_mpo_phone_camera", lambda: multipart(mpo_jpeg(), content_type="image/jpeg"), (96, 72)),
    ("webp_lossy", lambda: multipart(encode(rgb_image(), "WEBP")), (96, 72)),
    ("webp_animated_first_frame", lambda: multipart(animated("WEBP")), (96, 72)),
    ("bmp", lambda: multipart(encode(rgb_image(), "BMP")), (96, 72)),
    ("tiny_1x1", lambda: multipart(encode(rgb_image(1, 1), "PNG")), (1, 1)),
    ("tiny_2x3_jpeg", lambda: multipart(encode(rgb_image(2, 3), "JPEG")), (2, 3)),
    ("wide_4000x20", lambda: multipart(encode(rgb_image(4000, 20), "PNG")), (4000, 20)),
    ("wide_9000x10", lambda: multipart(encode(rgb_image(9000, 10), "PNG")), (9000, 10)),
    ("tall_10x9000", lambda: multipart(encode(rgb_image(10, 9000), "PNG")), (10, 9000)),
    ("tall_20x4000", lambda: multipart(encode(rgb_image(20, 4000), "PNG")), (20, 4000)),
    ("png_labelled_image_jpeg", lambda: multipart(PNG, content_type="image/jpeg"), (96, 72)),
    (
        "png_labelled_octet_stream",
        lambda: multipart(PNG, content_type="application/octet-stream"),
        (96, 72),
    ),
    ("path_traversal_filename", lambda: multipart(PNG, filename="../../etc/passwd"), (96, 72)),
    ("prompt_emoji", lambda: multipart(PNG, "pick up the 🍎 apple 🤖👍"), (96, 72)),
    ("prompt_only_emoji", lambda: multipart(PNG, "🥤🥤🥤"), (96, 72)),
    ("prompt_chinese", lambda: multipart(PNG, "拿起红色的杯子"), (96, 72)),
    ("prompt_arabic_rtl", lambda: multipart(PNG, "التقط الكوب الأحمر"), (96, 72)),
    ("prompt_combining_marks", lambda: multipart(PNG, "pi\u0301ck u\u0308p the mug"), (96, 72)),
    (
        "prompt_zero_width_joiner",
        lambda: multipart(PNG, "pick\u200dup the 👩\u200d🍳 pan"),
        (96, 72),
    ),
    ("prompt_padded_whitespace", lambda: multipart(PNG, "   pick up the mug   "), (96, 72)),
    ("prompt_max_chars_256", lambda: multipart(PNG, "a" * 256), (96, 72)),
    ("top_k_1", lambda: multipart(PNG, fields={"top_k": 1}), (96, 72)),
    ("top_k_max_50", lambda: multipart(PNG, fields={"top_k": 50}), (96, 72)),
    ("top_k_empty_means_default", lambda: multipart(PNG, fields={"top_k": ""}), (96, 72)),
    ("votes_4", lambda: multipart(PNG, fields={"votes": 4}), (96, 72)),
    ("votes_max_8_json", lambda: json_body(votes=8), (96, 72)),
    ("unknown_extra_field_ignored", lambda: multipart(PNG, fields={"colour": "blue"}), (96, 72)),
    ("json_plain", lambda: json_body(), (96, 72)),
    (
        "json_data_url",
        lambda: {"json": {"image": "data:image/png;base64," + PNG_B64, "prompt": PROMPT}},
        (96, 72),
    ),
    (
        "json_base64_with_newlines",
        lambda: {"json": {"image": base64.encodebytes(PNG).decode(), "prompt": PROMPT}},
        (96, 72),
    ),
    (
        "json_unicode_escapes",
        lambda: raw_json(json.dumps({"image": PNG_B64, "prompt": "pick up the caf\u00e9 cup"})),
        (96, 72),
    ),
    (
        "json_utf8_bom",
        lambda: raw_json(b"\xef\xbb\xbf" + json.dumps(json_body()["json"]).encode()),
        (96, 72),
    ),
    (
        "json_charset_parameter",
        lambda: {
            "content": json.dumps(json_body()["json"]).encode(),
            "headers": {"content-type": "application/json; charset=utf-8"},
        },
        (96, 72),
    ),
    ("json_gripper_limits", lambda: json_body(max_opening_px=500.0, min_jaw_px=0.0), (96, 72)),
    (
        "query_string_junk_ignored",
        lambda: {**multipart(PNG), "params": {"top_k": "abc", "x": "\u0000"}},
        (96, 72),
    ),
]

# (id, request arguments, status, error code or None for "any code")
INVALID: list[tuple[str, Callable[[], dict[str, Any]], int, str | None]] = [
    (
        "truncated_jpeg",
        lambda: multipart(JPEG[: len(JPEG) // 2], content_type="image/jpeg"),
        400,
        "invalid_image",
    ),
    ("truncated_png", lambda: multipart(PNG[: len(PNG) // 2]), 400, "invalid_image"),
    ("truncated_png_header", lambda: multipart(PNG[:20]), 400, "invalid_image"),
    ("corrupt_png_crc", lambda: multipart(corrupt_png_crc()), 400, "invalid_image"),
    (
        "random_bytes",
        lambda: multipart(bytes(range(256)) * 8, content_type="image/jpeg"),
        400,
        "invalid_image",
    ),
    (
        "text_file_as_image",
        lambda: multipart(b"hello, I am not a picture\n" * 10, content_type="image/png"),
        400,
        "invalid_image",
    ),
    (
        "svg_image",
        lambda: multipart(
            b'<svg xmlns="http://www.w3.org/2000/svg" width="9" height="9"/>',
            content_type="image/svg+xml",
        ),
        400,
        "invalid_image",
    ),
    ("empty_image_file", lambda: multipart(b""), 400, "invalid_image"),
    (
        "gif_not_accepted",
        lambda: multipart(encode(rgb_image(), "GIF"), content_type="image/gif"),
        415,
        "unsupported_image_format",
    ),
    (
        "animated_gif_not_accepted",
        lambda: multipart(animated("GIF"), content_type="image/gif"),
        415,
        "unsupported_image_format",
    ),
    (
        "tiff_not_accepted",
        lambda: multipart(encode(rgb_image(), "TIFF"), content_type="image/tiff"),
        415,
        "unsupported_image_format",
    ),
    ("png_bomb_30000x30000", lambda: multipart(png_bomb()), 413, "image_too_large"),
    ("empty_body_no_content_type", lambda: {}, 415, "unsupported_media_type"),
    (
        "text_plain_body",
        lambda: {"content": b"pick up the mug", "headers": {"content-type": "text/plain"}},
        415,
        "unsupported_media_type",
    ),
    (
        "raw_png_body",
        lambda: {"content": PNG, "headers": {"content-type": "image/png"}},
        415,
        "unsupported_media_type",
    ),
    (
        "urlencoded_form",
        lambda: {"data": {"prompt": PROMPT, "image": PNG_B64}},
        415,
        "unsupported_media_type",
    ),
    (
        "multipart_without_boundary",
        lambda: {"content": PNG, "headers": {"content-type": "multipart/form-data"}},
        400,
        None,
    ),
    (
        "multipart_garbage_body",
        lambda: {
            "content": b"\x00\xff" * 100,
            "headers": {"content-type": "multipart/form-data; boundary=xyz"},
        },
        400,
        None,
    ),
    ("multipart_empty", lambda: raw_multipart([]), 422, "validation_error"),
    ("missing_image", lambda: multipart(None), 422, "validation_error"),
    ("missing_prompt", lambda: multipart(PNG, None), 422, "validation_error"),
    (
        "image_as_text_field",
        lambda: raw_multipart(
            [("image", None, None, PNG_B64.encode()), ("prompt", None, None, b"mug")]
        ),
        422,
        "validation_error",
    ),
    (
        "prompt_as_file_part",
        lambda: raw_multipart(
            [("image", "a.png", "image/png", PNG), ("prompt", "p.txt", "text/plain", b"mug")]
        ),
        422,
        "validation_error",
    ),
    (
        "duplicated_image_parts",
        lambda: raw_multipart(
            [
                ("image", "a.png", "image/png", PNG),
                ("image", "b.png", "image/png", PNG),
                ("prompt", None, None, b"mug"),
            ]
        ),
        422,
        "validation_error",
    ),
    (
        "prompt_and_prompts",
        lambda: multipart(PNG, fields={"prompts": '["mug"]'}),
        422,
        "validation_error",
    ),
    (
        "prompts_not_json",
        lambda: multipart(PNG, None, fields={"prompts": "[mug"}),
        422,
        "validation_error",
    ),
    ("empty_prompt", lambda: multipart(PNG, ""), 422, "validation_error"),
    ("whitespace_prompt", lambda: multipart(PNG, " \u3000 \u2003 "), 422, "validation_error"),
    ("prompt_nul_byte", lambda: multipart(PNG, "pick up\x00the mug"), 422, "validation_error"),
    (
        "prompt_escape_sequence",
        lambda: multipart(PNG, "pick up \x1b[31mred\x1b[0m"),
        422,
        "validation_error",
    ),
    ("prompt_257_chars", lambda: multipart(PNG, "a" * 257), 422, "validation_error"),
    ("prompt_100k_chars", lambda: multipart(PNG, "grasp " * 20_000), 422, "validation_error"),
    (
        "too_many_prompts_17",
        lambda: multipart(PNG, [f"object {i}" for i in range(17)]),
        422,
        "validation_error",
    ),
    ("top_k_huge", lambda: multipart(PNG, fields={"top_k": 10**12}), 422, "validation_error"),
    ("top_k_51", lambda: multipart(PNG, fields={"top_k": 51}), 422, "validation_error"),
    ("top_k_zero", lambda: multipart(PNG, fields={"top_k": 0}), 422, "validation_error"),
    ("top_k_negative", lambda: multipart(PNG, fields={"top_k": -3}), 422, "validation_error"),
    ("top_k_float", lambda: multipart(PNG, fields={"top_k": "2.5"}), 422, "validation_error"),
    ("top_k_word", lambda: multipart(PNG, fields={"top_k": "three"}), 422, "validation_error"),
    ("votes_zero", lambda: multipart(PNG, fields={"votes": 0}), 422, "validation_error"),
    ("votes_9", lambda: multipart(PNG, fields={"votes": 9}), 422, "validation_error"),
    ("votes_json_true", lambda: json_body(votes=True), 422, "validation_error"),
    ("votes_json_float", lambda: json_body(votes=2.5), 422, "validation_error"),
    (
        "top_k_5000_digits",
        lambda: multipart(PNG, fields={"top_k": "9" * 5000}),
        422,
        "validation_error",
    ),
    (
        "max_opening_negative",
        lambda: multipart(PNG, fields={"max_opening_px": -5}),
        422,
        "validation_error",
    ),
    (
        "max_opening_nan",
        lambda: multipart(PNG, fields={"max_opening_px": "nan"}),
        422,
        "validation_error",
    ),
    (
        "depth_without_intrinsics",
        lambda: raw_multipart(
            [
                ("image", "a.png", "image/png", PNG),
                ("prompt", None, None, b"mug"),
                (
                    "depth",
                    "d.png",
                    "image/png",
                    encode(Image.fromarray(grey_array().astype("uint16")), "PNG"),
                ),
            ]
        ),
        422,
        "validation_error",
    ),
    (
        "max_opening_m_without_depth",
        lambda: multipart(PNG, fields={"max_opening_m": 0.08}),
        422,
        "validation_error",
    ),
    ("json_malformed", lambda: raw_json('{"image": "abc", "prompt": '), 400, "invalid_json"),
    (
        "json_not_utf8",
        lambda: raw_json(b'{"image": "\xff\xfe", "prompt": "x"}'),
        400,
        "invalid_json",
    ),
    ("json_deeply_nested", lambda: raw_json("[" * 100_000 + "]" * 100_000), 400, "invalid_json"),
    (
        "json_integer_5000_digits",
        lambda: raw_json(
            '{"image": "IMAGE", "prompt": "x", "top_k": DIGITS}'.replace("IMAGE", PNG_B64).replace(
                "DIGITS", "9" * 5000
            )
        ),
        422,
        None,
    ),
    ("json_top_level_array", lambda: raw_json("[1, 2, 3]"), 422, "validation_error"),
    ("json_top_level_string", lambda: raw_json('"pick up the mug"'), 422, "validation_error"),
    ("json_null", lambda: raw_json("null"), 422, "validation_error"),
    ("json_empty_body", lambda: raw_json(b""), 400, "invalid_json"),
    ("json_missing_image", lambda: {"json": {"prompt": PROMPT}}, 422, "validation_error"),
    (
        "json_image_number",
        lambda: {"json": {"image": 12345, "prompt": PROMPT}},
        422,
        "validation_error",
    ),
    (
        "json_image_nested_junk",
        lambda: {"json": {"image": {"a": [{"b": [None, {}]}]}, "prompt": PROMPT}},
        422,
        "validation_error",
    ),
    ("json_prompt_number", lambda: json_body(prompt=42), 422, "validation_error"),
    ("json_prompt_list", lambda: json_body(prompt=["a", "b"]), 422, "validation_error"),
    (
        "json_prompts_string",
        lambda: {"json": {"image": PNG_B64, "prompts": "mug"}},
        422,
        "validation_error",
    ),
    (
        "json_prompts_empty",
        lambda: {"json": {"image": PNG_B64, "prompts": []}},
        422,
        "validation_error",
    ),
    (
        "json_prompts_numbers",
        lambda: {"json": {"image": PNG_B64, "prompts": [1, 2]}},
        422,
        "validation_error",
    ),
    (
        "json_prompt_lone_surrogate",
        lambda: raw_json('{"image": "IMAGE", "prompt": "mug \\ud800"}'.replace("IMAGE", PNG_B64)),
        422,
        "validation_error",
    ),
    (
        "json_key_lone_surrogate",
        lambda: raw_json(
            '{"image": "IMAGE", "prompt": "mug", "\\ud800": 1}'.replace("IMAGE", PNG_B64)
        ),
        422,
        "validation_error",
    ),
    ("json_unknown_field", lambda: json_body(colour="blue"), 422, "validation_error"),
    ("json_top_k_bool", lambda: json_body(top_k=True), 422, "validation_error"),
    ("json_top_k_float", lambda: json_body(top_k=2.5), 422, "validation_error"),
    ("json_top_k_list", lambda: json_body(top_k=[3]), 422, "validation_error"),
    (
        "json_top_k_nan",
        lambda: raw_json(
            '{"image": "IMAGE", "prompt": "x", "top_k": NaN}'.replace("IMAGE", PNG_B64)
        ),
        422,
        "validation_error",
    ),
    (
        "json_max_opening_infinity",
        lambda: raw_json(
            '{"image": "IMAGE", "prompt": "x", "max_opening_px": Infinity}'.replace(
                "IMAGE", PNG_B64
            )
        ),
        422,
        "validation_error",
    ),
    (
        "json_invalid_base64",
        lambda: {"json": {"image": "not base64 at all!!", "prompt": PROMPT}},
        400,
        "invalid_image",
    ),
    (
        "json_base64_of_text",
        lambda: {"json": {"image": base64.b64encode(b"just text").decode(), "prompt": PROMPT}},
        400,
        "invalid_image",
    ),
    ("json_empty_image", lambda: {"json": {"image": "", "prompt": PROMPT}}, 400, "invalid_image"),
    (
        "json_body_labelled_multipart",
        lambda: {
            "content": json.dumps(json_body()["json"]).encode(),
            "headers": {"content-type": "multipart/form-data; boundary=abc"},
        },
        400,
        None,
    ),
    (
        "multipart_body_labelled_json",
        lambda: {**multipart(PNG), "headers": JSON_HEADERS},
        400,
        "invalid_json",
    ),
]

# (id, method, path, status, code)
ROUTES = [
    ("get_grasp", "GET", "/grasp", 405, "method_not_allowed"),
    ("put_grasp", "PUT", "/grasp", 405, "method_not_allowed"),
    ("delete_grasp", "DELETE", "/grasp", 405, "method_not_allowed"),
    ("post_healthz", "POST", "/healthz", 405, "method_not_allowed"),
    ("unknown_route", "GET", "/does-not-exist", 404, "not_found"),
    ("unknown_nested_route", "POST", "/grasp/nothing/here", 404, "not_found"),
    ("very_long_unknown_path", "GET", "/" + "a" * 4000, 404, "not_found"),
]


@pytest.mark.parametrize(("arguments", "size"), [pytest.param(b, s, id=i) for i, b, s in VALID])
def test_odd_but_valid_input_is_answered(
    http: httpx.Client, arguments: Callable[[], dict[str, Any]], size: tuple[int, int]
) -> None:
    response = http.post("/grasp", **arguments())
    assert response.status_code == 200, response.text[:500]
    assert_grasp_answer(response.json(), *size)
    assert http.get("/healthz").status_code == 200


@pytest.mark.parametrize(
    ("arguments", "status", "code"), [pytest.param(b, s, c, id=i) for i, b, s, c in INVALID]
)
def test_bad_input_gets_its_4xx_in_the_error_shape(
    http: httpx.Client, arguments: Callable[[], dict[str, Any]], status: int, code: str | None
) -> None:
    assert_error_shape(http.post("/grasp", **arguments()), status, code)
    assert http.get("/healthz").status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "status", "code"), [pytest.param(*r[1:], id=r[0]) for r in ROUTES]
)
def test_wrong_method_and_unknown_route(
    http: httpx.Client, method: str, path: str, status: int, code: str
) -> None:
    assert_error_shape(http.request(method, path), status, code)


EQUIVALENT = [
    (
        "palette_png",
        lambda: encode(rgb_image().quantize(16), "PNG"),
        lambda: encode(rgb_image().quantize(16).convert("RGB"), "PNG"),
    ),
    ("opaque_rgba_png", lambda: encode(rgb_image().convert("RGBA"), "PNG"), lambda: PNG),
    ("16bit_grey_png", png_16bit_grey, lambda: encode(Image.fromarray(grey_array()), "PNG")),
    ("exif_rotated_png", lambda: exif_rotated(rgb_image(), "PNG"), lambda: PNG),
]


@pytest.mark.parametrize(
    ("variant", "reference"), [pytest.param(v, r, id=i) for i, v, r in EQUIVALENT]
)
def test_equivalent_encodings_give_the_same_grasps(
    http: httpx.Client, variant: Callable[[], bytes], reference: Callable[[], bytes]
) -> None:
    """The same displayed pixels in another encoding must give the same answer: a service
    that clips 16-bit values or ignores EXIF orientation answers about a different picture."""
    answers = [
        http.post("/grasp", **multipart(data(), fields={"top_k": 5}))
        for data in (variant, reference)
    ]
    assert [a.status_code for a in answers] == [200, 200], [a.text[:300] for a in answers]
    first, second = (a.json() for a in answers)
    assert first["image"] == second["image"]
    assert first["presence"] == pytest.approx(second["presence"], abs=1e-6)
    assert grasp_rows(first), "no grasps to compare"
    np.testing.assert_allclose(grasp_rows(first), grasp_rows(second), atol=1e-4)


CONNECTION_BREAKERS = {
    "deeply_nested_json": lambda: raw_json("[" * 100_000 + "]" * 100_000),
    "json_integer_5000_digits": lambda: raw_json('{"top_k": ' + "9" * 5000 + "}"),
    "extreme_aspect_9000x10": lambda: multipart(encode(rgb_image(9000, 10), "PNG")),
    "png_bomb": lambda: multipart(png_bomb()),
}


@pytest.mark.parametrize(
    "arguments", list(CONNECTION_BREAKERS.values()), ids=list(CONNECTION_BREAKERS)
)
def test_keep_alive_connection_survives_any_answer(
    server: LiveServer, arguments: Callable[[], dict[str, Any]]
) -> None:
    """Whatever the answer to a nasty request, the client's connection must stay usable: a
    server that drops it after an unexpected error makes the *next* request fail."""
    transport = httpx.HTTPTransport(retries=0)
    with httpx.Client(base_url=server.base_url, transport=transport, timeout=30.0) as http:
        first = http.post("/grasp", **arguments())
        try:
            follow_up: int | str = http.post("/grasp", **multipart(PNG)).status_code
        except httpx.TransportError as error:
            follow_up = repr(error)
    assert (first.status_code < 500, follow_up) == (True, 200), first.text[:300]


def test_server_still_answers_after_every_case(http: httpx.Client, server: LiveServer) -> None:
    response = http.post("/grasp", **multipart(JPEG, content_type="image/jpeg"))
    assert response.status_code == 200
    assert_grasp_answer(response.json(), 96, 72)
    assert server.process.poll() is None
