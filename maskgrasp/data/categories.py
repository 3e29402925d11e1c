"""The 40 procedural object categories of the synthetic benchmark and their Seen/Unseen split.

Each category has a builder (maskgrasp.data.objects_kitchen, objects_other) that draws one
random instance in its own frame (maskgrasp.data.shapes) with category-specific geometry,
named parts where the category has them ("handle", "neck", "rim", ...) and antipodal grasps
across the narrow dimension of the material the fingers close on. Look-alike groups
(pen/marker/pencil, fork/spoon/ladle, mug/cup/teapot, ball/orange/apple, ...) straddle the
split so that Unseen is hard.

The split is fixed (not drawn per seed): changing it changes the benchmark, so it is covered
by GENERATOR_VERSION in maskgrasp.data.scene. Run ``python -m maskgrasp.data.categories`` to
list the categories, their parts and split.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maskgrasp.data.objects_kitchen import (
    banana,
    bottle,
    bowl,
    can,
    carrot,
    cucumber,
    cup,
    fork,
    knife,
    ladle,
    mug,
    pan,
    plate,
    pot,
    spatula,
    spoon,
    tape,
    teapot,
    wine_glass,
)
from maskgrasp.data.objects_other import (
    apple,
    ball,
    book,
    box,
    comb,
    flashlight,
    hammer,
    key,
    lemon,
    marker,
    orange,
    pen,
    pencil,
    phone,
    remote,
    scissors,
    screwdriver,
    sponge,
    sunglasses,
    toothbrush,
    wrench,
)
from maskgrasp.data.shapes import ObjectModel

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
