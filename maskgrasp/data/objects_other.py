"""Builders of tools, stationery, boxes, balls and other categories (see objects_kitchen).

Run ``python -m maskgrasp.data.categories`` to list every category with its parts.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from maskgrasp.data.shapes import (
    HALF_PI,
    ObjectModel,
    ellipse,
    rect,
    ring_arc,
    rounded_rect,
    trapezoid,
)


def pen(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("pen")
    length, width = rng.uniform(66, 80), rng.uniform(7, 9)
    model.add(rect(0, 0, length, width))
    model.add(
        np.array([[length / 2, -width / 2], [length / 2, width / 2], [length / 2 + 9, 0]]), "metal"
    )
    model.add(rect(-length / 2 + 12, -width / 2 - 1.5, 18, 3), "accent")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 3, width)
    return model


def marker(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("marker")
    length, width = rng.uniform(60, 72), rng.uniform(12, 15)
    model.add(rounded_rect(0, 0, length, width, 3), "light", "body")
    model.add(rounded_rect(length / 2 - 10, 0, 22, width + 2, 3), "main", "cap")
    model.add(rect(-length / 2 + 2, 0, 4, width), "main", "body")
    model.grasps_along((-length / 2, 0), (length / 2 - 22, 0), 2, width, "body")
    model.grasp_across(length / 2 - 10, 0, HALF_PI, width + 2, "cap")
    return model


def pencil(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("pencil")
    length, width = rng.uniform(70, 86), rng.uniform(7, 9)
    model.add(rect(0, 0, length, width))
    model.add(rect(0, 0, length, width / 3), "light")
    cone = np.array([[length / 2, -width / 2], [length / 2, width / 2], [length / 2 + 12, 0]])
    model.add(cone, "wood")
    model.add(
        np.array([[length / 2 + 8, -1.4], [length / 2 + 8, 1.4], [length / 2 + 12, 0]]), "graphite"
    )
    model.add(rect(-length / 2 - 3, 0, 6, width), "metal")
    model.add(rounded_rect(-length / 2 - 9, 0, 7, width, 2), "accent")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 3, width)
    return model


def toothbrush(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("toothbrush")
    length, width = rng.uniform(64, 78), rng.uniform(8, 10)
    model.add(rounded_rect(0, 0, length, width, 4), "main", "handle")
    model.add(rounded_rect(-length / 2 - 10, 0, 22, 11, 4), "main", "head")
    model.add(rect(-length / 2 - 10, 0, 16, 8), "light", "head")
    model.grasps_along((-length * 0.2, 0), (length / 2, 0), 2, width, "handle")
    return model


def screwdriver(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("screwdriver")
    handle_l, handle_w = rng.uniform(36, 44), rng.uniform(14, 18)
    shaft_l = rng.uniform(40, 52)
    model.add(rounded_rect(handle_l / 2, 0, handle_l, handle_w, 5), "main", "handle")
    model.add(rect(handle_l * 0.6, 0, handle_l * 0.5, handle_w * 0.35), "accent", "handle")
    model.add(rect(-shaft_l / 2, 0, shaft_l, 4.5), "metal", "shaft")
    model.grasps_along((0, 0), (handle_l, 0), 2, handle_w, "handle")
    return model


def hammer(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("hammer")
    length, width = rng.uniform(76, 92), rng.uniform(9, 12)
    head_l, head_w = rng.uniform(42, 52), rng.uniform(14, 18)
    model.add(rounded_rect(0, 0, length, width, 3), "wood", "handle")
    model.add(rounded_rect(length * 0.25, 0, length * 0.45, width + 2, 4), "main", "handle")
    model.add(rect(-length / 2 - head_w / 2 + 2, 0, head_w, head_l), "metal", "head")
    model.grasps_along((0, 0), (length / 2, 0), 2, width + 2, "handle")
    model.grasp_across(-length / 2 - head_w / 2 + 2, head_l * 0.3, 0.0, head_w, "head")
    return model


def wrench(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("wrench")
    length, width = rng.uniform(70, 86), rng.uniform(10, 12)
    model.add(rounded_rect(0, 0, length, width, 4), "metal", "handle")
    model.add(ring_arc(-length / 2 - 6, 0, 14, 6, 40, 320), "metal", "head")
    model.add(ellipse(length / 2 + 4, 0, 11, 11), "metal", "head")
    model.add(ellipse(length / 2 + 4, 0, 5, 5), "metal", "head", hole=True)
    model.grasps_along((-length * 0.3, 0), (length * 0.3, 0), 2, width, "handle")
    return model


def scissors(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("scissors")
    blade_l, ring_r = rng.uniform(44, 56), rng.uniform(10, 13)
    for side in (-1, 1):
        blade = np.array([[0, -side * 1.5], [0, side * 7.0], [-blade_l, side * 0.5]])
        model.add(blade, "metal", "blade")
        centre_y = side * (ring_r + 1)
        model.add(rect(ring_r * 0.7, side * 4, ring_r * 1.6, 5, -side * 0.4), "main", "handle")
        model.add(ellipse(ring_r * 1.8, centre_y, ring_r, ring_r), "main", "handle")
        model.add(
            ellipse(ring_r * 1.8, centre_y, ring_r - 4, ring_r - 4), "main", "handle", hole=True
        )
        # Pinch the outer wall of each finger ring.
        model.grasp_across(ring_r * 1.8, side * (2 * ring_r - 1), HALF_PI, 4, "handle")
    model.grasp_across(-blade_l * 0.25, 0, HALF_PI, 12, "blade")
    return model


def key(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("key")
    bow_r, shaft_l = rng.uniform(11, 14), rng.uniform(30, 40)
    model.add(ellipse(0, 0, bow_r, bow_r), "main", "head")
    model.add(ellipse(-bow_r * 0.4, 0, 3, 3), "main", "head", hole=True)
    model.add(rect(bow_r + shaft_l / 2 - 2, 0, shaft_l, 6), "main", "blade")
    for offset in (0.45, 0.65, 0.85):
        model.add(rect(bow_r + shaft_l * offset, 4, 4, 5), "main", "blade")
    model.grasp_across(0, 0, HALF_PI, 2 * bow_r, "head")
    model.grasp_across(bow_r * 0.2, 0, 0.0, 2 * bow_r * 0.9, "head")
    return model


def _block(
    rng: np.random.Generator,
    name: str,
    length: tuple[float, float],
    width: tuple[float, float],
    detail: Callable[[ObjectModel, float, float], None],
) -> ObjectModel:
    model = ObjectModel(name)
    block_l, block_w = rng.uniform(*length), rng.uniform(*width)
    model.add(rounded_rect(0, 0, block_l, block_w, 3))
    detail(model, block_l, block_w)
    model.grasps_along((-block_l / 2, 0), (block_l / 2, 0), 2, block_w)
    return model


def box(rng: np.random.Generator) -> ObjectModel:
    return _block(rng, "box", (54, 84), (34, 56), lambda m, L, W: m.add(rect(0, 0, L, 6), "accent"))


def book(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, length: float, width: float) -> None:
        model.add(rect(-length / 2 + 5, 0, 10, width), "accent")
        model.add(rect(8, 0, length * 0.5, width * 0.35), "light")

    return _block(rng, "book", (66, 84), (44, 56), detail)


def phone(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, length: float, width: float) -> None:
        model.add(rounded_rect(0, 0, length - 10, width - 6, 2), "dark")

    return _block(rng, "phone", (64, 76), (32, 38), detail)


def remote(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, length: float, width: float) -> None:
        for index in range(5):
            model.add(ellipse(-length / 2 + 12 + index * 9, 0, 2.8, 2.8), "accent")

    model = _block(rng, "remote", (70, 86), (18, 23), detail)
    return model


def sponge(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, length: float, width: float) -> None:
        model.add(rect(0, -width / 2 + 4, length, 8), "leaf")

    return _block(rng, "sponge", (44, 58), (26, 34), detail)


def _round(
    rng: np.random.Generator,
    name: str,
    radius: tuple[float, float],
    detail: Callable[[ObjectModel, float], None],
    grasp_count: int = 2,
) -> ObjectModel:
    model = ObjectModel(name, round_shading=True)
    r = rng.uniform(*radius)
    model.add(ellipse(0, 0, r, r))
    detail(model, r)
    first = rng.uniform(0, math.pi)
    for index in range(grasp_count):
        model.grasp_across(0, 0, first + index * math.pi / grasp_count, 2 * r)
    return model


def ball(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, r: float) -> None:
        model.add(ring_arc(-r * 1.6, 0, r * 1.25, r * 1.05, -38, 38), "light")

    return _round(rng, "ball", (17, 26), detail)


def apple(rng: np.random.Generator) -> ObjectModel:
    def detail(model: ObjectModel, r: float) -> None:
        model.add(ellipse(0, -r * 0.35, r * 0.95, r * 0.75), "main")
        model.add(rect(1, -r * 1.05, 3, r * 0.45, 0.2), "wood", "stem")
        model.add(ellipse(r * 0.28, -r * 1.05, r * 0.3, r * 0.12, -0.5), "leaf", "stem")

    return _round(rng, "apple", (19, 25), detail)


def orange(rng: np.random.Generator) -> ObjectModel:
    return _round(
        rng, "orange", (20, 27), lambda m, r: m.add(ellipse(r * 0.15, -r * 0.2, 2, 2), "leaf")
    )


def lemon(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("lemon", round_shading=True)
    long_r, short_r = rng.uniform(24, 30), rng.uniform(16, 20)
    model.add(ellipse(0, 0, long_r, short_r))
    model.add(ellipse(long_r, 0, 4, 3), "main")
    model.add(ellipse(-long_r, 0, 4, 3), "main")
    model.grasp_across(0, 0, HALF_PI, 2 * short_r)
    model.grasp_across(long_r * 0.4, 0, HALF_PI, 2 * short_r * 0.9)
    return model


def flashlight(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("flashlight")
    length, width = rng.uniform(56, 70), rng.uniform(15, 19)
    model.add(rounded_rect(0, 0, length, width, 4), "main", "body")
    model.add(trapezoid(length / 2 + 8, 0, 16, width, width * 1.6), "main", "head")
    model.add(rect(length / 2 + 17, 0, 3, width * 1.6), "light", "head")
    model.add(rect(-length * 0.1, 0, 8, width), "dark", "body")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width, "body")
    return model


def comb(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("comb")
    length, spine = rng.uniform(66, 80), rng.uniform(8, 10)
    model.add(rect(0, -spine / 2, length, spine), "main", "spine")
    teeth = int(length // 5)
    for index in range(teeth):
        x = -length / 2 + 2.5 + index * (length - 5) / (teeth - 1)
        model.add(rect(x, 6, 2.5, 12), "main", "teeth")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, spine + 12)
    return model


def sunglasses(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("sunglasses")
    lens_w, lens_h = rng.uniform(18, 22), rng.uniform(13, 16)
    gap = rng.uniform(8, 12)
    for side in (-1, 1):
        centre = side * (gap / 2 + lens_w)
        model.add(ellipse(centre, 0, lens_w + 2, lens_h + 2), "main", "frame")
        model.add(ellipse(centre, 0, lens_w, lens_h), "dark", "lens")
    model.add(rect(0, -lens_h * 0.4, gap + 6, 4), "main", "bridge")
    model.grasp_across(0, -lens_h * 0.4, HALF_PI, 4, "bridge")
    model.grasp_across(-(gap / 2 + lens_w), 0, HALF_PI, 2 * lens_h + 4)
    return model
