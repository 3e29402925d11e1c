"""Generator v2: no Unseen word in Seen data, prompts that resolve, offline photo textures.

Run: pytest tests/test_data_v2.py
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maskgrasp.data import backgrounds, vocabulary
from maskgrasp.data.check import check_folder
from maskgrasp.data.phrasing import RELATION_WORDS, USE_CATEGORIES, prompt_kind
from maskgrasp.data.scene import GENERATOR_V2, Scene, generate_scene
from maskgrasp.data.stats import facts_from_scenes, failed_thresholds, summarise
from maskgrasp.data.synth import generate_folder

V2 = "2.0.0"
REPOSITORY = Path(__file__).resolve().parents[1]
UNSEEN_V1 = ("wine glass", "ladle", "cucumber", "marker", "screwdriver", "key",
             "remote", "orange", "pot", "teapot", "sponge", "comb")  # fmt: skip


def test_vocabulary_is_much_richer_and_keeps_unseen_words_out_of_seen() -> None:
    assert set(vocabulary.UNSEEN) == set(UNSEEN_V1)
    assert set(vocabulary.SEEN).isdisjoint(vocabulary.UNSEEN)
    assert len(vocabulary.SEEN) >= 60  # v1: 28
    seen_nouns = set(vocabulary.nouns_for("seen"))
    assert len(seen_nouns) >= 150
    assert vocabulary.vocabulary_leaks() == []
    unseen_nouns = set(vocabulary.nouns_for("unseen"))
    unseen_families = {vocabulary.WORDS[name].family for name in vocabulary.UNSEEN}
    heads = {name.split()[-1] for name in UNSEEN_V1}
    for name in vocabulary.SEEN:
        words = vocabulary.WORDS[name]
        assert words.family not in unseen_families, name
        for text in (*words.names, *words.uses):
            tokens = set(re.findall(r"[\w'-]+", text))
            assert not tokens & heads, (name, text)
            assert text not in unseen_nouns, (name, text)
    # the detector itself: it finds Unseen words, and "orange" only as a noun
    assert vocabulary.mentions_unseen("Give me the tv remote.") == ["remote", "tv remote"]
    assert vocabulary.mentions_unseen("Give me the orange mug.") == []
    assert vocabulary.mentions_unseen("Give me the orange.") == ["orange"]


def _scenes(seed: int, split: str, count: int) -> list[Scene]:
    return [generate_scene(seed, split, i, version=V2) for i in range(count)]


def test_seen_split_scenes_never_say_an_unseen_word() -> None:
    kinds: set[str] = set()
    for scene in _scenes(41, "seen", 60):
        assert all(obj.category in vocabulary.SEEN for obj in scene.objects)
        assert vocabulary.mentions_unseen(scene.caption) == [], scene.caption
        for prompt in scene.prompts:
            kinds.add(prompt.kind)
            assert prompt.category in vocabulary.SEEN
            assert vocabulary.mentions_unseen(prompt.text) == [], prompt.text
    assert {"name", "synonym", "use", "look", "relation", "absent-name"} <= kinds


def test_unseen_split_prompts_target_only_unseen_objects() -> None:
    for scene in _scenes(42, "unseen", 30):
        categories = [obj.category for obj in scene.objects]
        assert any(name in vocabulary.UNSEEN for name in categories)
        assert any(name in vocabulary.SEEN for name in categories)
        for prompt in scene.prompts:
            assert prompt.category in vocabulary.UNSEEN
            if prompt.object_index is None:
                assert prompt.category not in categories


_RELATION = re.compile(
    r"the (?P<noun>[\w' -]+?) (?P<words>"
    + "|".join(sorted((w for ws in RELATION_WORDS.values() for w in ws), key=len, reverse=True))
    + r") the (?P<reference>[\w' -]+?)(?: by (?:its|the) [\w ]+)?(?:, please)?[.?]$"
)
_RELATION_OF = {words: name for name, options in RELATION_WORDS.items() for words in options}


def _named(noun: str, scene: Scene) -> list[int]:
    categories = vocabulary.NOUN_CATEGORIES[noun]
    return [j for j, obj in enumerate(scene.objects) if obj.category in categories]


def _holds(relation: str, target: np.ndarray, reference: np.ndarray, areas: tuple) -> bool:
    """Independent reading of the relation words on object centres (image coordinates)."""
    dx, dy = reference - target
    return {
        "left": dx > 30 and abs(dy) < dx,
        "right": -dx > 30 and abs(dy) < -dx,
        "behind": dy > 30 and abs(dx) < dy,
        "front": -dy > 30 and abs(dx) < -dy,
        "next": np.hypot(dx, dy) < 0.7 * (np.sqrt(areas[0]) + np.sqrt(areas[1])) + 10,
    }[relation]


def _holds_between(scene: Scene, relation: str, j: int, r: int) -> bool:
    first, second = scene.objects[j], scene.objects[r]
    centres = np.array(first.centre), np.array(second.centre)
    return _holds(relation, *centres, (first.area, second.area))


def test_relational_prompts_name_the_right_object() -> None:
    checked = stacked = 0
    for scene in _scenes(43, "seen", 90):
        for prompt in scene.prompts:
            if prompt.kind != "relation":
                continue
            assert prompt_kind(prompt.text) == "relation", prompt.text
            match = _RELATION.search(prompt.text)
            if match is None:  # "in the bin" / "outside the bin"
                assert re.search(r"(in|outside) the (bin|crate|storage bin)", prompt.text)
                continue
            noun = match["noun"]  # relational phrases use a bare noun
            candidates = _named(noun, scene)
            assert prompt.object_index in candidates, prompt.text
            references = _named(match["reference"], scene)
            assert len(references) == 1, f"reference not unique: {prompt.text}"
            r = references[0]
            relation = _RELATION_OF[match["words"]]
            if relation in ("on", "under"):
                # The two overlap in the image: their visible masks touch.
                target = scene.objects[prompt.object_index].mask
                grown = np.zeros_like(target)
                rows, cols = np.nonzero(target)
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        grown[np.clip(rows + dy, 0, 415), np.clip(cols + dx, 0, 415)] = True
                assert (grown & scene.objects[r].mask).any(), prompt.text
                stacked += 1
                continue

            assert _holds_between(scene, relation, prompt.object_index, r), prompt.text
            if prompt.disambiguation == "relation":
                rivals = [j for j in candidates if j != prompt.object_index]
                assert rivals, prompt.text
                assert not any(_holds_between(scene, relation, j, r) for j in rivals), prompt.text
            checked += 1
    assert checked >= 40 and stacked >= 3


def test_use_descriptions_name_only_their_target() -> None:
    checked = 0
    for scene in _scenes(44, "seen", 80):
        for prompt in scene.prompts:
            if prompt.kind not in ("use", "absent-use"):
                continue
            use = next(u for u in USE_CATEGORIES if f"the thing you {u}" in prompt.text)
            owners = [j for j, o in enumerate(scene.objects) if o.category in USE_CATEGORIES[use]]
            expected = [] if prompt.object_index is None else [prompt.object_index]
            assert owners == expected, prompt.text
            checked += 1
    assert checked >= 20


def test_v2_grasps_lie_on_their_object_or_part_through_the_tilted_camera() -> None:
    checked = 0
    for scene in _scenes(45, "all", 30):
        union = np.zeros(scene.image.shape[:2], int)
        for obj in scene.objects:
            union += obj.mask
            for grasps, mask in [(obj.grasps, obj.mask)] + [
                (obj.part_grasps[p], obj.part_masks[p]) for p in obj.part_grasps
            ]:
                rows, cols = np.floor(grasps[:, 1]).astype(int), np.floor(grasps[:, 0]).astype(int)
                assert mask[rows, cols].all(), obj.category
                assert np.all((grasps[:, 2] >= 5) & (grasps[:, 2] <= 130))
                assert np.all((grasps[:, 4] >= -np.pi / 2) & (grasps[:, 4] < np.pi / 2))
                checked += len(grasps)
        assert union.max() <= 1
    assert checked > 100


def test_v2_scenes_are_deterministic_and_not_v1() -> None:
    first, again = (
        generate_scene(7, "seen", 3, version=V2),
        generate_scene(7, "seen", 3, version=V2),
    )
    assert np.array_equal(first.image, again.image)
    assert [p.text for p in first.prompts] == [p.text for p in again.prompts]
    v1 = generate_scene(7, "seen", 3, version="1.1.0")
    assert first.scene_id != v1.scene_id
    with pytest.raises(ValueError, match="unknown generator"):
        generate_scene(7, "seen", 3, version="9.9.9")


def test_photo_textures_ship_in_the_package_and_load_offline(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    folder = backgrounds.photo_dir()
    assert "site-packages" in str(folder) and folder.name == "data"

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("generator v2 tried to use the network")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    backgrounds.photo.cache_clear()
    names = [n for n, _ in backgrounds.TABLE_PHOTOS.values()]
    for name in {*names, *backgrounds.BACKDROP_PHOTOS, *backgrounds.PAPER_PHOTOS}:
        image = backgrounds.photo(name)
        assert (folder / name).is_file()
        assert image.dtype == np.uint8 and image.ndim == 3 and min(image.shape[:2]) >= 150
        assert image.std() > 10, f"{name} is flat, not a photo"
    kinds = {backgrounds.table_top(np.random.default_rng(i), 416)[0] for i in range(40)}
    assert len(kinds & set(backgrounds.TABLE_PHOTOS)) >= 4
    generate_scene(3, "seen", 0, version=V2)


def test_v2_sample_meets_the_v2_thresholds() -> None:
    for split, seed in (("seen", 1201), ("unseen", 2201)):
        stats = summarise(*facts_from_scenes(_scenes(seed, split, 60)), draws=3)
        stats.update(generator_version=GENERATOR_V2, split=split)
        assert [f for f in failed_thresholds(stats) if not f.startswith("prompts =")] == []
        assert stats["random_grasp_anywhere_success"] < stats["oracle_object_random_grasp_success"]


def test_v2_folder_checks_and_stats_cli(tmp_path: Path) -> None:
    root = tmp_path / "v2"
    info = generate_folder(root, scenes=5, seed=1201, split="seen", workers=1, version=V2)
    assert info["generator_version"] == GENERATOR_V2
    assert info["command"].endswith("--generator 2.0.0")
    assert set(info["seen_categories"]) == set(vocabulary.SEEN)
    report = check_folder(root)
    assert report.problems == [] and report.exit_status == 0
    assert report.counts["samples"] > 10
    result = subprocess.run(
        [sys.executable, "-m", "maskgrasp.data.stats", str(root), "--json", "--draws", "2"],
        capture_output=True, text=True, cwd=REPOSITORY, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    stats = json.loads(result.stdout)
    memory = summarise(*facts_from_scenes(_scenes(1201, "seen", 5)), draws=2)
    for key in ("prompts", "fraction_relational_prompts", "fraction_description_prompts"):
        assert stats[key] == pytest.approx(memory[key]), key
    assert stats["prompts_saying_unseen_words"] == 0
    # the v2 thresholds apply: a 5-scene folder is short of 2,000 prompts
    assert any(f.startswith("prompts =") for f in stats["benchmark_failures"])
