"""Synthetic generator: determinism, mask/grasp consistency and Seen/Unseen split discipline.

Run: pytest tests/test_data_synth.py
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from maskgrasp.data.categories import CATEGORIES, SEEN_CATEGORIES, UNSEEN_CATEGORIES
from maskgrasp.data.scene import generate_scene, scene_id
from maskgrasp.data.synth import generate_folder, main


def _digest_tree(root: Path) -> dict[str, str]:
    return {
        str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def test_category_list_is_large_and_split_70_30() -> None:
    assert len(CATEGORIES) >= 30
    assert set(SEEN_CATEGORIES).isdisjoint(UNSEEN_CATEGORIES)
    assert len(SEEN_CATEGORIES) + len(UNSEEN_CATEGORIES) == len(CATEGORIES)
    assert abs(len(UNSEEN_CATEGORIES) / len(CATEGORIES) - 0.3) < 0.03


def test_same_seed_gives_identical_scenes_and_other_seeds_differ() -> None:
    first, again = generate_scene(7, "seen", 3), generate_scene(7, "seen", 3)
    assert first.scene_id == again.scene_id == scene_id(7, "seen", 3)
    assert len(first.scene_id) == 64
    assert np.array_equal(first.image, again.image)
    assert [p.text for p in first.prompts] == [p.text for p in again.prompts]
    for a, b in zip(first.objects, again.objects, strict=True):
        assert np.array_equal(a.mask, b.mask)
        assert np.array_equal(a.grasps, b.grasps)
    other = generate_scene(8, "seen", 3)
    assert other.scene_id != first.scene_id
    assert not np.array_equal(other.image, first.image)


def test_folders_from_same_seed_are_byte_identical(tmp_path: Path) -> None:
    generate_folder(tmp_path / "a", scenes=4, seed=11, split="seen", workers=1)
    # Through the CLI and two processes: the bytes must not depend on how work was spread.
    assert main(["--out", str(tmp_path / "b"), "--scenes", "4", "--seed", "11", "--split", "seen",
                 "--workers", "2"]) == 0  # fmt: skip
    first, second = _digest_tree(tmp_path / "a"), _digest_tree(tmp_path / "b")
    assert first == second
    assert any(name.startswith("grasp_label_positive/") for name in first)
    assert "benchmark.json" in first


@pytest.mark.parametrize("version", ["1.1.0", "2.0.0"])
@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_grasps_lie_on_their_object_or_part_and_have_sensible_sizes(
    split: str, version: str
) -> None:
    checked = 0
    for index in range(12):
        scene = generate_scene(3, split, index, version=version)
        union = np.zeros(scene.image.shape[:2], int)
        for obj in scene.objects:
            union += obj.mask
            assert obj.mask.sum() > 50
            for grasps, mask in [(obj.grasps, obj.mask)] + [
                (obj.part_grasps[part], obj.part_masks[part]) for part in obj.part_grasps
            ]:
                rows = np.floor(grasps[:, 1]).astype(int)  # continuous pixel coordinates
                cols = np.floor(grasps[:, 0]).astype(int)
                assert mask[rows, cols].all(), f"{obj.category}: grasp centre off its mask"
                assert np.all((grasps[:, 2] >= 6) & (grasps[:, 2] <= 130)), grasps[:, 2]
                assert np.all((grasps[:, 3] >= 4) & (grasps[:, 3] <= 40)), grasps[:, 3]
                assert np.all((grasps[:, 4] >= -np.pi / 2) & (grasps[:, 4] < np.pi / 2))
                checked += len(grasps)
            for part, part_mask in obj.part_masks.items():
                assert not (part_mask & ~obj.mask).any(), f"{obj.category} {part} outside object"
                # Part grasps are a subset of the object's grasps.
                for grasp in obj.part_grasps[part]:
                    assert np.any(np.all(np.isclose(obj.grasps, grasp), axis=1))
        assert union.max() <= 1, "visible instance masks overlap"
    assert checked > 50


def test_antipodal_grasps_close_across_the_narrow_side_of_a_pen() -> None:
    from maskgrasp.data.categories import BY_NAME
    from maskgrasp.data.shapes import place

    pen = BY_NAME["pen"].build(np.random.default_rng(0))
    placed = place(pen, 200, 200, angle=0.6, scale=1.0, mirror=False)
    # The pen's long axis is at 0.6 rad, so every grasp must close at 0.6 + pi/2 (mod pi).
    difference = np.abs(
        np.mod(placed.grasps[:, 4] - (0.6 + np.pi / 2) + np.pi / 2, np.pi) - np.pi / 2
    )
    assert np.all(difference < 1e-6)
    assert np.all(placed.grasps[:, 2] < 20)


def test_split_discipline_and_absent_prompts() -> None:
    # v1's words; generator v2's own discipline is tests/test_data_v2.py
    absent = total = 0
    for index in range(40):
        seen_scene = generate_scene(5, "seen", index, version="1.1.0")
        assert all(obj.category in SEEN_CATEGORIES for obj in seen_scene.objects)
        unseen_scene = generate_scene(5, "unseen", index, version="1.1.0")
        categories = [obj.category for obj in unseen_scene.objects]
        assert any(name in UNSEEN_CATEGORIES for name in categories)
        assert any(name in SEEN_CATEGORIES for name in categories), "no Seen distractor"
        for scene in (seen_scene, unseen_scene):
            in_scene = {obj.category for obj in scene.objects}
            for prompt in scene.prompts:
                total += 1
                if prompt.object_index is None:
                    absent += 1
                    assert prompt.category not in in_scene
                    assert prompt.category.split()[-1] in prompt.text
                else:
                    assert scene.objects[prompt.object_index].category == prompt.category
        for prompt in unseen_scene.prompts:
            assert prompt.category in UNSEEN_CATEGORIES
    assert 0.12 < absent / total < 0.28
