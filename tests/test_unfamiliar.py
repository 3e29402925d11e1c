"""Unfamiliar objects (maskgrasp.data.unfamiliar): random shapes called by novel words join only
Seen training scenes when asked, never say a word of the benchmark's vocabulary, and leave the
generator's default scenes and the existing pools' keys as they were."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from maskgrasp.data.novel_names import NOVEL_WORDS
from maskgrasp.data.scene import generate_scene
from maskgrasp.data.scene_v2 import generate_scene_v2
from maskgrasp.data.unfamiliar import UNFAMILIAR, unfamiliar_object
from maskgrasp.data.views import ViewRecipe
from maskgrasp.data.vocabulary import SEEN, UNSEEN, _contains, categories_for, mentions_unseen
from maskgrasp.recipe import DEFAULT_RECIPE, load_recipe
from maskgrasp.train import train

REPO = Path(__file__).resolve().parents[1]


def test_every_unfamiliar_object_can_be_grasped_and_is_new_each_time() -> None:
    rng = np.random.default_rng(0)
    models = [unfamiliar_object(rng) for _ in range(60)]
    outlines = set()
    for model in models:
        assert model.category == UNFAMILIAR and model.grasps
        openings = [g.w for g in model.grasps]
        assert min(openings) > 8 and max(openings) < 60, openings
        parts = {g.part for g in model.grasps}
        assert parts <= {None, "handle"} and (("handle" in parts) == ("handle" in model.part_names))
        outlines.add(round(float(np.abs(model.primitives[0].polygon).sum()), 3))
    assert len(outlines) == len(models)  # no look repeats for the model to learn
    assert any("handle" in m.part_names for m in models)
    assert any("handle" not in m.part_names for m in models)


def test_no_split_draws_them_and_the_default_generator_is_untouched() -> None:
    assert UNFAMILIAR not in SEEN + UNSEEN + categories_for("all")
    recipe = ViewRecipe(num_scenes=10)
    assert ViewRecipe(num_scenes=10, unfamiliar=0.0).key() == recipe.key()
    assert ViewRecipe(num_scenes=10, unfamiliar=0.3).key() != recipe.key()
    assert DEFAULT_RECIPE["data"]["unfamiliar_objects"] == 0.0
    for index in range(3):
        plain = generate_scene_v2(0, "seen", index)
        assert UNFAMILIAR not in [o.category for o in plain.objects]
        assert np.array_equal(plain.image, generate_scene(0, "seen", index, version="2.0.0").image)


def test_scenes_call_them_by_one_novel_word_and_say_no_unseen_word() -> None:
    with_object = 0
    for index in range(24):
        scene = generate_scene_v2(0, "seen", index, unfamiliar=1.0)
        texts = [p.text for p in scene.prompts] + [scene.caption]
        assert not any(_contains(text.lower(), UNFAMILIAR) for text in texts)
        assert not any(mentions_unseen(text) for text in texts), texts
        mine = [p for p in scene.prompts if p.category == UNFAMILIAR]
        if UNFAMILIAR in [o.category for o in scene.objects]:
            with_object += 1
            assert all(p.object_index is not None for p in mine)
            assert all(scene.objects[p.object_index].category == UNFAMILIAR for p in mine)
        for prompt in mine:
            words = [w for w in NOVEL_WORDS if _contains(prompt.text.lower(), w)]
            assert words or prompt.kind in ("look", "part"), prompt  # "the one with a handle"
    assert with_object >= 20  # placement may drop one now and then


def test_tables_without_one_sometimes_ask_for_one_that_is_absent() -> None:
    absent = 0
    for index in range(60):
        scene = generate_scene_v2(0, "seen", index, unfamiliar=1e-9)
        assert UNFAMILIAR not in [o.category for o in scene.objects]
        mine = [p for p in scene.prompts if p.category == UNFAMILIAR]
        assert all(p.object_index is None and p.kind == "absent-name" for p in mine)
        absent += len(mine)
    assert 12 <= absent <= 36  # ABSENT_PROBABILITY = 0.4 of 60 scenes


def test_only_generator_v2_seen_scenes_take_them() -> None:
    with pytest.raises(ValueError, match="Seen"):
        generate_scene_v2(0, "unseen", 0, unfamiliar=0.5)
    with pytest.raises(ValueError, match="generator v2"):
        generate_scene(0, "seen", 0, version="1.1.0", unfamiliar=0.5)


@pytest.mark.parametrize(
    "option", ["data.unfamiliar_objects=0.3", "data.unknown_nouns=0.2", "data.novel_names=2"]
)
def test_training_refuses_pool_only_options_where_the_grasp_stage_reads_the_stream(
    tmp_path: Path, option: str
) -> None:
    recipe = load_recipe(
        REPO / "configs" / "smoke.toml",
        [
            f"run.out_dir={tmp_path / 'run'}",
            "data.fast_path=false",  # and data.views = "": the stream, which draws no pool views
            "data.generator=maskgrasp-synth-2.0.0",
            option,
            "data.num_scenes=4",
            "segmentation.steps=1",
            "segmentation.batch_size=2",
            "train.steps=1",
            "train.batch_size=2",
        ],
    )
    with pytest.raises(ValueError, match=f"{option.split('=')[0]} needs pool views"):
        train(recipe)
