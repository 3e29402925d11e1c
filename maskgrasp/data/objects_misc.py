"""Builders of the tool, office, toy and household categories that generator v2 adds.

Same kit and conventions as objects_other (see objects_home for the v2 rules). Run
``python -m maskgrasp.data.vocabulary`` to list every v2 category with its parts.
"""

from __future__ import annotations

import math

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


def stapler(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("stapler")
    length, width = rng.uniform(60, 72), rng.uniform(16, 20)
    model.add(rounded_rect(0, 0, length, width, 5), "dark")
    model.add(rounded_rect(-2, 0, length - 8, width - 6, 4), "main")
    model.grasps_along((-length * 0.4, 0), (length * 0.4, 0), 2, width)
    return model


def eraser(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("eraser")
    length, width = rng.uniform(30, 40), rng.uniform(16, 20)
    model.add(rounded_rect(0, 0, length, width, 3), "light")
    model.add(rect(length * 0.2, 0, length * 0.55, width), "main")
    model.grasp_across(0, 0, HALF_PI, width)
    return model


def ruler(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("ruler")
    length, width = rng.uniform(88, 106), rng.uniform(14, 17)
    model.add(rect(0, 0, length, width))
    for index in range(int(length // 8)):
        tick = 5.0 if index % 2 else 3.0
        model.add(rect(-length / 2 + 4 + index * 8, -width / 2 + tick / 2, 1.2, tick), "dark")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 3, width)
    return model


def paintbrush(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("paintbrush")
    length, width = rng.uniform(46, 56), rng.uniform(7, 9)
    model.add(rounded_rect(length / 2, 0, length, width, 3), "main", "handle")
    model.add(rect(-5, 0, 10, width + 1), "metal", "handle")
    model.add(trapezoid(-17, 0, 14, width + 1, width + 5), "dark", "bristles")
    model.grasps_along((length * 0.25, 0), (length * 0.9, 0), 2, width, "handle")
    return model


def pliers(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("pliers")
    length, spread = rng.uniform(46, 56), rng.uniform(0.12, 0.2)
    for side in (-1, 1):
        y = side * length / 2 * math.sin(spread)
        model.add(rounded_rect(length / 2, y, length, 8, 3, -side * spread), "main", "handle")
    model.add(trapezoid(-10, 0, 20, 12, 5), "metal", "jaws")
    model.add(ellipse(0, 0, 6, 6), "metal", "jaws")
    middle = length * 0.6
    model.grasp_across(middle, 0, HALF_PI, 2 * middle * math.sin(spread) + 8, "handle")
    return model


def tape_measure(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("tape measure", round_shading=True)
    side = rng.uniform(34, 40)
    model.add(rounded_rect(0, 0, side, side, 8))
    model.add(ellipse(0, 0, side * 0.28, side * 0.28), "dark")
    model.add(rect(-side / 2 - 3, side * 0.3, 6, 8), "metal", "tab")
    model.grasp_across(0, 0, 0.0, side)
    model.grasp_across(0, 0, HALF_PI, side)
    return model


def light_bulb(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("light bulb", round_shading=True)
    r = rng.uniform(15, 19)
    model.add(ellipse(0, 0, r, r), "light", "bulb")
    model.add(trapezoid(r + 2, 0, 10, r, 12, 0), "light", "bulb")
    model.add(rect(r + 12, 0, 12, 12), "metal", "base")
    for x in (r + 9, r + 13):
        model.add(rect(x, 0, 1.2, 12), "dark", "base")
    model.grasp_across(r + 12, 0, HALF_PI, 12, "base")
    model.grasp_across(0, 0, HALF_PI, 2 * r)
    return model


def battery(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("battery")
    length, width = rng.uniform(44, 54), rng.uniform(14, 18)
    model.add(rect(0, 0, length, width))
    model.add(rect(length * 0.3, 0, length * 0.4, width), "accent")
    model.add(rect(length / 2 + 2, 0, 4, width * 0.4), "metal")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width)
    return model


def watch(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("watch")
    r, strap = rng.uniform(13, 16), rng.uniform(24, 30)
    for side in (-1, 1):
        model.add(rect(0, side * (r + strap / 2 - 3), r * 1.3, strap), "main", "strap")
        model.grasp_across(0, side * (r + strap / 2), 0.0, r * 1.3, "strap")
    model.add(ellipse(0, 0, r, r), "metal", "face")
    model.add(ellipse(0, 0, r - 3, r - 3), "light", "face")
    model.add(rect(0, -r * 0.3, 1.5, r * 0.6), "dark", "face")
    model.grasp_across(0, 0, 0.0, 2 * r, "face")
    return model


def wallet(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("wallet")
    length, width = rng.uniform(50, 60), rng.uniform(36, 42)
    model.add(rounded_rect(0, 0, length, width, 4))
    model.add(rect(length * 0.15, -width * 0.1, length * 0.7, 2), "dark")
    model.add(ellipse(length * 0.4, 0, 3, 3), "metal")
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width)
    return model


def toy_car(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("toy car")
    length, width = rng.uniform(50, 60), rng.uniform(24, 28)
    for x in (-length * 0.3, length * 0.3):
        for y in (-width / 2, width / 2):
            model.add(rounded_rect(x, y, 12, 7, 3), "dark", "wheel")
    model.add(rounded_rect(0, 0, length, width, 6), "main", "body")
    model.add(rounded_rect(-length * 0.05, 0, length * 0.4, width * 0.7, 3), "light", "body")
    model.grasp_across(length * 0.05, 0, HALF_PI, width)
    return model


def rubber_duck(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("rubber duck", round_shading=True)
    body_r = rng.uniform(17, 21)
    model.add(ellipse(0, 0, body_r * 1.2, body_r))
    model.add(ellipse(body_r * 0.8, -body_r * 0.8, body_r * 0.6, body_r * 0.6), "main", "head")
    model.add(trapezoid(body_r * 1.5, -body_r * 0.75, 8, 6, 2), "flame", "head")
    model.grasp_across(-body_r * 0.2, 0, HALF_PI, 2 * body_r)
    model.grasp_across(body_r * 0.8, -body_r * 0.8, 0.0, body_r * 1.2, "head")
    return model


def headphones(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("headphones")
    radius, band = rng.uniform(28, 34), rng.uniform(5, 7)
    model.add(ring_arc(0, 0, radius, radius - band, 190, 350), "main", "band")
    for side in (-1, 1):
        model.add(rounded_rect(side * (radius - band / 2), 6, 14, 22, 5), "dark", "ear cup")
    model.grasp_across(0, -(radius - band / 2), HALF_PI, band, "band")
    return model


def computer_mouse(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("computer mouse", round_shading=True)
    half_w, half_l = rng.uniform(15, 18), rng.uniform(24, 28)
    model.add(ellipse(0, 0, half_w, half_l))
    model.add(rect(0, -half_l * 0.5, 1.5, half_l * 0.9), "dark")
    model.add(rounded_rect(0, -half_l * 0.55, 4, 8, 2), "dark")
    model.add(rect(0, -half_l - 5, 3, 10), "dark", "cable")
    model.grasp_across(0, half_l * 0.15, 0.0, 2 * half_w)
    return model


def dice(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("dice")
    side = rng.uniform(20, 26)
    model.add(rounded_rect(0, 0, side, side, 4))
    for x, y in ((-1, -1), (1, 1), (0, 0), (1, -1), (-1, 1))[: int(rng.integers(1, 6))]:
        model.add(ellipse(x * side * 0.27, y * side * 0.27, 2, 2), "accent")
    model.grasp_across(0, 0, 0.0, side)
    model.grasp_across(0, 0, HALF_PI, side)
    return model


def padlock(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("padlock")
    width, height = rng.uniform(30, 36), rng.uniform(26, 32)
    model.add(
        ring_arc(0, -height / 2, width * 0.38, width * 0.38 - 5, 180, 360), "metal", "shackle"
    )
    model.add(rect(0, 0, width, height), "main", "body")
    model.add(ellipse(0, 0, 3, 3), "dark", "body")
    model.grasp_across(0, height * 0.1, 0.0, width, "body")
    model.grasp_across(0, -height / 2 - width * 0.38 + 2.5, HALF_PI, 5, "shackle")
    return model


def spray_bottle(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("spray bottle")
    length, width = rng.uniform(54, 66), rng.uniform(24, 30)
    model.add(rounded_rect(0, 0, length, width, 6), "main", "body")
    model.add(rect(length / 2 + 5, 0, 10, 12), "dark", "trigger")
    model.add(np.array([[length / 2 + 10, -8], [length / 2 + 26, -6], [length / 2 + 26, 4],
                        [length / 2 + 10, 8]]), "dark", "trigger")  # fmt: skip
    model.grasps_along((-length / 2, 0), (length / 2, 0), 2, width, "body")
    model.grasp_across(length / 2 + 18, 0, HALF_PI, 12, "trigger")
    return model


def saw(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("saw")
    blade_l = rng.uniform(64, 78)
    model.add(trapezoid(-blade_l / 2, 0, blade_l, 24, 12), "metal", "blade")
    teeth = int(blade_l // 5)
    for index in range(teeth):
        x = -blade_l + 2 + index * (blade_l - 4) / teeth
        model.add(np.array([[x, 5.0], [x + 4, 5.0], [x + 2, 9.0]]) - [0, 0], "metal", "blade")
    model.add(rounded_rect(14, 0, 30, 28, 8), "main", "handle")
    model.add(rounded_rect(16, 0, 16, 12, 5), hole=True)
    model.grasp_across(16, -10, 0.0 + HALF_PI, 4, "handle")
    return model


def hatchet(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("hatchet")
    length, width = rng.uniform(58, 70), rng.uniform(9, 11)
    model.add(rounded_rect(0, 0, length, width, 4), "wood", "handle")
    head = np.array([[-length / 2 - 4, -8], [-length / 2 + 10, -8], [-length / 2 + 12, 24],
                     [-length / 2 - 8, 20]])  # fmt: skip
    model.add(head, "metal", "head")
    model.grasps_along((-length * 0.1, 0), (length / 2, 0), 2, width, "handle")
    return model


def paint_roller(rng: np.random.Generator) -> ObjectModel:
    model = ObjectModel("paint roller")
    handle_l = rng.uniform(38, 46)
    model.add(rounded_rect(handle_l / 2 + 6, 0, handle_l, 10, 4), "main", "handle")
    model.add(rect(-2, 0, 14, 3), "metal", "frame")
    model.add(rounded_rect(-14, 0, 16, rng.uniform(40, 48), 4), "light", "roller")
    model.grasps_along((handle_l * 0.4, 0), (handle_l, 0), 2, 10, "handle")
    return model
