"""Torch datasets of prompt samples (docs/interfaces.md "Data samples").

* :class:`GraspAnythingDataset` reads a folder in the Grasp-Anything(++) layout (ours or the
  published one), optionally restricted to Seen or Unseen by split files or categories;
* :class:`SyntheticSceneDataset` renders scene ``i`` of a (seed, split) stream in memory
  (map-style, one prompt per scene per epoch); :class:`SyntheticPromptStream` yields every
  prompt of each rendered scene (iterable, sharded over DataLoader workers).

Each sample becomes an item by maskgrasp.data.items.make_item (letterbox to the model input,
optional augmentation). Run ``python -m maskgrasp.data.dataset DIR`` to print one batch's shapes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from maskgrasp.data.items import (
    Augmentation,
    RawSample,
    collate_samples,
    jpeg_roundtrip,
    make_item,
    raw_from_scene,
)
from maskgrasp.data.layout import (
    DataError,
    SampleRecord,
    hashed_unseen,
    index_folder,
    read_grasp_labels,
    read_mask,
    read_split_ids,
    unseen_categories,
)
from maskgrasp.data.scene import generate_scene
from maskgrasp.imageio import ImageDecodeError, read_image
from maskgrasp.preprocess import NO_ANTIALIAS

__all__ = ["GraspAnythingDataset", "SyntheticPromptStream", "SyntheticSceneDataset"]


class GraspAnythingDataset(Dataset):
    """Prompt samples of a Grasp-Anything(++) folder; `split` keeps only Seen or Unseen."""

    def __init__(
        self,
        root: str | Path,
        input_size: int = 224,
        augment: bool = False,
        split: str | None = None,
        split_file: str | Path | None = None,
        seed: int = 0,
        antialias: float = NO_ANTIALIAS,
    ):
        self.index = index_folder(Path(root))
        self.input_size, self.antialias = input_size, antialias
        self.augment = Augmentation(enabled=augment)
        self.seed = seed
        self.epoch = 0
        samples = self.index.samples
        if split_file is not None:
            ids = read_split_ids(Path(split_file))
            samples = [s for s in samples if s.present and f"{s.scene}_{s.object_index}" in ids]
        elif split is not None:
            if split not in ("seen", "unseen"):
                raise ValueError(f"split must be seen or unseen, got {split!r}")
            declared = unseen_categories(self.index)

            def is_unseen(name: str) -> bool:
                return name in declared if declared is not None else hashed_unseen(name)

            samples = [s for s in samples if is_unseen(s.category) == (split == "unseen")]
        self.samples: list[SampleRecord] = samples

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def raw(self, position: int) -> RawSample:
        record = self.samples[position]
        root = self.index.root
        image_path = root / "image" / f"{record.scene}.jpg"
        # The one decoder of training, evaluation and serving (maskgrasp.imageio).
        try:
            image = read_image(image_path)
        except ImageDecodeError:
            raise DataError(f"{image_path}: missing or undecodable image") from None
        shape = image.shape[:2]
        names = self.index.object_names[record.scene]
        masks, grasps = [], []
        for obj in range(len(names)):
            stem = f"{record.scene}_{obj}"
            masks.append(read_mask(root / "mask" / f"{stem}.npy", shape))
            label = root / "grasp_label_positive" / f"{stem}.pt"
            grasps.append(read_grasp_labels(label) if label.is_file() else np.zeros((0, 5)))
        all_grasps = np.concatenate(grasps) if grasps else np.zeros((0, 5))
        if record.object_index is None:
            target, target_mask = np.zeros((0, 5)), np.zeros(shape, bool)
        elif record.part is not None:
            stem = f"{record.scene}_{record.object_index}_{record.part}"
            target = read_grasp_labels(root / "grasp_label_positive" / f"{stem}.pt")
            part_mask = root / "part_mask" / f"{stem}.npy"
            # Published Grasp-Anything++ may lack a part mask: fall back to the object's.
            target_mask = (
                read_mask(part_mask, shape) if part_mask.is_file() else masks[record.object_index]
            )
        else:
            target, target_mask = grasps[record.object_index], masks[record.object_index]
        return RawSample(
            image,
            record.prompt,
            record.present,
            target,
            all_grasps,
            masks,
            target_mask,
            record.sample_id,
            record.category,
        )

    def __getitem__(self, position: int) -> dict:
        rng = (
            np.random.default_rng([self.seed, self.epoch, position])
            if self.augment.enabled
            else None
        )
        return make_item(
            self.raw(position), self.input_size, self.augment, rng, antialias=self.antialias
        )


class SyntheticSceneDataset(Dataset):
    """Scene i of the (seed, split) stream, rendered on demand; one of its prompts per epoch."""

    def __init__(
        self,
        seed: int = 0,
        num_scenes: int = 100_000,
        split: str = "seen",
        input_size: int = 224,
        augment: bool = True,
        jpeg: bool = True,
        generator: str | None = None,
        antialias: float = NO_ANTIALIAS,
    ):
        self.seed, self.num_scenes, self.split = seed, num_scenes, split
        self.input_size, self.jpeg, self.generator = input_size, jpeg, generator
        self.antialias = antialias
        self.augment = Augmentation(enabled=augment)
        self.epoch = 0

    def __len__(self) -> int:
        return self.num_scenes

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, position: int) -> dict:
        scene = generate_scene(self.seed, self.split, position, version=self.generator)
        if self.jpeg:
            scene.image = jpeg_roundtrip(scene.image)
        rng = np.random.default_rng([self.seed, self.epoch, position, 7])
        if not scene.prompts:  # a scene with nothing graspable and no absent prompt: try the next
            return self[(position + 1) % self.num_scenes]
        raw = raw_from_scene(scene, int(rng.integers(len(scene.prompts))))
        return make_item(
            raw,
            self.input_size,
            self.augment,
            rng if self.augment.enabled else None,
            antialias=self.antialias,
        )


class SyntheticPromptStream(IterableDataset):
    """Every prompt of scenes start, start+1, ... (forever when stop is None), split over workers."""

    def __init__(
        self,
        seed: int = 0,
        split: str = "seen",
        input_size: int = 224,
        augment: bool = True,
        start: int = 0,
        stop: int | None = None,
        jpeg: bool = True,
    ):
        self.seed, self.split, self.input_size = seed, split, input_size
        self.augment = Augmentation(enabled=augment)
        self.start, self.stop, self.jpeg = start, stop, jpeg

    def __iter__(self):  # type: ignore[no-untyped-def]
        worker = get_worker_info()
        offset, step = (worker.id, worker.num_workers) if worker is not None else (0, 1)
        position = self.start + offset
        while self.stop is None or position < self.stop:
            scene = generate_scene(self.seed, self.split, position)
            if self.jpeg:
                scene.image = jpeg_roundtrip(scene.image)
            rng = np.random.default_rng([self.seed, position, 11])
            for prompt_index in range(len(scene.prompts)):
                raw = raw_from_scene(scene, prompt_index)
                yield make_item(
                    raw, self.input_size, self.augment, rng if self.augment.enabled else None
                )
            position += step


if __name__ == "__main__":
    dataset = (
        GraspAnythingDataset(sys.argv[1])
        if len(sys.argv) > 1
        else SyntheticSceneDataset(num_scenes=4)
    )
    batch = collate_samples([dataset[i] for i in range(min(4, len(dataset)))])
    for name, value in batch.items():
        print(f"{name:24s}", tuple(value.shape) if isinstance(value, torch.Tensor) else value)
