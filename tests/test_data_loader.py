"""Grasp-Anything(++) loader and checker on a fixture written in the exact published layout.

The fixture (built in a tmp dir) has real .jpg, .pt (torch.save), .npy and .pkl files and no
files of our own additions, plus hostile variants: pickles and tensors whose __reduce__ would
run os.system. Run: pytest tests/test_data_loader.py
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD
from maskgrasp.data.check import check_folder
from maskgrasp.data.dataset import GraspAnythingDataset, SyntheticSceneDataset
from maskgrasp.data.items import collate_samples
from maskgrasp.data.layout import DataError, index_folder, safe_unpickle
from maskgrasp.data.synth import generate_folder

SCENE_A = "a" * 64
SCENE_B = "b" * 64
REPOSITORY = Path(__file__).resolve().parents[1]


def _write_published_layout(root: Path) -> None:
    for folder in ("image", "mask", "grasp_label_positive", "grasp_label_negative",
                   "scene_description", "grasp_instructions", "part_mask"):  # fmt: skip
        (root / folder).mkdir(parents=True)
    for scene, colour in ((SCENE_A, (30, 60, 200)), (SCENE_B, (200, 60, 30))):
        image = np.full((416, 416, 3), 180, np.uint8)
        cv2.rectangle(image, (100, 150), (220, 190), colour, -1)
        cv2.circle(image, (320, 300), 40, (40, 200, 40), -1)
        assert cv2.imwrite(str(root / "image" / f"{scene}.jpg"), image)
        with (root / "scene_description" / f"{scene}.pkl").open("wb") as handle:
            pickle.dump(("A knife and an apple on a table.", ["knife", "apple"]), handle)
        knife = np.zeros((416, 416), bool)
        knife[150:191, 100:221] = True
        apple = np.zeros((416, 416), bool)
        cv2.circle(apple.view(np.uint8), (320, 300), 40, 1, -1)
        np.save(root / "mask" / f"{scene}_0.npy", knife)
        np.save(root / "mask" / f"{scene}_1.npy", apple)
        # quality, x, y, w, h, theta° (label convention: theta = -degrees(our angle)).
        knife_grasps = torch.tensor([[1.0, 130, 170, 50, 15, 90.0], [1.0, 200, 170, 50, 15, -90.0]])
        torch.save(knife_grasps, root / "grasp_label_positive" / f"{scene}_0.pt")
        torch.save(
            torch.tensor([[1.0, 320, 300, 90, 20, 30.0]]),
            root / "grasp_label_positive" / f"{scene}_1.pt",
        )
        torch.save(
            torch.tensor([[0.0, 160, 170, 130, 15, 0.0]]),
            root / "grasp_label_negative" / f"{scene}_0.pt",
        )
        torch.save(knife_grasps[:1], root / "grasp_label_positive" / f"{scene}_0_handle.pt")
        handle_mask = knife.copy()
        handle_mask[:, 160:] = False
        np.save(root / "part_mask" / f"{scene}_0_handle.npy", handle_mask)
        with (root / "grasp_instructions" / f"{scene}_0_handle.pkl").open("wb") as handle:
            pickle.dump("Pick up the knife by its handle.", handle)


class _Hostile:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def published(tmp_path: Path) -> Path:
    root = tmp_path / "grasp_anything"
    _write_published_layout(root)
    return root


def test_index_reads_instructions_and_builds_name_prompts(published: Path) -> None:
    index = index_folder(published)
    assert index.scenes == [SCENE_A, SCENE_B]
    by_id = {sample.sample_id: sample for sample in index.samples}
    part = by_id[f"{SCENE_A}_0_handle"]
    assert (part.prompt, part.part, part.kind) == (
        "Pick up the knife by its handle.",
        "handle",
        "part",
    )
    # Only objects without any instruction get a prompt made from their name.
    assert f"{SCENE_A}_0" not in by_id
    assert by_id[f"{SCENE_A}_1"].prompt == "Give me the apple."
    assert len(index.samples) == 4


def test_items_follow_the_interface_and_map_grasps_to_input_pixels(published: Path) -> None:
    dataset = GraspAnythingDataset(published, input_size=224)
    items = {dataset.samples[i].sample_id: dataset[i] for i in range(len(dataset))}
    part = items[f"{SCENE_A}_0_handle"]
    assert part["image"].dtype == torch.float32 and part["image"].shape == (3, 224, 224)
    assert part["prompt"] == "Pick up the knife by its handle." and part["gt_present"] is True
    assert part["category"] == "knife"
    scale = 224 / 416
    # The part prompt is scored on the part's single grasp, not the knife's two.
    expected = np.array([[130 * scale, 170 * scale, 50 * scale, 15 * scale, -np.pi / 2]])
    np.testing.assert_allclose(part["gt_grasps"].numpy(), expected, rtol=1e-5, atol=1e-4)
    assert part["gt_all_grasps"].shape == (3, 5)
    assert part["gt_instance_masks"].shape == (2, 224, 224)
    target = part["gt_target_mask"].numpy()
    assert (
        target[int(170 * scale), int(130 * scale)] == 1
        and target[int(170 * scale), int(210 * scale)] == 0
    )
    apple = items[f"{SCENE_A}_1"]
    np.testing.assert_allclose(apple["gt_grasps"][0, 4].item(), -np.pi / 6, atol=1e-6)
    # Normalised with the exported ImageNet constants: the grey background (180) comes back.
    pixel = apple["image"][:, 5, 5].numpy() * np.array(IMAGENET_STD) + np.array(IMAGENET_MEAN)
    np.testing.assert_allclose(pixel * 255, [180, 180, 180], atol=4)
    batch = collate_samples(list(items.values()))
    assert batch["image"].shape == (4, 3, 224, 224)
    assert batch["gt_grasps"].shape == (4, 1, 5) and batch["gt_grasps_valid"].all()
    assert batch["gt_instance_masks"].shape == (4, 2, 224, 224)
    assert batch["gt_present"].dtype == torch.bool


def test_split_file_selects_objects(published: Path, tmp_path: Path) -> None:
    split = tmp_path / "seen.obj"
    with split.open("wb") as handle:
        pickle.dump([f"{SCENE_B}_1", f"{SCENE_A}_0"], handle)
    dataset = GraspAnythingDataset(published, split_file=split)
    assert sorted(s.sample_id for s in dataset.samples) == [f"{SCENE_A}_0_handle", f"{SCENE_B}_1"]


def test_hostile_pickle_is_refused_without_running(published: Path, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    hostile = published / "scene_description" / f"{SCENE_B}.pkl"
    with hostile.open("wb") as handle:
        pickle.dump(("caption", [_Hostile(marker)]), handle)
    with pytest.raises(DataError, match=str(hostile)):
        index_folder(published)
    with pytest.raises(DataError, match="refused"):
        safe_unpickle(hostile)
    report = check_folder(published)
    assert report.exit_status == 1
    assert any(str(hostile) in problem and "refused" in problem for problem in report.problems)
    assert not marker.exists()
    # The payload is live: a plain pickle.load would have run it.
    pickle.loads(hostile.read_bytes())
    assert marker.exists()


def test_hostile_tensor_file_is_refused_without_running(published: Path, tmp_path: Path) -> None:
    marker = tmp_path / "pwned_pt"
    hostile = published / "grasp_label_positive" / f"{SCENE_A}_1.pt"
    torch.save({"grasps": _Hostile(marker)}, hostile)
    assert not marker.exists()
    dataset = GraspAnythingDataset(published)
    with pytest.raises(DataError, match=str(hostile)):
        dataset[[s.sample_id for s in dataset.samples].index(f"{SCENE_A}_1")]
    report = check_folder(published)
    assert any(str(hostile) in problem for problem in report.problems)
    assert not marker.exists()


def _run_check(folder: Path) -> tuple[int, dict]:
    result = subprocess.run(
        [sys.executable, "-m", "maskgrasp.data", "check", str(folder), "--json"],
        capture_output=True, text=True, cwd=REPOSITORY, timeout=120,
    )  # fmt: skip
    return result.returncode, json.loads(result.stdout)


def test_checker_cli_counts_and_problems(published: Path, tmp_path: Path) -> None:
    status, clean = _run_check(published)
    assert status == 0, clean["problems"]
    counts = clean["counts"]
    assert (counts["scenes"], counts["objects"], counts["instructions"], counts["grasps"]) == (
        2,
        4,
        2,
        6,
    )
    assert clean["problems"] == []
    (published / "mask" / f"{SCENE_B}_1.npy").unlink()
    np.save(published / "mask" / f"{SCENE_B}_0.npy", np.zeros((100, 100), bool))
    torch.save(torch.zeros(3, 4), published / "grasp_label_positive" / f"{SCENE_A}_1.pt")
    status, broken = _run_check(published)
    assert status == 1
    text = "\n".join(broken["problems"])
    assert f"{SCENE_B}_1.npy: missing file" in text
    assert f"{SCENE_B}_0.npy: expected a mask of shape (416, 416)" in text
    assert f"{SCENE_A}_1.pt: expected shape [N, 6]" in text
    empty = tmp_path / "empty"
    (empty / "image").mkdir(parents=True)
    status, unusable = _run_check(empty)
    assert status == 2 and unusable["usable"] is False


def test_generated_folder_loads_with_augmentation_consistent(tmp_path: Path) -> None:
    info = generate_folder(tmp_path / "synth", scenes=6, seed=21, split="seen", workers=1)
    assert info["generator_version"] and info["counts"]["prompts"] > 0
    assert check_folder(tmp_path / "synth").exit_status == 0
    dataset = GraspAnythingDataset(tmp_path / "synth", input_size=224, augment=True, seed=1)
    assert len(dataset) == info["counts"]["prompts"]
    absent = [i for i, s in enumerate(dataset.samples) if not s.present]
    assert absent and dataset[absent[0]]["gt_grasps"].shape == (0, 5)
    assert dataset[absent[0]]["gt_target_mask"].sum() == 0
    on_mask = total = 0
    for position in range(len(dataset)):
        item = dataset[position]
        mask = item["gt_target_mask"].numpy()
        for x, y, *_ in item["gt_grasps"].numpy():
            total += 1
            row, col = int(np.floor(y)), int(np.floor(x))  # continuous pixel coordinates
            on_mask += bool(mask[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2].any())
    assert total > 10 and on_mask / total > 0.97


def test_flip_swaps_left_and_right_in_the_prompt() -> None:
    from maskgrasp.data.prompts import mirror_prompt

    assert mirror_prompt("Give me the mug on the left.") == "Give me the mug on the right."
    assert mirror_prompt("Left of the rightmost pen") == "Right of the leftmost pen"


def test_on_the_fly_dataset_is_deterministic() -> None:
    dataset = SyntheticSceneDataset(seed=0, num_scenes=10, split="seen", input_size=128)
    first, second = dataset[4], dataset[4]
    assert first["prompt"] == second["prompt"]
    assert torch.equal(first["image"], second["image"])
    assert torch.equal(first["gt_grasps"], second["gt_grasps"])
    assert first["image"].shape == (3, 128, 128)
