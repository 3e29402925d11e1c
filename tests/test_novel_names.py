"""Training under novel names (maskgrasp.data.novel_names): the words stay out of the benchmark's
vocabulary, benchmark v1's Seen names stay taught, and a renamed category is never called by
its own name in the prompts training draws; unknown nouns come only with the one colour that
names their target."""

from __future__ import annotations

import numpy as np
import pytest

from maskgrasp.data.categories import SEEN_CATEGORIES, UNSEEN_CATEGORIES
from maskgrasp.data.novel_names import (
    NOVEL_WORDS,
    NovelNames,
    UnknownNouns,
    renameable_categories,
)
from maskgrasp.data.pool_batches import PoolDataset
from maskgrasp.data.pool_images import RenderedViews
from maskgrasp.data.scene_v2 import generate_scene_v2
from maskgrasp.data.views import ScenePrompt, ViewRecipe, scene_prompts
from maskgrasp.data.vocabulary import NOUN_CATEGORIES, WORDS, _contains, mentions_unseen


def test_novel_words_are_no_name_the_generator_uses() -> None:
    assert len(set(NOVEL_WORDS)) == len(NOVEL_WORDS) >= 100
    for word in NOVEL_WORDS:
        assert not mentions_unseen(word), word
        clashes = [n for n in NOUN_CATEGORIES if _contains(word, n) or _contains(n, word)]
        assert not clashes, (word, clashes)


def test_only_categories_v2_adds_are_renamed() -> None:
    choices = set(renameable_categories())
    assert not choices & set(SEEN_CATEGORIES)  # benchmark v1's Seen names stay taught
    assert not choices & set(UNSEEN_CATEGORIES)
    picked = NovelNames(12, seed=0).categories
    assert len(picked) == 12 and set(picked) <= choices
    assert NovelNames(12, seed=0).categories == picked  # a resumed run renames the same ones
    assert NovelNames(12, seed=1).categories != picked
    with pytest.raises(ValueError, match="novel_names"):
        NovelNames(len(choices) + 1)


def test_rename_swaps_every_name_of_a_renamed_category_only() -> None:
    novel = NovelNames(len(renameable_categories()))
    rng = np.random.default_rng(0)
    for name in novel.categories:
        for noun in WORDS[name].names:
            text = novel.rename(f"the red {noun} left of the mug", rng)
            assert not _contains(text, noun), (noun, text)
            assert text.endswith("left of the mug") and text.startswith("the red ")
            assert text[len("the red ") : -len(" left of the mug")] in NOVEL_WORDS
    assert novel.rename("grasp the blue mug by its handle", rng) == (
        "grasp the blue mug by its handle"
    )
    plural = novel.rename(f"the two {WORDS[novel.categories[0]].names[0]}s", rng)
    assert plural.split(" ", 2)[2] in NOVEL_WORDS


def test_training_prompts_never_say_a_renamed_name() -> None:
    recipe = ViewRecipe(num_scenes=6, generator="maskgrasp-synth-2.0.0")
    views = RenderedViews(recipe)
    novel = NovelNames(len(renameable_categories()))
    plain, renamed = PoolDataset(views, seed=0), PoolDataset(views, seed=0, novel=novel)
    changed = 0
    for index in range(2 * len(plain)):
        before, after = plain[index], renamed[index]
        assert before["gt_grasps"].shape == after["gt_grasps"].shape  # same draw, same target
        for name in novel.categories:
            assert not any(_contains(after["prompt"], noun) for noun in WORDS[name].names)
        changed += before["prompt"] != after["prompt"]
    assert changed > 0


def test_unknown_noun_keeps_the_colour_and_everything_but_the_target_name() -> None:
    unknown, rng = UnknownNouns(1.0), np.random.default_rng(0)

    def rename(text: str, category: str, colour: str | None) -> str:
        return unknown.rename(text, ScenePrompt(text, 0, -1, category, colour), rng)

    renamed = rename("Hand me the mallet left of the apple.", "hammer", "black")
    word = renamed.removeprefix("Hand me the black ").removesuffix(" left of the apple.")
    assert word in NOVEL_WORDS
    assert rename("Pick up the red mug.", "mug", "red").startswith("Pick up the red ")
    assert "red red" not in rename("Pick up the red mug.", "mug", "red")
    assert rename("Grasp the wrench by its handle.", "wrench", "grey").endswith(" by its handle.")
    # No noun of the target's category, no colour that alone names it, or rate 0: unchanged.
    assert rename("Would you get me the one with a stem?", "apple", "green") == (
        "Would you get me the one with a stem?"
    )
    assert rename("Pick up the mug.", "mug", None) == "Pick up the mug."
    plain = ScenePrompt("Pick up the mug.", 0, -1, "mug", "red")
    assert UnknownNouns(0.0).rename(plain.text, plain, rng) == plain.text
    with pytest.raises(ValueError, match="unknown_nouns"):
        UnknownNouns(1.5)


def test_unique_colour_is_the_colour_no_other_object_has() -> None:
    for index in range(8):
        scene = generate_scene_v2(0, "seen", index)
        colours = [obj.colour for obj in scene.objects]
        for prompt in scene_prompts(scene):
            if prompt.object_index is None:
                assert prompt.unique_colour is None
                continue
            colour = colours[prompt.object_index]
            expected = colour if colours.count(colour) == 1 else None
            assert prompt.unique_colour == expected


def test_training_draws_unknown_nouns_at_the_rate_asked() -> None:
    views = RenderedViews(ViewRecipe(num_scenes=6, generator="maskgrasp-synth-2.0.0"))
    plain = PoolDataset(views, seed=0)
    unknown = PoolDataset(views, seed=0, unknown=UnknownNouns(1.0))
    changed = 0
    for index in range(2 * len(plain)):
        before, after = plain[index], unknown[index]
        assert before["gt_grasps"].shape == after["gt_grasps"].shape  # same draw, same target
        if before["prompt"] != after["prompt"]:
            changed += 1
            assert any(word in after["prompt"] for word in NOVEL_WORDS)
    assert changed > 0
