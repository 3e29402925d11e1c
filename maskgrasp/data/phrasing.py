"""Generator v2's prompts: names, synonyms, uses, looks, parts and relations, all resolved.

Every phrase is checked against the whole scene before it is used: a noun names every object
whose category it is a name of ("cup" names mugs too), "the thing you cut with" every object
with that use, "the one with a handle" every object that has a handle, "the round one" every
round object. A target gets a phrase that names it and nothing else; when its noun also names
other objects the phrase adds what tells them apart: colour, size, position (as v1) or a
relation to another, uniquely named object ("the cup left of the bowl", "the spoon in the
bin", "the book under the mug"). Relations are read in the image: left/right, behind = higher
in the image (farther from a camera in front of the table), in front of = lower, next to,
lying on / under (overlap in z-order), in / outside the bin.

Used by maskgrasp.data.scene_v2; ``prompt_kind`` classifies a written prompt for the stats.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from maskgrasp.data.prompts import OBJECT_TEMPLATES, PART_TEMPLATES
from maskgrasp.data.vocabulary import (
    BY_NAME,
    NOUN_CATEGORIES,
    PART_PHRASES,
    USE_CATEGORIES,
    WORDS,
    categories_for,
)

OBJECT_TEMPLATES_V2 = (
    *OBJECT_TEMPLATES,
    "Could you hand me the {object}?",
    "Please pick up the {object}.",
    "I'd like the {object}, please.",
    "Fetch the {object}.",
    "Grasp the {object}.",
    "Would you get me the {object}?",
    "Pass the {object}, please.",
)
PART_TEMPLATES_V2 = (
    *PART_TEMPLATES,
    "Could you pick up the {object} by the {part}?",
    "Grip the {object} by the {part}.",
    "Hold the {object} by its {part}, please.",
)
RELATION_WORDS = {
    "left": ("left of", "to the left of"),
    "right": ("right of", "to the right of"),
    "behind": ("behind",),
    "front": ("in front of",),
    "next": ("next to", "beside"),
    "on": ("lying on", "on top of"),
    "under": ("under", "underneath"),
}
STYLE_WEIGHTS = {"name": 0.5, "use": 0.12, "look": 0.1, "part": 0.08, "relation": 0.2}
ABSENT_USE_PROBABILITY = 0.25
MARGIN = 30.0  # px between centres before "left of" etc. holds
_RELATION_PATTERN = re.compile(
    r"\b(left of|right of|behind|in front of|next to|beside|lying on|on top of|under|"
    r"underneath|in the (?:bin|crate|storage bin)|outside the (?:bin|crate|storage bin))\b"
)
_DESCRIPTION_PATTERN = re.compile(r"\b(the thing you|the \w+ one\b|the one with)")


@dataclass
class Referent:
    """What a phrase can be checked against: one object of the scene."""

    category: str
    colour: str
    area: int
    centre: tuple[float, float]
    parts: tuple[str, ...]  # every part the object has, visible or not
    in_bin: bool = False
    lies_on: set[int] = field(default_factory=set)  # objects it lies on (overlaps, above)


def prompt_kind(text: str) -> str:
    """relation, description (use, look, part) or name: for stats of written prompts."""
    if _RELATION_PATTERN.search(text):
        return "relation"
    if _DESCRIPTION_PATTERN.search(text):
        return "description"
    return "name"


def _named_by(noun: str, referents: list[Referent]) -> list[int]:
    categories = NOUN_CATEGORIES[noun]
    return [j for j, ref in enumerate(referents) if ref.category in categories]


def _unique_noun(rng: np.random.Generator, j: int, referents: list[Referent]) -> str | None:
    names = WORDS[referents[j].category].names
    order = [names[0], *rng.permutation(list(names[1:]))] if len(names) > 1 else list(names)
    for noun in order:
        if _named_by(str(noun), referents) == [j]:
            return str(noun)
    return None


def holds(relation: str, i: int, r: int, referents: list[Referent]) -> bool:
    """Whether "object i <relation> object r" is true in the image."""
    (xi, yi), (xr, yr) = referents[i].centre, referents[r].centre
    dx, dy = xr - xi, yr - yi
    if relation == "left":
        return dx > MARGIN and abs(dy) < dx
    if relation == "right":
        return -dx > MARGIN and abs(dy) < -dx
    if relation == "behind":
        return dy > MARGIN and abs(dx) < dy
    if relation == "front":
        return -dy > MARGIN and abs(dx) < -dy
    if relation == "next":
        reach = 0.7 * (math.sqrt(referents[i].area) + math.sqrt(referents[r].area)) + 10
        return math.hypot(dx, dy) < reach
    if relation == "on":
        return r in referents[i].lies_on
    if relation == "under":
        return i in referents[r].lies_on
    raise ValueError(relation)


def _relation(
    rng: np.random.Generator, i: int, rivals: list[int], referents: list[Referent], bin_name: str
) -> str | None:
    """A relation phrase true of i and of no rival, e.g. "left of the bowl"."""
    options: list[tuple[str, int]] = [
        (relation, r)
        for r in range(len(referents))
        if r != i and r not in rivals
        for relation in RELATION_WORDS
    ]
    if bin_name:
        options += [("in", -1), ("outside", -1)]
    for pick in rng.permutation(len(options)):
        relation, r = options[pick]
        if r < 0:
            inside = relation == "in"
            if referents[i].in_bin == inside and all(
                referents[j].in_bin != inside for j in rivals if j != i
            ):
                return f"{relation} the {bin_name}" if inside else f"outside the {bin_name}"
            continue
        if not holds(relation, i, r, referents) or any(
            holds(relation, j, r, referents) for j in rivals if j != i
        ):
            continue
        noun = _unique_noun(rng, r, referents)
        if noun is not None:
            return f"{rng.choice(RELATION_WORDS[relation])} the {noun}"
    return None


def _position(referents: list[Referent], first: int, second: int) -> str | None:
    (x1, y1), (x2, y2) = referents[first].centre, referents[second].centre
    if abs(x1 - x2) >= abs(y1 - y2) and abs(x1 - x2) > 40:
        return "on the left" if x1 < x2 else "on the right"
    if abs(y1 - y2) > 40:
        return "at the top" if y1 < y2 else "at the bottom"
    return None


def _describe(
    rng: np.random.Generator, style: str, i: int, referents: list[Referent]
) -> str | None:
    """A description without a noun that names only i: use, look or part."""
    ref = referents[i]
    if style == "use":
        for use in rng.permutation(list(WORDS[ref.category].uses) or [""]):
            if use and [j for j, o in enumerate(referents)
                        if o.category in USE_CATEGORIES[str(use)]] == [i]:  # fmt: skip
                return f"thing you {use}"
    elif style == "look":
        looks = [*WORDS[ref.category].looks, "colour"]
        for look in rng.permutation(looks):
            if look == "colour":
                if [j for j, o in enumerate(referents) if o.colour == ref.colour] == [i]:
                    return f"{ref.colour} one"
            elif [j for j, o in enumerate(referents)
                  if look in WORDS[o.category].looks] == [i]:  # fmt: skip
                return f"{look} one"
    elif style == "part":
        for part in rng.permutation([p for p in ref.parts if p in PART_PHRASES] or [""]):
            if part and [j for j, o in enumerate(referents) if part in o.parts] == [i]:
                return f"one with {PART_PHRASES[str(part)]}"
    return None


def refer(
    rng: np.random.Generator, i: int, referents: list[Referent], bin_name: str = ""
) -> tuple[str, str, str | None] | None:
    """(phrase, kind, why an attribute was needed) naming object i alone, or None."""
    styles, weights = zip(*STYLE_WEIGHTS.items(), strict=True)
    style = str(rng.choice(styles, p=np.array(weights) / sum(weights)))
    if style in ("use", "look", "part") and (phrase := _describe(rng, style, i, referents)):
        return phrase, style, None
    ref = referents[i]
    names = WORDS[ref.category].names
    synonym = len(names) > 1 and rng.random() < 0.5
    first = str(rng.choice(names[1:])) if synonym else names[0]
    for noun in dict.fromkeys([first, *names]):
        kind = "synonym" if noun != names[0] else "name"
        matches = _named_by(noun, referents)
        if matches == [i]:
            if style == "relation" and (relation := _relation(rng, i, [i], referents, bin_name)):
                return f"{noun} {relation}", "relation", None
            colourful = rng.random() < 0.2
            return (f"{ref.colour} {noun}" if colourful else noun), kind, None
        rivals = [j for j in matches if j != i]
        ways = ["relation", "colour", "size", "position"]
        for way in [ways[k] for k in rng.permutation(len(ways))]:
            if way == "colour" and all(referents[j].colour != ref.colour for j in rivals):
                return f"{ref.colour} {noun}", kind, "colour"
            if way == "size" and len(rivals) == 1:
                other = referents[rivals[0]].area
                if max(ref.area, other) > 1.6 * min(ref.area, other):
                    return f"{'big' if ref.area > other else 'small'} {noun}", kind, "size"
            words = _position(referents, i, rivals[0]) if len(rivals) == 1 else None
            if way == "position" and words:
                return f"{noun} {words}", kind, "position"
            if way == "relation" and (relation := _relation(rng, i, matches, referents, bin_name)):
                return f"{noun} {relation}", "relation", "relation"
    return None  # nothing tells it from its twins: a distractor


def target_prompt(rng: np.random.Generator, phrase: str, part: str | None) -> str:
    if part is not None:
        return str(rng.choice(PART_TEMPLATES_V2)).format(object=phrase, part=part)
    return str(rng.choice(OBJECT_TEMPLATES_V2)).format(object=phrase)


def absent_phrases(
    rng: np.random.Generator, split: str, referents: list[Referent], count: int
) -> list[tuple[str, str, str]]:
    """`count` (prompt, category, kind) naming what is not on the table, from split's words."""
    in_scene = {ref.category for ref in referents}
    pool = [name for name in categories_for(split) if name not in in_scene]
    look_alikes = [
        name for ref in referents for name in BY_NAME[ref.category].look_alikes if name in pool
    ]
    chosen: list[tuple[str, str, str]] = []
    for _ in range(count):
        options = look_alikes if look_alikes and rng.random() < 0.5 else pool
        options = [name for name in options if name not in {c for _, c, _ in chosen}]
        if not options:
            break
        name = str(rng.choice(options))
        words = WORDS[name]
        if rng.random() < ABSENT_USE_PROBABILITY:
            uses = [u for u in words.uses if not USE_CATEGORIES[u] & in_scene]
            if uses:
                phrase = f"thing you {rng.choice(uses)}"
                chosen.append((target_prompt(rng, phrase, None), name, "use"))
                continue
        nouns = [n for n in words.names if not NOUN_CATEGORIES[n] & in_scene]
        if nouns:
            noun = nouns[0] if rng.random() < 0.5 else str(rng.choice(nouns))
            chosen.append((target_prompt(rng, noun, None), name, "name"))
    return chosen
