"""Generator v2's categories and words: names, synonyms, uses, looks, shape families, the split.

v2 keeps benchmark v1's 40 categories and adds 37 Seen ones (maskgrasp.data.objects_home,
objects_misc). Every category has ``Words``: its names (the category name first, then
synonyms and paraphrases: "mug", "coffee mug", "coffee cup", "cup"), a shape family, what
you do with it ("cut with" → "the thing you cut with") and how it looks ("long", "round").
A noun may name several categories ("cup" names cup and mug); prompts resolve every phrase
against the whole scene (maskgrasp.data.scene_v2).

Unseen (v2) = v1's 12 Unseen categories. Nothing a Seen-split scene can say comes from their
words: no Seen noun contains an Unseen noun, no Seen word is the head of an Unseen name
("glass" of "wine glass"), and no Seen category belongs to an Unseen shape family (checked by
``vocabulary_leaks``, tested in tests/test_data_v2.py). v1 already pairs each Unseen category
with a Seen look-alike (lemon/orange, pan/pot, ...); those pairs stay, v2 adds no more.

Run ``python -m maskgrasp.data.vocabulary`` to list the categories, their words and parts.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from maskgrasp.data import objects_home as home
from maskgrasp.data import objects_misc as misc
from maskgrasp.data.categories import ANY_COLOUR, BRIGHT, CATEGORIES, UNSEEN_CATEGORIES, Category
from maskgrasp.data.unfamiliar import UNFAMILIAR, unfamiliar_object


@dataclass(frozen=True)
class Words:
    names: tuple[str, ...]  # the category name first, then synonyms and paraphrases
    family: str  # shape family: a v2 Seen category never shares one with an Unseen category
    uses: tuple[str, ...] = ()  # completes "the thing you ...": "cut with", "drink from"
    looks: tuple[str, ...] = ()  # "the round one": round, long, curved, rectangular


WORDS: dict[str, Words] = {
    # benchmark v1, Seen
    "mug": Words(("mug", "coffee mug", "coffee cup", "cup"), "mug", ("drink coffee from", "drink from")),
    "cup": Words(("cup", "tumbler", "plastic cup", "paper cup"), "cup", ("drink from",)),
    "bottle": Words(("bottle", "water bottle", "plastic bottle", "flask"), "bottle", ("pour water from",), ("long",)),
    "can": Words(("can", "soda can", "tin can", "drink can"), "can", ("drink soda from",)),
    "knife": Words(("knife", "kitchen knife", "table knife"), "knife", ("cut with", "slice bread with"), ("long",)),
    "fork": Words(("fork", "dinner fork", "table fork"), "fork", ("eat with", "eat spaghetti with"), ("long",)),
    "spoon": Words(("spoon", "teaspoon", "tablespoon", "soup spoon"), "spoon", ("eat with", "stir tea with", "eat soup with"), ("long",)),
    "spatula": Words(("spatula", "turner", "pancake turner", "flipper"), "spatula", ("flip pancakes with",), ("long",)),
    "banana": Words(("banana",), "banana", ("peel and eat", "eat as a snack"), ("curved",)),
    "carrot": Words(("carrot",), "root vegetable", ("grate into a salad",), ("long",)),
    "pen": Words(("pen", "ballpoint pen", "ballpoint", "biro"), "pen", ("write with", "sign a letter with"), ("long",)),
    "pencil": Words(("pencil", "graphite pencil", "drawing pencil"), "pencil", ("write with", "draw with"), ("long",)),
    "toothbrush": Words(("toothbrush", "tooth brush"), "toothbrush", ("brush your teeth with",), ("long",)),
    "hammer": Words(("hammer", "claw hammer", "mallet"), "hammer", ("hit a nail with", "drive nails with"), ("long",)),
    "wrench": Words(("wrench", "spanner", "open-end wrench"), "wrench", ("tighten bolts with", "turn a bolt with"), ("long",)),
    "scissors": Words(("scissors", "pair of scissors", "shears"), "scissors", ("cut with", "cut paper with")),
    "box": Words(("box", "cardboard box", "carton", "package"), "box", ("store things in", "pack things in"), ("rectangular",)),
    "book": Words(("book", "notebook", "paperback", "hardback"), "book", ("read",), ("rectangular",)),
    "phone": Words(("phone", "smartphone", "cell phone", "mobile phone"), "phone", ("call someone with", "send a text with"), ("rectangular",)),
    "ball": Words(("ball", "toy ball", "rubber ball"), "ball", ("throw", "play catch with"), ("round",)),
    "apple": Words(("apple",), "apple", ("eat as a snack",), ("round",)),
    "lemon": Words(("lemon",), "lemon", ("squeeze for juice",)),
    "plate": Words(("plate", "dish", "dinner plate", "saucer"), "plate", ("eat dinner from", "serve food on"), ("round",)),
    "bowl": Words(("bowl", "cereal bowl", "soup bowl", "dish"), "bowl", ("eat cereal from",), ("round",)),
    "pan": Words(("pan", "frying pan", "skillet"), "frying pan", ("fry an egg in", "fry eggs in")),
    "tape": Words(("tape", "roll of tape", "tape roll", "duct tape"), "tape roll", ("seal a box with", "stick things together with"), ("round",)),
    "flashlight": Words(("flashlight", "torch"), "flashlight", ("see in the dark with", "light up a dark room with"), ("long",)),
    "sunglasses": Words(("sunglasses", "shades", "pair of shades"), "sunglasses", ("wear in the sun",)),
    # benchmark v1, Unseen: test-only words
    "wine glass": Words(("wine glass", "stemmed glass", "goblet"), "stemmed glass", ("drink wine from", "drink from")),
    "ladle": Words(("ladle", "soup ladle", "serving ladle"), "ladle", ("serve soup with", "scoop soup with"), ("long",)),
    "cucumber": Words(("cucumber", "gherkin", "pickle"), "gourd", ("slice into a salad",), ("long",)),
    "marker": Words(("marker", "felt-tip pen", "highlighter"), "capped marker", ("write on a whiteboard with", "write with"), ("long",)),
    "screwdriver": Words(("screwdriver", "phillips screwdriver", "flathead screwdriver"), "screwdriver", ("turn screws with", "drive screws with"), ("long",)),
    "key": Words(("key", "house key", "door key"), "key", ("unlock a door with", "open a lock with")),
    "remote": Words(("remote", "remote control", "tv remote", "clicker"), "remote control", ("change the channel with", "switch channels with"), ("long", "rectangular")),
    "orange": Words(("orange", "tangerine", "mandarin"), "citrus sphere", ("squeeze for juice", "peel and eat"), ("round",)),
    "pot": Words(("pot", "cooking pot", "saucepan", "stockpot"), "cooking pot", ("boil pasta in", "cook soup in"), ("round",)),
    "teapot": Words(("teapot", "tea kettle", "kettle"), "teapot", ("pour tea from", "brew tea in")),
    "sponge": Words(("sponge", "dish sponge", "scrubber", "scouring pad"), "sponge", ("wash the dishes with", "scrub with"), ("rectangular",)),
    "comb": Words(("comb", "hair comb", "pocket comb"), "comb", ("tidy your hair with", "style your hair with"), ("long",)),
    # generator v2, Seen
    "whisk": Words(("whisk", "egg beater", "balloon whisk"), "whisk", ("beat eggs with", "whip cream with"), ("long",)),
    "rolling pin": Words(("rolling pin", "dough roller"), "rolling pin", ("roll out dough with",), ("long",)),
    "tongs": Words(("tongs", "kitchen tongs", "pair of tongs"), "tongs", ("pick up hot food with", "turn food on a grill with"), ("long",)),
    "peeler": Words(("peeler", "vegetable peeler", "potato peeler"), "peeler", ("peel potatoes with",), ("long",)),
    "cutting board": Words(("cutting board", "chopping board", "board"), "board", ("chop vegetables on",), ("rectangular",)),
    "jar": Words(("jar", "jam jar", "mason jar", "container"), "jar", ("keep jam in", "store things in")),
    "salt shaker": Words(("salt shaker", "salt cellar", "shaker", "pepper shaker"), "shaker", ("season food with", "salt your food with")),
    "egg": Words(("egg", "boiled egg", "hen's egg"), "egg", ("make an omelette with", "boil for breakfast")),
    "pear": Words(("pear",), "pear", ("eat as a snack",)),
    "strawberry": Words(("strawberry", "berry"), "berry", ("eat as a snack", "put on a cake")),
    "mushroom": Words(("mushroom", "button mushroom"), "mushroom", ("put on a pizza",)),
    "bell pepper": Words(("bell pepper", "pepper", "capsicum", "paprika"), "bell pepper", ("put on a pizza", "stuff with rice"), ("round",)),
    "croissant": Words(("croissant", "pastry"), "croissant", ("eat for breakfast",), ("curved",)),
    "tray": Words(("tray", "serving tray", "platter"), "tray", ("carry plates on", "serve drinks on"), ("rectangular",)),
    "chopsticks": Words(("chopsticks", "pair of chopsticks"), "chopsticks", ("eat sushi with", "eat with"), ("long",)),
    "cookie": Words(("cookie", "biscuit"), "cookie", ("dunk in milk", "eat as a snack"), ("round",)),
    "donut": Words(("donut", "doughnut"), "ring", ("eat for breakfast",), ("round",)),
    "stapler": Words(("stapler",), "stapler", ("staple pages together with", "staple paper with"), ("long",)),
    "eraser": Words(("eraser", "rubber"), "eraser", ("rub out pencil lines with",), ("rectangular",)),
    "ruler": Words(("ruler", "straightedge"), "ruler", ("measure with", "draw straight lines with"), ("long", "rectangular")),
    "paintbrush": Words(("paintbrush", "paint brush", "brush"), "paintbrush", ("paint with",), ("long",)),
    "pliers": Words(("pliers", "pair of pliers"), "pliers", ("bend wire with", "grip a nail with"), ("long",)),
    "tape measure": Words(("tape measure", "measuring tape"), "tape measure", ("measure with", "measure a room with")),
    "light bulb": Words(("light bulb", "lightbulb", "bulb"), "bulb", ("screw into a lamp",), ("round",)),
    "battery": Words(("battery", "aa battery"), "battery", ("power a toy with",), ("rectangular",)),
    "watch": Words(("watch", "wristwatch"), "watch", ("tell the time with", "wear on your wrist"), ("long",)),
    "wallet": Words(("wallet", "purse"), "wallet", ("keep money in",), ("rectangular",)),
    "toy car": Words(("toy car", "model car", "car"), "toy car", ("play with",), ("rectangular",)),
    "rubber duck": Words(("rubber duck", "bath duck", "duck"), "duck", ("play with in the bath", "play with"), ("round",)),
    "headphones": Words(("headphones", "headset"), "headphones", ("listen to music with",), ("curved",)),
    "computer mouse": Words(("computer mouse", "mouse"), "mouse", ("click with", "move a cursor with")),
    "dice": Words(("dice", "die"), "cube", ("roll in a board game",)),
    "padlock": Words(("padlock", "lock"), "padlock", ("lock a gate with",)),
    "spray bottle": Words(("spray bottle", "sprayer", "plant mister"), "spray bottle", ("spray water with", "water plants with")),
    "saw": Words(("saw", "hand saw", "handsaw"), "saw", ("cut wood with", "cut with"), ("long",)),
    "hatchet": Words(("hatchet", "axe", "small axe"), "hatchet", ("chop wood with",), ("long",)),
    "paint roller": Words(("paint roller", "roller"), "paint roller", ("paint a wall with", "paint with"), ("long",)),
}  # fmt: skip

NEW_CATEGORIES: tuple[Category, ...] = (
    Category("whisk", home.whisk, ("black", "red", "white", "grey"), ("spoon", "fork")),
    Category("rolling pin", home.rolling_pin, ("red", "black", "white", "brown"), ("pencil",)),
    Category("tongs", home.tongs, ("black", "red", "grey"), ("fork", "chopsticks")),
    Category("peeler", home.peeler, ("black", "green", "red", "orange"), ("knife", "spoon")),
    Category("cutting board", home.cutting_board, ("brown",), ("tray", "book")),
    Category("jar", home.jar, ("red", "yellow", "purple", "orange", "brown"), ("can", "cup")),
    Category("salt shaker", home.salt_shaker, ("white", "grey"), ("jar", "cup")),
    Category("egg", home.egg, ("white", "brown"), ("lemon", "ball")),
    Category("pear", home.pear, ("green", "yellow"), ("apple", "lemon")),
    Category("strawberry", home.strawberry, ("red",), ("apple", "bell pepper")),
    Category("mushroom", home.mushroom, ("brown", "white"), ("egg",)),
    Category("bell pepper", home.bell_pepper, ("red", "green", "yellow", "orange"), ("apple",)),
    Category("croissant", home.croissant, ("yellow", "brown", "orange"), ("banana",)),
    Category("tray", home.tray, ("black", "brown", "white", "blue", "red"), ("cutting board", "plate")),
    Category("chopsticks", home.chopsticks, ("brown", "black", "red"), ("pencil", "pen")),
    Category("cookie", home.cookie, ("brown", "yellow"), ("donut", "plate")),
    Category("donut", home.donut, ("pink", "brown", "yellow", "white"), ("cookie", "tape")),
    Category("stapler", misc.stapler, ("black", "red", "blue", "grey"), ("phone",)),
    Category("eraser", misc.eraser, ("pink", "white", "blue"), ("battery",)),
    Category("ruler", misc.ruler, ("white", "yellow", "blue", "grey"), ("pencil",)),
    Category("paintbrush", misc.paintbrush, ("red", "yellow", "blue", "black", "brown"), ("toothbrush", "pen")),
    Category("pliers", misc.pliers, ("red", "blue", "black", "yellow", "orange"), ("scissors", "wrench")),
    Category("tape measure", misc.tape_measure, ("yellow", "black", "red"), ("tape",)),
    Category("light bulb", misc.light_bulb, ("white", "yellow"), ("egg", "ball")),
    Category("battery", misc.battery, BRIGHT, ("pen", "eraser")),
    Category("watch", misc.watch, ("black", "brown", "blue", "grey"), ("sunglasses",)),
    Category("wallet", misc.wallet, ("brown", "black", "red"), ("phone", "book")),
    Category("toy car", misc.toy_car, BRIGHT, ("box",)),
    Category("rubber duck", misc.rubber_duck, ("yellow",), ("ball",)),
    Category("headphones", misc.headphones, ("black", "white", "red", "blue"), ("sunglasses",)),
    Category("computer mouse", misc.computer_mouse, ("black", "white", "grey"), ("phone",)),
    Category("dice", misc.dice, ("white", "red", "black"), ("box",)),
    Category("padlock", misc.padlock, ("yellow", "grey", "red"), ("box",)),
    Category("spray bottle", misc.spray_bottle, ANY_COLOUR, ("bottle",)),
    Category("saw", misc.saw, ("red", "black", "blue", "orange"), ("knife", "hatchet")),
    Category("hatchet", misc.hatchet, ("grey", "red", "black"), ("hammer", "saw")),
    Category("paint roller", misc.paint_roller, ("red", "yellow", "blue", "black"), ("paintbrush",)),
)  # fmt: skip
CATEGORIES_V2: tuple[Category, ...] = CATEGORIES + NEW_CATEGORIES
BY_NAME: dict[str, Category] = {category.name: category for category in CATEGORIES_V2}
# Training's unfamiliar objects (maskgrasp.data.unfamiliar, data.unfamiliar_objects): a category
# no split draws, whose placeholder noun each scene replaces by a novel word.
BY_NAME[UNFAMILIAR] = Category(UNFAMILIAR, unfamiliar_object, ANY_COLOUR)
WORDS[UNFAMILIAR] = Words((UNFAMILIAR,), UNFAMILIAR)
UNSEEN: tuple[str, ...] = UNSEEN_CATEGORIES
SEEN: tuple[str, ...] = tuple(c.name for c in CATEGORIES_V2 if c.name not in UNSEEN)

# Which categories a noun or a use names: prompts resolve phrases through these.
NOUN_CATEGORIES: dict[str, frozenset[str]] = {}
USE_CATEGORIES: dict[str, frozenset[str]] = {}
for _name, _words in WORDS.items():
    for _noun in _words.names:
        NOUN_CATEGORIES[_noun] = NOUN_CATEGORIES.get(_noun, frozenset()) | {_name}
    for _use in _words.uses:
        USE_CATEGORIES[_use] = USE_CATEGORIES.get(_use, frozenset()) | {_name}
# How a part is said in "the one with ...": only parts a person would point out.
PART_PHRASES = {
    "handle": "a handle", "lid": "a lid", "cap": "a cap", "stem": "a stem", "blade": "a blade",
    "spout": "a spout", "wheel": "wheels", "strap": "a strap", "bristles": "bristles",
    "leaves": "leaves", "teeth": "teeth", "shackle": "a shackle", "trigger": "a trigger",
    "neck": "a neck", "jaws": "jaws", "lens": "lenses",
}  # fmt: skip


def categories_for(split: str) -> tuple[str, ...]:
    """v2 category names a scene of `split` may contain as targets: seen, unseen or all."""
    if split == "seen":
        return SEEN
    if split == "unseen":
        return UNSEEN
    if split == "all":
        return tuple(c.name for c in CATEGORIES_V2)
    raise ValueError(f"split must be seen, unseen or all, got {split!r}")


def nouns_for(split: str) -> tuple[str, ...]:
    """Every noun the categories of `split` are called by."""
    return tuple(noun for name in categories_for(split) for noun in WORDS[name].names)


def _contains(text: str, phrase: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(phrase)}(?![\w-])", text) is not None


def mentions_unseen(text: str) -> list[str]:
    """Unseen nouns a text contains as words (colour words stripped: "orange" is a colour too)."""
    lowered = text.lower()
    if "orange" in lowered:
        colours = "|".join(("orange",))
        lowered = re.sub(rf"\b(?:{colours})\b(?= [\w-]+)", "", lowered)
    found = [noun for noun in nouns_for("unseen") if _contains(lowered, noun)]
    heads = {name.split()[-1] for name in UNSEEN}
    return found + [head for head in heads if _contains(lowered, head) and head not in found]


def vocabulary_leaks() -> list[str]:
    """Ways a Seen-split word could carry an Unseen category's name, synonym or shape family."""
    leaks = []
    unseen_families = {WORDS[name].family for name in UNSEEN}
    for name in SEEN:
        words = WORDS[name]
        if words.family in unseen_families:
            leaks.append(f"{name}: shape family {words.family!r} is an Unseen family")
        for text in (*words.names, *words.uses):
            leaks += [f"{name}: {text!r} says {hit!r}" for hit in mentions_unseen(text)]
    return leaks


if __name__ == "__main__":
    demo_rng = np.random.default_rng(0)
    for category in CATEGORIES_V2:
        model = category.build(demo_rng)
        split = "unseen" if category.name in UNSEEN else "seen"
        words = WORDS[category.name]
        print(f"{category.name:14s} {split:6s} parts={model.part_names} names={words.names}")
    print(f"{len(SEEN)} Seen, {len(UNSEEN)} Unseen; leaks: {vocabulary_leaks() or 'none'}")
