"""Tests of service.draw and of ``POST /grasp/visualize``, which serves its pictures.

Checks pixels of real rendered images (and their PNG round trip), then the route on a real
uvicorn server with the tiny exported model of tests/conftest.py. Run with
``pytest tests/test_draw.py``.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image, ImageDraw

from maskgrasp.geometry import FRAME, Letterbox, corners
from service.draw import (
    BEST_JAW,
    BEST_OPENING,
    HEAT_ANCHORS,
    OTHER_JAW,
    OTHER_OPENING,
    attention_on_image,
    draw_grasps,
    heat_colours,
    overlay_attention,
    to_png,
)
from tests.conftest import LiveServer, start_server

GREY = (128, 128, 128)


def _colours_near(image: Image.Image, point: np.ndarray) -> set[tuple[int, int, int]]:
    """Colours within one pixel of `point`: a thin slanted line may miss its exact pixel."""
    pixels = np.asarray(image)
    column, row = int(round(point[0])), int(round(point[1]))
    patch = pixels[row - 1 : row + 2, column - 1 : column + 2].reshape(-1, 3)  # (9, 3)
    return {(int(r), int(g), int(b)) for r, g, b in patch}


def test_jaws_and_opening_edges_have_distinct_colours_and_best_is_highlighted() -> None:
    image = Image.new("RGB", (320, 240), GREY)
    grasps = np.array(
        [[100.0, 120.0, 80.0, 30.0, math.radians(20)], [240.0, 100.0, 60.0, 24.0, -0.8]]
    )
    drawn = draw_grasps(image, grasps)
    assert drawn.size == image.size and image.getpixel((100, 120)) == GREY  # input untouched
    for rank, (jaw_colour, opening_colour) in enumerate(
        [(BEST_JAW, BEST_OPENING), (OTHER_JAW, OTHER_OPENING)]
    ):
        box = corners(grasps[rank])[0]
        # Midpoints of the jaw edges 1→2 and 3→0, and of the opening edges 0→1 and 2→3.
        assert jaw_colour in _colours_near(drawn, (box[1] + box[2]) / 2)
        assert jaw_colour in _colours_near(drawn, (box[3] + box[0]) / 2)
        assert opening_colour in _colours_near(drawn, (box[0] + box[1]) / 2)
        assert opening_colour in _colours_near(drawn, (box[2] + box[3]) / 2)
    assert len({BEST_JAW, BEST_OPENING, OTHER_JAW, OTHER_OPENING}) == 4


def test_rank_labels_are_drawn_at_centres() -> None:
    image = Image.new("RGB", (200, 200), GREY)
    drawn = np.asarray(draw_grasps(image, [[60.0, 60.0, 70.0, 40.0, 0.0]]))
    patch = drawn[52:68, 52:68]  # (16, 16, 3) around the centre
    # A black label box with white text where the inside was grey.
    assert (patch.sum(axis=-1) == 0).sum() > 20 and (patch.min(axis=-1) > 200).sum() > 3


def test_best_rank_stays_on_top_where_rectangles_overlap() -> None:
    image = Image.new("RGB", (200, 200), GREY)
    same_place = [[100.0, 100.0, 80.0, 30.0, 0.0]] * 2
    drawn = draw_grasps(image, same_place)
    box = corners(same_place[0])[0]
    near_jaw = _colours_near(drawn, (box[1] + box[2]) / 2)
    assert BEST_JAW in near_jaw and OTHER_JAW not in near_jaw


def test_empty_and_limited_grasp_lists() -> None:
    image = Image.new("RGB", (64, 48), GREY)
    assert np.array_equal(np.asarray(draw_grasps(image, np.zeros((0, 5)))), np.asarray(image))
    grasps = [[20.0, 20.0, 20.0, 8.0, 0.0], [44.0, 30.0, 16.0, 8.0, 0.0]]
    only_best = np.asarray(draw_grasps(image, grasps, max_drawn=1))
    assert (only_best[26:34, 36:52] == GREY).all()


def test_heat_colours_are_dark_to_bright_and_clipped() -> None:
    colours = heat_colours(np.linspace(0, 1, 50)).astype(np.int64)
    brightness = colours.sum(axis=-1)
    assert np.all(np.diff(brightness) >= 0)
    assert colours[0].tolist() == HEAT_ANCHORS[0].tolist()
    assert colours[-1].tolist() == HEAT_ANCHORS[-1].tolist()
    assert heat_colours([-3.0, np.nan, 7.0]).tolist() == heat_colours([0.0, 0.0, 1.0]).tolist()


def test_attention_is_mapped_through_the_letterbox() -> None:
    # 400x200 image in a 224 square: scaled to 224x112, padded 56 rows top and bottom. An
    # attention grid hot only in its right half of the content rows must land on the image's
    # right half, over its full height, with nothing taken from the padding.
    letterbox = Letterbox.fit(400, 200, 224)
    assert (letterbox.pad_x, letterbox.pad_y) == (0, 56)
    grid = np.zeros((28, 28), dtype=np.float32)  # (Hf, Wf), 8 model pixels per cell
    grid[7:21, 14:] = 1.0  # content rows are 56..168 → cells 7..21
    mapped = attention_on_image(grid, letterbox)
    assert mapped.shape == (200, 400)
    assert mapped[20:180, 230:].min() > 0.99
    assert mapped[20:180, :170].max() < 0.01


def test_attention_of_a_frame_fit_covers_the_whole_frame() -> None:
    # A 640x480 frame fitted as a frame: input 320 x 224, the picture 299 x 224 at x 10..309.
    # A grid hot in the input's right quarter lands on the frame's right quarter.
    letterbox = Letterbox.fit(640, 480, 224, FRAME)
    grid = np.zeros((56, 80), dtype=np.float32)  # (Hf, Wf) at stride 4
    grid[:, 60:] = 1.0  # input x >= 240 → frame x >= (240 - 10) / (224 / 480) ≈ 493
    mapped = attention_on_image(grid, letterbox)
    assert mapped.shape == (480, 640)
    assert mapped[:, 510:].min() > 0.99
    assert mapped[:, :470].max() < 0.01


def test_overlay_brightens_where_attention_is_high() -> None:
    image = Image.new("RGB", (160, 120), GREY)
    letterbox = Letterbox.fit(160, 120, 224)
    rows, columns = np.mgrid[0:14, 0:14]  # (Hf, Wf) each
    grid = np.exp(-((columns - 4.0) ** 2 + (rows - 7.0) ** 2) / 2.0)
    overlaid = np.asarray(overlay_attention(image, grid, letterbox)).astype(np.int64)
    hot_column = round((4.5 * 16 - letterbox.pad_x) / letterbox.scale)
    hot_row = round((7.5 * 16 - letterbox.pad_y) / letterbox.scale)
    hot = overlaid[hot_row, hot_column].sum()
    cold = overlaid[hot_row, 150].sum()
    assert hot > 3 * 128 + 100 and cold < 3 * 128


def test_overlay_rejects_mismatched_letterbox_and_bad_shapes() -> None:
    image = Image.new("RGB", (100, 80), GREY)
    try:
        overlay_attention(image, np.ones((7, 7)), Letterbox.fit(80, 100, 224))
    except ValueError as error:
        assert "letterbox" in str(error)
    else:
        raise AssertionError("a letterbox for another size was accepted")
    try:
        attention_on_image(np.ones((2, 7, 7)), Letterbox.fit(100, 80, 224))
    except ValueError as error:
        assert "attention" in str(error)
    else:
        raise AssertionError("a batch of attention maps was accepted")


def test_png_round_trip_with_caption() -> None:
    image = Image.new("RGB", (120, 90), GREY)
    drawn = draw_grasps(image, [[60.0, 45.0, 40.0, 12.0, 0.3]], caption="grab the red cup")
    decoded = Image.open(io.BytesIO(to_png(drawn)))
    assert decoded.format == "PNG" and decoded.size == (120, 90)
    assert np.array_equal(np.asarray(decoded.convert("RGB")), np.asarray(drawn))
    assert (np.asarray(drawn)[2:10, 2:40].sum(axis=-1) == 0).any()  # caption bar


# --- POST /grasp/visualize on a real server --------------------------------------------------


@pytest.fixture(scope="module")
def visualize_server(
    tiny_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    # Presence threshold 0 so that the random tiny model always offers grasps to draw.
    with start_server(
        tiny_model_dir,
        env={"MASKGRASP_PRESENCE_THRESHOLD": "0"},
        log_dir=tmp_path_factory.mktemp("visualize_logs"),
    ) as server:
        yield server


def _scene_png() -> bytes:
    image = Image.new("RGB", (240, 180), (190, 170, 140))
    ImageDraw.Draw(image).ellipse((40, 40, 120, 120), fill=(200, 30, 30))
    return to_png(image)


def _multipart(png: bytes, **fields: str) -> dict[str, Any]:
    return {"files": {"image": ("scene.png", png, "image/png")}, "data": fields}


def test_visualize_draws_the_grasps_that_grasp_returns(visualize_server: LiveServer) -> None:
    png = _scene_png()
    with visualize_server.client() as client:
        answer = client.post("/grasp", **_multipart(png, prompt="the red ball", top_k="3"))
        picture = client.post(
            "/grasp/visualize", **_multipart(png, prompt="the red ball", top_k="3")
        )
    assert answer.status_code == 200 and picture.status_code == 200, picture.text
    assert picture.headers["content-type"] == "image/png"
    grasps = answer.json()["grasps"]
    assert len(grasps) >= 1 and picture.headers["x-grasp-count"] == str(len(grasps))
    drawn = Image.open(io.BytesIO(picture.content)).convert("RGB")
    assert drawn.size == (240, 180)
    box = np.array(grasps[0]["corners"])
    jaw_midpoints = [(box[1] + box[2]) / 2, (box[3] + box[0]) / 2]
    visible = [point for point in jaw_midpoints if 1 <= point[0] < 239 and 1 <= point[1] < 179]
    assert visible, f"rank 1's jaws are both outside the picture: {box.tolist()}"
    for midpoint in visible:
        assert BEST_JAW in _colours_near(drawn, midpoint)


def test_visualize_attention_overlays_a_heat_map(visualize_server: LiveServer) -> None:
    png = _scene_png()
    original = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int64)
    with visualize_server.client() as client:
        plain = client.post("/grasp/visualize", **_multipart(png, prompt="the red ball"))
        by_query = client.post(
            "/grasp/visualize?attention=true", **_multipart(png, prompt="the red ball")
        )
        by_field = client.post(
            "/grasp/visualize", **_multipart(png, prompt="the red ball", attention="true")
        )
    for response in (plain, by_query, by_field):
        assert response.status_code == 200, response.text
    plain_pixels = np.asarray(Image.open(io.BytesIO(plain.content)).convert("RGB"))
    heat_pixels = np.asarray(Image.open(io.BytesIO(by_query.content)).convert("RGB"))
    assert by_query.content == by_field.content
    # Away from the caption and rectangles the plain picture is the photo itself; the heat map
    # tints most of the image.
    unchanged_plain = (plain_pixels.astype(np.int64) == original).all(axis=-1)
    changed_heat = (heat_pixels.astype(np.int64) != original).any(axis=-1)
    assert unchanged_plain.mean() > 0.5
    assert changed_heat[unchanged_plain].mean() > 0.9


def test_visualize_accepts_json_and_refuses_bad_options(visualize_server: LiveServer) -> None:
    png = _scene_png()
    body = {"image": base64.b64encode(png).decode("ascii"), "prompt": "the red ball"}
    with visualize_server.client() as client:
        json_picture = client.post("/grasp/visualize", json=body)
        several = client.post(
            "/grasp/visualize", json={**body, "prompt": None, "prompts": ["a", "b"]}
        )
        bad_flag = client.post("/grasp/visualize", **_multipart(png, prompt="x", attention="maybe"))
        bad_query = client.post("/grasp/visualize?attention=perhaps", json=body)
        no_prompt = client.post("/grasp/visualize", **_multipart(png))
    assert json_picture.status_code == 200 and json_picture.content.startswith(b"\x89PNG")
    for response in (several, bad_flag, bad_query, no_prompt):
        assert response.status_code == 422, response.text
        assert set(response.json()["error"]) == {"code", "message"}


def test_visualize_is_documented_as_png(visualize_server: LiveServer) -> None:
    with visualize_server.client() as client:
        spec = client.get("/openapi.json").json()
    operation = spec["paths"]["/grasp/visualize"]["post"]
    assert "image/png" in operation["responses"]["200"]["content"]
    form = operation["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert {"image", "prompt", "attention", "depth"} <= set(form["properties"])
    assert {"413", "415", "422", "503"} <= set(operation["responses"])
