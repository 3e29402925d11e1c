"""Prompt and caption templates in the Grasp-Anything++ style, and prompt-side augmentation.

Grasp-Anything++ instructions are mostly "<verb> the <object> by its <part>." with some
"Give me the <object>"-style requests; ours add attribute phrases ("red mug", "mug on the
left") where the scene needs them. ``mirror_prompt`` swaps left and right so a horizontally
flipped training image keeps a true prompt.

Run ``python -m maskgrasp.data.prompts`` to print a few examples.
"""

from __future__ import annotations

import re

import numpy as np

PART_TEMPLATES = (
    "Pick up the {object} by its {part}.",
    "Grasp the {object} by its {part}.",
    "Hold the {object} by the {part}.",
    "Lift the {object} by its {part}.",
    "Take the {object} by the {part}.",
    "Grab the {object} by its {part}.",
)
OBJECT_TEMPLATES = (
    "Give me the {object}.",
    "Pick up the {object}.",
    "Grab the {object}.",
    "Hand me the {object}.",
    "I need the {object}.",
    "Can you pass me the {object}?",
    "Get the {object}.",
)
MIRROR_WORDS = {"left": "right", "right": "left", "leftmost": "rightmost", "rightmost": "leftmost"}
_MIRROR_PATTERN = re.compile(r"\b(" + "|".join(MIRROR_WORDS) + r")\b", re.IGNORECASE)


def object_prompt(rng: np.random.Generator, phrase: str) -> str:
    return str(rng.choice(OBJECT_TEMPLATES)).format(object=phrase)


def part_prompt(rng: np.random.Generator, phrase: str, part: str) -> str:
    return str(rng.choice(PART_TEMPLATES)).format(object=phrase, part=part)


def name_prompt(name: str) -> str:
    """The prompt fed for an object that has no instruction sentence (plain Grasp-Anything)."""
    return f"Give me the {name}."


def caption(rng: np.random.Generator, objects: list[tuple[str, str]], table: str) -> str:
    """Scene caption in the style of Grasp-Anything's scene descriptions."""
    nouns = [f"a {colour} {category}" for colour, category in objects]
    if not nouns:
        listed = "nothing"
    elif len(nouns) == 1:
        listed = nouns[0]
    else:
        listed = ", ".join(nouns[:-1]) + " and " + nouns[-1]
    opener = str(rng.choice(("There is", "The table holds", "A tabletop scene with")))
    surface = {"plain": "a plain", "gradient": "a softly lit"}.get(table, f"a {table}")
    return f"{opener} {listed} on {surface} table."


def mirror_prompt(text: str) -> str:
    """Swap left/right words (keeping capitalisation) for a horizontally flipped image."""

    def swap(match: re.Match[str]) -> str:
        word = match.group(0)
        mirrored = MIRROR_WORDS[word.lower()]
        return mirrored.capitalize() if word[0].isupper() else mirrored

    return _MIRROR_PATTERN.sub(swap, text)


if __name__ == "__main__":
    demo_rng = np.random.default_rng(0)
    print(part_prompt(demo_rng, "red mug", "handle"))
    print(object_prompt(demo_rng, "mug on the left"))
    print(mirror_prompt("Give me the mug on the left."))
    print(caption(demo_rng, [("red", "mug"), ("yellow", "banana")], "wood"))
