"""Builders of kitchen and food categories: cups, bottles, cutlery, dishes, fruit, vegetables.

Each builder draws one random instance in its own frame (maskgrasp.data.shapes): polygons
with tones and part names, and antipodal grasps across the narrow side of the material the
fingers close on (handles for handled things, rims for dishes). The registry and the
Seen/Unseen split are in maskgrasp.data.categories. Run ``python -m maskgrasp.data.categories``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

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
