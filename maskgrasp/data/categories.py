"""The 40 procedural object categories of the synthetic benchmark and their Seen/Unseen split.

Each category has a builder that draws one random instance in its own frame (see
maskgrasp.data.shapes) with category-specific geometry, named parts where the category has
them ("handle", "neck", "rim", ...) and antipodal grasps across the narrow dimension of the
material the fingers close on. Look-alike groups (pen/marker/pencil, fork/spoon/ladle,
mug/cup/teapot, ball/orange/apple, ...) straddle the split so that Unseen is hard.

The split is fixed (not drawn per seed): changing it changes the benchmark, so it is part of
GENERATOR_VERSION in maskgrasp.data.synth. Run ``python -m maskgrasp.data.categories`` to list
the categories, their parts and split.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maskgrasp.data.shapes import (
    HALF_PI,
    ObjectModel,
    crescent,
    ellipse,
    rect,
    ring_arc,
    rounded_rect,
    trapezoid,
)

Builder = Callable[[np.random.Generator], ObjectModel]

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (200, 40, 40),
    "orange": (235, 130, 30),
    "yellow": (235, 205, 50),
    "green": (60, 160, 70),
    "blue": (50, 90, 200),
    "purple": (130, 60, 170),
    "pink": (235, 130, 170),
    "white": (235, 235, 230),
    "black": (40, 40, 45),
    "brown": (130, 80, 45),
    "grey": (135, 135, 140),
}
# Fixed tones an instance may use besides its main colour.
TONES: dict[str, tuple[int, int, int]] = {
    "metal": (190, 195, 200),
    "dark": (45, 45, 50),
    "wood": (165, 115, 70),
    "light": (240, 240, 235),
    "leaf": (60, 140, 50),
    "graphite": (70, 70, 75),
    "flame": (250, 190, 60),
}
BRIGHT = ("red", "orange", "yellow", "green", "blue", "purple", "pink")
ANY_COLOUR = (*BRIGHT, "white", "black", "grey")


def _stick_tool(
    rng: np.random.Generator, name: str, head: Callable[[ObjectModel, float, float], None]
) -> ObjectModel:
    """Long-handled utensils: a handle along +x ... head drawn by `head` at the -x end."""
    model = ObjectModel(name)
    length, thickness = rng.uniform(50, 66), rng.uniform(7, 10)
    model.add(rounded_rect(length / 2, 0, length, thickness, thickness / 2), "main", "handle")
    model.grasps_along((length * 0.3, 0), (length * 0.9, 0), 2, thickness, "handle")
    head(model, 0.0, thickness)
    return model


def mug(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("mug")
    width, height = rng.uniform(40, 52), rng.uniform(46, 58)
    outer = rng.uniform(0.28, 0.34) * height
    inner = outer - rng.uniform(7, 9)
    model.add(ring_arc(width / 2 - 2, 0, outer, inner, -75, 75), "main", "handle")
    model.add(rect(0, 0, width, height), "main", "body")
    model.add(rect(0, -height / 2 + 3, width, 6), "accent", "body")
    middle = (outer + inner) / 2
    model.grasp_across(width / 2 - 2 + middle, 0, 0.0, outer - inner, "handle")
    for theta in (-50.0, 50.0):
        t = math.radians(theta)
        x, y = width / 2 - 2 + middle * math.cos(t), middle * math.sin(t)
        model.grasp_across(x, y, -t, outer - inner, "handle")
    model.grasp_across(0, -height * 0.4, 0.0, width, "body")
    return model


def cup(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("cup")
    height, top, bottom = rng.uniform(44, 58), rng.uniform(42, 52), rng.uniform(30, 38)
    model.add(trapezoid(0, 0, height, top, bottom, angle=-HALF_PI))
    model.add(rect(0, -height / 2 + 3, top, 6), "accent")
    for y in (-height * 0.3, height * 0.15):
        across = top + (bottom - top) * (y / height + 0.5)
        model.grasp_across(0, y, 0.0, across)
    return model


def wine_glass(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("wine glass")
    bowl_r, stem = rng.uniform(16, 21), rng.uniform(26, 34)
    model.add(ellipse(0, 0, stem / 2 + 2, 3, 0), "light", "foot")
    model.add(rect(0, -stem / 2, 5, stem, 0), "light", "stem")
    model.add(ellipse(0, -stem - bowl_r * 0.8, bowl_r, bowl_r * 1.1, 0, 0, 180), "main", "bowl")
    model.add(ellipse(0, -stem - bowl_r * 0.8, bowl_r, 4, 0), "main", "bowl")
    model.grasp_across(0, -stem * 0.45, 0.0, 5, "stem")
    model.grasp_across(0, -stem * 0.75, 0.0, 5, "stem")
    model.grasp_across(0, -stem - bowl_r * 0.3, 0.0, 2 * bowl_r * 0.95, "bowl")
    return model


def bottle(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("bottle")
    length, width = rng.uniform(60, 80), rng.uniform(24, 32)
    neck_l, neck_w = rng.uniform(16, 22), rng.uniform(10, 13)
    model.add(rounded_rect(0, 0, length, width, 5), "main", "body")
    model.add(trapezoid(length / 2 + 6, 0, 12, width, neck_w), "main", "body")
    model.add(rect(length / 2 + 12 + neck_l / 2, 0, neck_l, neck_w), "main", "neck")
    model.add(rect(length / 2 + 12 + neck_l + 4, 0, 8, neck_w + 2), "accent", "neck")
    model.add(rect(-length * 0.1, 0, length * 0.45, width, 0), "light", "body")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width, "body")
    model.grasp_across(length / 2 + 12 + neck_l / 2, 0, HALF_PI, neck_w, "neck")
    return model


def can(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("can")
    length, width = rng.uniform(44, 56), rng.uniform(30, 36)
    model.add(rounded_rect(0, 0, length, width, 3))
    model.add(rect(-length / 2 + 2.5, 0, 5, width), "metal")
    model.add(rect(length / 2 - 2.5, 0, 5, width), "metal")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width)
    return model


def knife(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("knife")
    handle_l, handle_w = rng.uniform(36, 46), rng.uniform(9, 12)
    blade_l, blade_w = rng.uniform(50, 66), rng.uniform(12, 16)
    model.add(rounded_rect(handle_l / 2, 0, handle_l, handle_w, 4), "main", "handle")
    blade = np.array([[0, -blade_w / 2], [0, blade_w / 2], [-blade_l, 1], [-blade_l * 0.85, -3]])
    model.add(blade - [1, 0], "metal", "blade")
    model.grasps_along((handle_l * 0.1, 0), (handle_l * 0.95, 0), 2, handle_w, "handle")
    return model


def _fork_head(model: ObjectModel, x: float, thickness: float) -> None:
    model.add(rect(x - 8, 0, 16, thickness * 0.8), "metal", "head")
    model.add(rect(x - 20, 0, 10, 20), "metal", "head")
    for offset in (-7.5, -2.5, 2.5, 7.5):
        model.add(rect(x - 33, offset, 18, 3), "metal", "head")


def _spoon_head(model: ObjectModel, x: float, thickness: float) -> None:
    model.add(rect(x - 6, 0, 12, thickness * 0.7), "metal", "head")
    model.add(ellipse(x - 22, 0, 14, 9.5), "metal", "head")


def _ladle_head(model: ObjectModel, x: float, thickness: float) -> None:
    model.add(rect(x - 8, 0, 16, thickness * 0.7), "metal", "head")
    model.add(ellipse(x - 32, 0, 19, 19), "metal", "head")
    model.add(ellipse(x - 32, 0, 13, 13), "dark", "head")


def _spatula_head(model: ObjectModel, x: float, thickness: float) -> None:
    model.add(rect(x - 16, 0, 34, 28), "accent", "head")
    for offset in (-7, 0, 7):
        model.add(rect(x - 17, offset, 22, 2.5), "dark", "head")


def fork(rng: np.random.Generator) -> ObjectModel:
    return _stick_tool(rng, "fork", _fork_head)


def spoon(rng: np.random.Generator) -> ObjectModel:
    return _stick_tool(rng, "spoon", _spoon_head)


def ladle(rng: np.random.Generator) -> ObjectModel:
    model = _stick_tool(rng, "ladle", _ladle_head)
    return model


def spatula(rng: np.random.Generator) -> ObjectModel:
    return _stick_tool(rng, "spatula", _spatula_head)


def banana(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("banana")
    radius, thickness = rng.uniform(50, 66), rng.uniform(17, 22)
    span = rng.uniform(95, 120)
    start = 90 - span / 2
    model.add(crescent(0, -radius, radius, thickness, start, start + span))
    tip = math.radians(start)
    model.add(ellipse(radius * math.cos(tip), -radius + radius * math.sin(tip), 3, 3), "dark")
    for fraction in (0.3, 0.7):
        theta = math.radians(start + fraction * span)
        x, y = radius * math.cos(theta), -radius + radius * math.sin(theta)
        swell = thickness * (0.25 + 0.75 * math.sin(math.pi * fraction))
        model.grasp_across(x, y, -theta, swell)
    return model


def carrot(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("carrot")
    length, width = rng.uniform(66, 86), rng.uniform(16, 20)
    for angle in (-0.5, 0.0, 0.5):
        model.add(ellipse(-length / 2 - 9, 0, 12, 3.5, angle), "leaf", "leaves")
    model.add(trapezoid(0, 0, length, width, 4))
    model.grasp_across(-length * 0.25, 0, HALF_PI, width * 0.87)
    model.grasp_across(length * 0.12, 0, HALF_PI, width * 0.5)
    return model


def cucumber(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("cucumber")
    length, width = rng.uniform(70, 90), rng.uniform(19, 24)
    model.add(rounded_rect(0, 0, length, width, width / 2))
    model.grasps_along((-length / 2, 0), (length / 2, 0), 3, width)
    return model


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


def _dish(
    rng: np.random.Generator,
    name: str,
    radius: tuple[float, float],
    rim_fraction: float,
    inner_tone: str,
) -> tuple[ObjectModel, float, float]:
    model = ObjectModel(name, round_shading=True)
    r = rng.uniform(*radius)
    rim = r * rim_fraction
    model.add(ellipse(0, 0, r, r), "main", "rim")
    model.add(ellipse(0, 0, r - rim, r - rim), inner_tone, None)
    return model, r, rim


def _rim_grasps(
    model: ObjectModel, rng: np.random.Generator, r: float, rim: float, count: int
) -> None:
    first = rng.uniform(0, 2 * math.pi)
    for index in range(count):
        theta = first + index * 2 * math.pi / count
        middle = r - rim / 2
        model.grasp_across(middle * math.cos(theta), middle * math.sin(theta), -theta, rim, "rim")


def plate(rng: np.random.Generator) -> ObjectModel:
    model, r, rim = _dish(rng, "plate", (42, 56), 0.2, "light")
    _rim_grasps(model, rng, r, rim, 3)
    return model


def bowl(rng: np.random.Generator) -> ObjectModel:
    model, r, rim = _dish(rng, "bowl", (34, 44), 0.16, "dark")
    _rim_grasps(model, rng, r, rim, 2)
    return model


def pan(rng: np.random.Generator) -> ObjectModel:
    model, r, rim = _dish(rng, "pan", (32, 42), 0.1, "dark")
    handle_l, handle_w = rng.uniform(50, 64), rng.uniform(10, 12)
    model.add(rounded_rect(r + handle_l / 2 - 2, 0, handle_l, handle_w, 4), "accent", "handle")
    model.grasps_along((r + 4, 0), (r + handle_l, 0), 2, handle_w, "handle")
    return model


def pot(rng: np.random.Generator) -> ObjectModel:
    model, r, rim = _dish(rng, "pot", (32, 40), 0.1, "metal")
    model.add(ellipse(0, 0, 6, 6), "dark", "lid")
    for side in (-1, 1):
        model.add(rounded_rect(side * (r + 5), 0, 14, 24, 4), "dark", "handle")
        model.add(rect(side * (r + 6), 0, 5, 14), "dark", "handle", hole=True)
        model.grasp_across(side * (r + 10.2), 0, 0.0, 3.5, "handle")
    return model


def teapot(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("teapot", round_shading=True)
    width, height = rng.uniform(26, 32), rng.uniform(22, 26)
    model.add(ring_arc(width - 2, 0, 15, 8, -80, 80), "main", "handle")
    model.add(trapezoid(-width - 8, -6, 22, 10, 5, angle=0.5), "main", "spout")
    model.add(ellipse(0, 0, width, height), "main", "body")
    model.add(ellipse(0, -height + 2, 7, 4), "accent", "lid")
    model.grasp_across(width - 2 + 11.5, 0, 0.0, 7, "handle")
    model.grasp_across(0, -height + 2, 0.0, 14, "lid")
    return model


def tape(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("tape", round_shading=True)
    outer, inner = rng.uniform(20, 26), rng.uniform(11, 14)
    model.add(ellipse(0, 0, outer, outer))
    model.add(ellipse(0, 0, inner + 3, inner + 3), "wood")
    model.add(ellipse(0, 0, inner, inner), hole=True)
    first = rng.uniform(0, 2 * math.pi)
    for theta in (first, first + math.pi * 0.8):
        middle = (outer + inner) / 2
        model.grasp_across(
            middle * math.cos(theta), middle * math.sin(theta), -theta, outer - inner
        )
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


@dataclass(frozen=True)
class Category:
    name: str
    build: Builder
    colours: tuple[str, ...]  # names the instance's main tone may take (attribute prompts)
    look_alikes: tuple[str, ...] = ()


CATEGORIES: tuple[Category, ...] = (
    Category("mug", mug, ANY_COLOUR, ("cup", "teapot", "can")),
    Category("cup", cup, ANY_COLOUR, ("mug", "wine glass", "can")),
    Category("wine glass", wine_glass, ("red", "pink", "purple", "yellow"), ("cup",)),
    Category("bottle", bottle, ("green", "blue", "brown", "white", "red"), ("can", "flashlight")),
    Category("can", can, BRIGHT, ("cup", "bottle", "mug")),
    Category(
        "knife", knife, ("black", "brown", "red", "blue", "white"), ("screwdriver", "spatula")
    ),
    Category("fork", fork, ("black", "white", "grey", "red", "blue"), ("spoon", "comb")),
    Category("spoon", spoon, ("black", "white", "grey", "green", "blue"), ("fork", "ladle")),
    Category("ladle", ladle, ("black", "white", "grey", "red", "green"), ("spoon", "pan")),
    Category("spatula", spatula, ("black", "red", "blue", "green", "orange"), ("spoon", "knife")),
    Category("banana", banana, ("yellow", "green"), ("cucumber", "carrot")),
    Category("carrot", carrot, ("orange",), ("banana", "cucumber")),
    Category("cucumber", cucumber, ("green",), ("banana", "carrot")),
    Category("pen", pen, ("blue", "black", "red", "green", "purple"), ("marker", "pencil")),
    Category("marker", marker, ("blue", "black", "red", "green", "orange"), ("pen", "pencil")),
    Category("pencil", pencil, ("yellow", "red", "blue", "green"), ("pen", "marker")),
    Category("toothbrush", toothbrush, BRIGHT, ("spoon", "comb")),
    Category("screwdriver", screwdriver, ("red", "yellow", "blue", "black", "orange"), ("knife",)),
    Category("hammer", hammer, ("red", "black", "blue", "yellow"), ("wrench",)),
    Category("wrench", wrench, ("grey",), ("hammer", "key")),
    Category("scissors", scissors, ("red", "blue", "black", "orange", "green"), ("key",)),
    Category("key", key, ("yellow", "grey"), ("scissors", "wrench")),
    Category("box", box, ("brown", "white", "red", "blue", "green"), ("book", "sponge")),
    Category("book", book, ANY_COLOUR, ("box", "phone")),
    Category("phone", phone, ("black", "white", "grey", "blue", "pink"), ("remote", "book")),
    Category("remote", remote, ("black", "grey", "white"), ("phone",)),
    Category("ball", ball, BRIGHT, ("orange", "apple")),
    Category("apple", apple, ("red", "green", "yellow"), ("orange", "ball")),
    Category("orange", orange, ("orange",), ("apple", "ball", "lemon")),
    Category("lemon", lemon, ("yellow", "green"), ("orange", "banana")),
    Category("plate", plate, ("white", "blue", "green", "yellow", "grey"), ("bowl", "pan")),
    Category("bowl", bowl, ANY_COLOUR, ("plate", "pot")),
    Category("pan", pan, ("black", "grey", "red"), ("pot", "plate")),
    Category("pot", pot, ("grey", "black", "red", "blue"), ("pan", "bowl")),
    Category("teapot", teapot, ("white", "blue", "red", "green", "brown"), ("mug", "cup")),
    Category("tape", tape, ("white", "grey", "brown", "yellow"), ("bowl",)),
    Category("sponge", sponge, ("yellow", "pink", "blue", "orange"), ("box",)),
    Category("flashlight", flashlight, ("black", "red", "blue", "grey", "yellow"), ("bottle",)),
    Category("comb", comb, ("black", "brown", "pink", "blue", "white"), ("fork", "toothbrush")),
    Category("sunglasses", sunglasses, ("black", "brown", "red", "blue"), ()),
)
BY_NAME: dict[str, Category] = {category.name: category for category in CATEGORIES}

# 12 of 40 (30%): each has a Seen look-alike, so Unseen tests the text-image link, not luck.
UNSEEN_CATEGORIES: tuple[str, ...] = (
    "wine glass", "ladle", "cucumber", "marker", "screwdriver", "key",
    "remote", "orange", "pot", "teapot", "sponge", "comb",
)  # fmt: skip
SEEN_CATEGORIES: tuple[str, ...] = tuple(
    category.name for category in CATEGORIES if category.name not in UNSEEN_CATEGORIES
)


def categories_for(split: str) -> tuple[str, ...]:
    """Category names a scene of `split` may contain as targets: seen, unseen or all."""
    if split == "seen":
        return SEEN_CATEGORIES
    if split == "unseen":
        return UNSEEN_CATEGORIES
    if split == "all":
        return tuple(BY_NAME)
    raise ValueError(f"split must be seen, unseen or all, got {split!r}")


if __name__ == "__main__":
    demo_rng = np.random.default_rng(0)
    for category in CATEGORIES:
        model = category.build(demo_rng)
        split = "unseen" if category.name in UNSEEN_CATEGORIES else "seen"
        print(f"{category.name:12s} {split:6s} parts={model.part_names} grasps={len(model.grasps)}")
