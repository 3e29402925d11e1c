"""Builders of the kitchen and food categories that generator v2 adds (see objects_kitchen).

Same kit and conventions as objects_kitchen: one random instance per call, in the object's own
frame, with named parts and antipodal grasps across the material the fingers close on. None
of these shapes belongs to a shape family of benchmark v1's Unseen categories
(maskgrasp.data.vocabulary checks the families). Run ``python -m maskgrasp.data.vocabulary``.
"""

from __future__ import annotations

import math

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


def _handle(model: ObjectModel, rng: np.random.Generator, length: tuple[float, float]) -> float:
    """A handle along +x from the origin, with grasps on it; returns its length."""
    handle_l, handle_w = rng.uniform(*length), rng.uniform(8, 11)
    model.add(rounded_rect(handle_l / 2, 0, handle_l, handle_w, 4), "main", "handle")
    model.grasps_along((handle_l * 0.25, 0), (handle_l * 0.9, 0), 2, handle_w, "handle")
    return handle_l


def whisk(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("whisk")
    _handle(model, rng, (38, 48))
    length = rng.uniform(46, 56)
    for half_width in (15.0, 10.0, 5.0):
        model.add(ellipse(-length / 2, 0, length / 2, half_width), "metal", "head")
        model.add(ellipse(-length / 2, 0, length / 2 - 2, half_width - 2), hole=True)
    model.add(rect(-3, 0, 8, 6), "metal", "head")
    return model


def rolling_pin(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("rolling pin")
    length, width = rng.uniform(56, 70), rng.uniform(18, 22)
    model.add(rounded_rect(0, 0, length, width, 4), "wood", "body")
    for side in (-1, 1):
        model.add(rounded_rect(side * (length / 2 + 8), 0, 16, 9, 4), "main", "handle")
        model.grasp_across(side * (length / 2 + 9), 0, HALF_PI, 9, "handle")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width, "body")
    return model


def tongs(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("tongs")
    length, spread = rng.uniform(70, 84), rng.uniform(0.08, 0.14)
    for side in (-1, 1):
        model.add(rect(0, side * length / 2 * math.sin(spread), length, 6, side * spread), "metal")
    model.add(ring_arc(length / 2, 0, 8, 4, -90, 90), "main", "hinge")
    model.grasp_across(length * 0.25, 0, HALF_PI, length * 0.5 * math.sin(spread) + 6)
    return model


def peeler(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("peeler")
    _handle(model, rng, (40, 50))
    frame_l, frame_w = rng.uniform(20, 26), rng.uniform(16, 20)
    model.add(rect(-frame_l / 2, 0, frame_l, frame_w), "metal", "head")
    model.add(rect(-frame_l / 2, 0, frame_l - 5, frame_w - 5), hole=True)
    model.add(rect(-frame_l / 2, 0, frame_l - 5, 3), "metal", "head")
    return model


def cutting_board(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("cutting board")
    length, width = rng.uniform(76, 92), rng.uniform(46, 56)
    model.add(rounded_rect(0, 0, length, width, 6), "wood", "body")
    model.add(rounded_rect(length / 2 + 8, 0, 20, 22, 6), "wood", "handle")
    model.add(ellipse(length / 2 + 9, 0, 4, 4), hole=True)
    model.grasp_across(length / 2 + 9, 8, 0.0, 10, "handle")
    model.grasps_along((-length * 0.4, 0), (length * 0.4, 0), 2, width, "body")
    return model


def jar(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("jar")
    height, width = rng.uniform(44, 56), rng.uniform(34, 42)
    model.add(rounded_rect(0, 0, width, height, 6, angle=0.0), "main", "body")
    model.add(rect(0, 0, width * 0.8, height * 0.35), "light", "body")
    model.add(rect(0, -height / 2 - 4, width * 0.85, 9), "accent", "lid")
    model.grasp_across(0, height * 0.1, 0.0, width, "body")
    model.grasp_across(0, -height / 2 - 4, 0.0, width * 0.85, "lid")
    return model


def salt_shaker(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("salt shaker")
    height, width = rng.uniform(30, 38), rng.uniform(18, 22)
    model.add(trapezoid(0, 0, height, width * 0.8, width, angle=HALF_PI), "light", "body")
    model.add(ellipse(0, -height / 2 - 3, width * 0.45, 6), "metal", "cap")
    for x in (-3.0, 0.0, 3.0):
        model.add(ellipse(x, -height / 2 - 3, 1, 1), "dark", "cap")
    model.grasp_across(0, height * 0.1, 0.0, width * 0.9, "body")
    model.grasp_across(0, -height / 2 - 3, 0.0, width * 0.9, "cap")
    return model


def egg(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("egg", round_shading=True)
    long_r, short_r = rng.uniform(18, 22), rng.uniform(13, 16)
    model.add(ellipse(0, 0, long_r, short_r))
    model.grasp_across(0, 0, HALF_PI, 2 * short_r)
    return model


def pear(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("pear", round_shading=True)
    r = rng.uniform(17, 21)
    model.add(ellipse(0, r * 0.4, r, r))
    model.add(ellipse(0, -r * 0.7, r * 0.62, r * 0.75))
    model.add(rect(1, -r * 1.55, 3, r * 0.5, 0.2), "wood", "stem")
    model.grasp_across(0, r * 0.4, 0.0, 2 * r)
    model.grasp_across(0, -r * 0.7, 0.0, 1.24 * r)
    return model


def strawberry(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("strawberry", round_shading=True)
    r = rng.uniform(13, 17)
    model.add(np.array([[-r, -r * 0.3], [r, -r * 0.3], [0, r * 1.4]]))
    model.add(ellipse(0, -r * 0.3, r, r * 0.7))
    for x, y in ((-0.4, 0.1), (0.3, 0.0), (0.0, 0.5), (-0.1, -0.3), (0.45, -0.4)):
        model.add(ellipse(x * r, y * r, 1.2, 1.6), "light")
    for angle in (-0.9, 0.0, 0.9):
        model.add(ellipse(0, -r * 0.95, r * 0.55, r * 0.2, angle), "leaf", "leaves")
    model.grasp_across(0, 0, 0.0, 1.6 * r)
    return model


def mushroom(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("mushroom")
    cap_r, stem_w = rng.uniform(20, 26), rng.uniform(10, 13)
    model.add(rect(0, cap_r * 0.55, stem_w, cap_r * 1.1), "light", "stem")
    model.add(ellipse(0, 0, cap_r, cap_r * 0.8, 0, 180, 360), "main", "cap")
    model.add(ellipse(0, 0, cap_r, 3), "main", "cap")
    model.grasp_across(0, cap_r * 0.65, 0.0, stem_w, "stem")
    model.grasp_across(0, -cap_r * 0.3, 0.0, 1.8 * cap_r, "cap")
    return model


def bell_pepper(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("bell pepper", round_shading=True)
    r = rng.uniform(12, 15)
    for x, y in ((-r * 0.7, 0.0), (r * 0.7, 0.0), (0.0, r * 0.6)):
        model.add(ellipse(x, y, r, r * 1.15))
    model.add(rounded_rect(0, -r * 1.2, 5, 10, 2), "leaf", "stem")
    model.grasp_across(0, 0, 0.0, 3.4 * r)
    model.grasp_across(0, -r * 1.2, 0.0, 5, "stem")
    return model


def croissant(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("croissant", round_shading=True)
    radius, thickness = rng.uniform(24, 30), rng.uniform(20, 25)
    model.add(crescent(0, -radius, radius, thickness, 20, 160))
    for theta in (55.0, 90.0, 125.0):
        t = math.radians(theta)
        x, y = radius * math.cos(t), -radius + radius * math.sin(t)
        model.add(rect(x, y, 2, thickness * 0.7, t), "dark")
    model.grasp_across(0, 0, HALF_PI, thickness)
    return model


def tray(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("tray")
    length, width = rng.uniform(84, 100), rng.uniform(50, 60)
    model.add(rounded_rect(0, 0, length, width, 8), "main", "body")
    model.add(rounded_rect(0, 0, length - 24, width - 10, 5), "light", "body")
    for side in (-1, 1):
        model.add(rect(side * (length / 2 - 6), 0, 12, width * 0.6), "main", "handle")
        model.add(rounded_rect(side * (length / 2 - 8), 0, 5, width * 0.35, 2), hole=True)
        model.grasp_across(side * (length / 2 - 3), 0, 0.0, 5, "handle")
    return model


def chopsticks(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("chopsticks")
    length, gap = rng.uniform(72, 88), rng.uniform(3, 6)
    for side in (-1, 1):
        model.add(trapezoid(0, side * (gap / 2 + 2.5), length, 6, 3.5))
    model.grasps_along((0, 0), (length * 0.45, 0), 2, gap + 11)
    return model


def cookie(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("cookie", round_shading=True)
    r = rng.uniform(15, 20)
    model.add(ellipse(0, 0, r, r))
    for _ in range(6):
        angle, distance = rng.uniform(0, 2 * math.pi), rng.uniform(0, r * 0.7)
        model.add(ellipse(distance * math.cos(angle), distance * math.sin(angle), 2, 2), "dark")
    model.grasp_across(0, 0, rng.uniform(0, math.pi), 2 * r)
    return model


def donut(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("donut", round_shading=True)
    outer, inner = rng.uniform(19, 24), rng.uniform(6, 8)
    model.add(ellipse(0, 0, outer, outer), "wood")
    model.add(ellipse(0, 0, outer - 3, outer - 3), "main")
    model.add(ellipse(0, 0, inner, inner), hole=True)
    first = rng.uniform(0, 2 * math.pi)
    for theta in (first, first + math.pi * 0.8):
        middle = (outer + inner) / 2
        model.grasp_across(
            middle * math.cos(theta), middle * math.sin(theta), -theta, outer - inner
        )
    return model
