"""Training under novel names: some Seen categories are never called by their own names.

An Unseen test prompt names an object the model has never seen under a name it has never been
taught, on a table of Seen objects it knows well, often beside a Seen look-alike whose name
is close in text space (lemon for "orange", spoon for "ladle"); a third of the shipped model's
Unseen top-1 grasps land on such a Seen object (bench.miss_sites). `data.novel_names = N` tries
to teach the other answer: N of the Seen categories generator v2 adds (benchmark v1's Seen names
stay taught) are only ever called by a word from NOVEL_WORDS, a new one each time, so that an
unfamiliar name could come to mean "the object none of the familiar names fits". Tried at 1,200
and 4,800 steps x 16 with N = 12, it did not help (docs/training.md, "Grounding Unseen names");
it stays, off by default, so that the result can be reproduced.

    novel = NovelNames(count=12, seed=0)
    novel.categories                      # the 12 renamed categories (pliers among them)
    novel.rename("pick up the red pliers by the handle", rng)
    # e.g. "pick up the red thimble by the handle"

NOVEL_WORDS is disjoint from every name, synonym and head noun of the generator's vocabulary,
Seen and Unseen (tests/test_novel_names.py).

    python -m maskgrasp.data.novel_names      # the renamed categories and the word list
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from maskgrasp.data.categories import SEEN_CATEGORIES
from maskgrasp.data.views import ScenePrompt
from maskgrasp.data.vocabulary import NOUN_CATEGORIES, SEEN, WORDS

# Everyday objects the generator never draws or names (checked against its vocabulary).
NOVEL_WORDS: tuple[str, ...] = (
    "trowel", "thimble", "whistle", "harmonica", "kazoo", "compass", "protractor", "funnel",
    "colander", "grater", "corkscrew", "nutcracker", "garlic press", "pizza cutter", "baster",
    "sieve", "pestle", "skewer", "chisel", "awl", "clamp", "crowbar", "stethoscope",
    "thermometer", "syringe", "candle", "lighter", "doorknob", "hinge", "nail", "thumbtack",
    "paperclip", "binder clip", "hole punch", "glue stick", "maraca", "tambourine",
    "ocarina", "flute", "drumstick", "baton", "lantern", "globe", "figurine", "trophy", "medal",
    "coin", "pebble", "seashell", "pinecone", "acorn", "walnut", "avocado", "kiwi", "mango",
    "peach", "plum", "apricot", "radish", "turnip", "onion", "garlic", "ginger",
    "eggplant", "leek", "celery", "artichoke", "pretzel", "bagel", "muffin", "sandwich", "taco",
    "popsicle", "lollipop", "lipstick", "razor", "tweezers", "hairpin", "shoehorn", "sock",
    "glove", "mitten", "belt", "necklace", "bracelet", "ring", "earring", "brooch", "badge",
    "charger", "cable", "calculator", "camera", "microphone", "cassette", "floppy disk",
    "domino", "chess piece", "marble", "frisbee", "shuttlecock", "hockey puck", "dumbbell",
    "jump rope", "spinning top", "yo-yo", "harmonium", "ice scraper",
    "dustpan", "doorstop", "bookend", "coaster", "napkin ring",
    "piggy bank", "snow globe", "kaleidoscope", "telescope",
)  # fmt: skip


# Any noun of the vocabulary (group 1), or its plural, as whole words; the longest first.
_NOUNS = re.compile(
    r"(?<![\w-])("
    + "|".join(re.escape(noun) for noun in sorted(NOUN_CATEGORIES, key=len, reverse=True))
    + r")(?:s|es)?(?![\w-])"
)


def renameable_categories() -> tuple[str, ...]:
    """The Seen categories v2 adds whose every name is theirs alone (no shared noun)."""
    v1_seen = set(SEEN_CATEGORIES)
    return tuple(
        name
        for name in SEEN
        if name not in v1_seen
        and all(NOUN_CATEGORIES[noun] == frozenset({name}) for noun in WORDS[name].names)
    )


@dataclass
class NovelNames:
    """`count` renamed categories, chosen by `seed`; `rename` swaps their names in a prompt."""

    count: int
    seed: int = 0
    categories: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        choices = renameable_categories()
        if not 0 <= self.count <= len(choices):
            raise ValueError(f"data.novel_names must be 0..{len(choices)}, got {self.count}")
        picked = np.random.default_rng([self.seed, 4242]).permutation(len(choices))[: self.count]
        self.categories = tuple(sorted(choices[int(i)] for i in picked))
        self._owner = {noun: name for name in self.categories for noun in WORDS[name].names}

    def rename(self, text: str, rng: np.random.Generator) -> str:
        """Each renamed category the prompt names is said with one novel word (its own).

        Every noun of the vocabulary is matched, longest first, so a renamed name inside
        another category's noun ("roller" of "dough roller") is left alone."""
        words = iter(rng.permutation(len(NOVEL_WORDS)))
        chosen: dict[str, str] = {}

        def swap(match: re.Match[str]) -> str:
            owner = self._owner.get(match.group(1))
            if owner is None:
                return match.group(0)
            if owner not in chosen:
                chosen[owner] = NOVEL_WORDS[int(next(words))]
            return chosen[owner]

        return _NOUNS.sub(swap, text)


@dataclass
class UnknownNouns:
    """With probability `rate`, a prompt whose target alone has its colour calls it by that
    colour and a novel word ("the mug on the left" of a scene's only red object becomes "the
    red thimble on the left").

    An Unseen test prompt's noun is one the model never learned; when its colour alone names the
    target (~40% of benchmark v1's Unseen prompts, bench.unseen_ceiling), the colour is the
    answer, yet the shipped model follows the noun to a Seen look-alike or a twin of another
    colour more often than not. Here a noun the model cannot know comes with a colour that is
    always right, so an unfamiliar noun teaches it to read the colour. Prompts without a noun
    of the target's category ("the one with a stem") and absent prompts are left as they are.
    """

    rate: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"data.unknown_nouns must be in [0, 1], got {self.rate}")

    def rename(self, text: str, prompt: ScenePrompt, rng: np.random.Generator) -> str:
        colour = prompt.unique_colour
        if colour is None or self.rate == 0.0 or rng.random() >= self.rate:
            return text
        word = NOVEL_WORDS[int(rng.integers(len(NOVEL_WORDS)))]
        renamed = False

        def swap(match: re.Match[str]) -> str:
            nonlocal renamed
            # "orange" is a colour too: the colour word before a noun is not the noun.
            if match.group(1) == colour or prompt.category not in NOUN_CATEGORIES[match.group(1)]:
                return match.group(0)
            renamed = True
            before = text[: match.start()].split()
            return word if before and before[-1].lower() == colour else f"{colour} {word}"

        result = _NOUNS.sub(swap, text)
        return result if renamed else text


if __name__ == "__main__":
    novel = NovelNames(12)
    print(f"renameable: {len(renameable_categories())}; renamed: {', '.join(novel.categories)}")
    print(f"{len(NOVEL_WORDS)} novel words: {', '.join(NOVEL_WORDS)}")
