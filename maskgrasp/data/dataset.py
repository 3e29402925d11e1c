"""Torch datasets of prompt samples (docs/interfaces.md "Data samples") and their collate.

* :class:`GraspAnythingDataset` reads a folder in the Grasp-Anything(++) layout (ours or the
  published one), optionally restricted to Seen or Unseen by split files or categories;
* :class:`SyntheticSceneDataset` renders scene ``i`` of a (seed, split) stream in memory
  (map-style, one prompt per scene per epoch); :class:`SyntheticPromptStream` yields every
  prompt of each rendered scene (iterable, sharded over DataLoader workers).

Items are resized from the source resolution to the model input S (aspect-preserving
letterbox, maskgrasp.geometry.Letterbox) with optional augmentation: horizontal flip (the
prompt's left/right swapped), small rotation and zoom, colour jitter; image, masks and grasps
move together. Run ``python -m maskgrasp.data.dataset DIR`` to print one batch's shapes.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD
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
from maskgrasp.data.prompts import mirror_prompt
from maskgrasp.data.scene import Scene, generate_scene
from maskgrasp.geometry import Letterbox, wrap_angle
from maskgrasp.imageio import ImageDecodeError, read_image
from maskgrasp.preprocess import letterbox_matrix, normalise, pixel_centre_warp, warp_image

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "GraspAnythingDataset",
    "SyntheticPromptStream",
    "SyntheticSceneDataset",
    "collate_samples",
    "make_item",
]
_MEAN = np.array(IMAGENET_MEAN, np.float32)
_STD = np.array(IMAGENET_STD, np.float32)


@dataclass
class RawSample:
    """One prompt at source resolution, before resizing and augmentation."""

    image: np.ndarray  # uint8 [H, W, 3] RGB
    prompt: str
    present: bool
    target_grasps: np.ndarray  # [G, 5] our convention, source pixels
    all_grasps: np.ndarray  # [A, 5]
    instance_masks: list[np.ndarray]  # bool [H, W] each
    target_mask: np.ndarray  # bool [H, W]
    sample_id: str
    category: str


@dataclass(frozen=True)
class Augmentation:
    enabled: bool = False
    flip_probability: float = 0.5
    max_rotation_deg: float = 15.0
    zoom: tuple[float, float] = (0.9, 1.1)
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2


def _affine(
    width: int, height: int, size: int, rng: np.random.Generator | None, augment: Augmentation
) -> tuple[np.ndarray, bool, float, float]:
    """3×3 source→input matrix, and the flip, rotation (rad, CCW displayed) and scale in it."""
    box = Letterbox.fit(width, height, size)
    matrix = letterbox_matrix(box, width, height)
    flip, rotation, zoom = False, 0.0, 1.0
    if augment.enabled and rng is not None:
        flip = bool(rng.random() < augment.flip_probability)
        rotation = math.radians(rng.uniform(-augment.max_rotation_deg, augment.max_rotation_deg))
        zoom = float(rng.uniform(*augment.zoom))
    if flip:
        mirror = np.array([[-1.0, 0, width], [0, 1, 0], [0, 0, 1]])
        matrix = matrix @ mirror
    if rotation or zoom != 1.0:
        # getRotationMatrix2D turns counter-clockwise as displayed, like our angles.
        turn = np.vstack(
            [cv2.getRotationMatrix2D((size / 2, size / 2), math.degrees(rotation), zoom), [0, 0, 1]]
        )
        matrix = turn @ matrix
    return matrix, flip, rotation, box.scale * zoom


def _move_grasps(
    grasps: np.ndarray, matrix: np.ndarray, flip: bool, rotation: float, scale: float, size: int
) -> np.ndarray:
    if len(grasps) == 0:
        return np.zeros((0, 5), np.float32)
    moved = grasps.astype(np.float64).copy()
    centres = np.concatenate([moved[:, :2], np.ones((len(moved), 1))], axis=1) @ matrix.T
    moved[:, :2] = centres[:, :2]
    moved[:, 2:4] *= scale
    # A mirror reflects direction a to pi - a, i.e. -a modulo pi.
    moved[:, 4] = wrap_angle((-moved[:, 4] if flip else moved[:, 4]) + rotation)
    inside = (moved[:, 0] >= 0) & (moved[:, 0] < size) & (moved[:, 1] >= 0) & (moved[:, 1] < size)
    return moved[inside].astype(np.float32)


def _jitter(image: np.ndarray, rng: np.random.Generator, augment: Augmentation) -> np.ndarray:
    brightness = rng.uniform(1 - augment.brightness, 1 + augment.brightness)
    contrast = rng.uniform(1 - augment.contrast, 1 + augment.contrast)
    saturation = rng.uniform(1 - augment.saturation, 1 + augment.saturation)
    grey = image.mean(axis=2, keepdims=True)
    image = grey + (image - grey) * saturation
    image = (image - image.mean()) * contrast + image.mean()
    return np.clip(image * brightness, 0, 255)


def make_item(
    raw: RawSample,
    size: int = 224,
    augment: Augmentation | None = None,
    rng: np.random.Generator | None = None,
) -> dict:
    """Resize (and augment) one raw sample into the item dict of docs/interfaces.md."""
    augment = augment or Augmentation()
    height, width = raw.image.shape[:2]
    matrix, flip, rotation, scale = _affine(width, height, size, rng, augment)
    image = warp_image(raw.image, matrix, size)
    if augment.enabled and rng is not None:
        image = _jitter(image, rng, augment)
    normalised = normalise(image, _MEAN, _STD)  # [3, S, S]
    masks = [*raw.instance_masks, raw.target_mask]
    if masks:
        stacked = np.stack(masks, axis=2).astype(np.float32)  # [H, W, I+1]
        # warpAffine handles at most 4 channels at a time.
        warped = np.concatenate(
            [
                cv2.warpAffine(
                    stacked[:, :, i : i + 4],
                    pixel_centre_warp(matrix),
                    (size, size),
                    flags=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT,
                ).reshape(size, size, -1)
                for i in range(0, stacked.shape[2], 4)
            ],
            axis=2,
        )  # [S, S, I+1]
        binary = (warped > 0.5).astype(np.float32).transpose(2, 0, 1)  # [I+1, S, S]
    else:
        binary = np.zeros((1, size, size), np.float32)
    prompt = mirror_prompt(raw.prompt) if flip else raw.prompt
    return {
        "image": torch.from_numpy(normalised),
        "prompt": prompt,
        "gt_present": bool(raw.present),
        "gt_grasps": torch.from_numpy(
            _move_grasps(raw.target_grasps, matrix, flip, rotation, scale, size)
        ),
        "gt_all_grasps": torch.from_numpy(
            _move_grasps(raw.all_grasps, matrix, flip, rotation, scale, size)
        ),
        "gt_instance_masks": torch.from_numpy(np.ascontiguousarray(binary[:-1])),
        "gt_target_mask": torch.from_numpy(np.ascontiguousarray(binary[-1])),
        "sample_id": raw.sample_id,
        "category": raw.category,
        "flipped": flip,
        "input_matrix": matrix,  # source -> input pixels (maskgrasp.data.views moves labels by it)
    }


def _pad(tensors: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    longest = max((len(t) for t in tensors), default=0)
    shape = tensors[0].shape[1:]
    padded = torch.zeros((len(tensors), longest, *shape), dtype=torch.float32)
    valid = torch.zeros((len(tensors), longest), dtype=torch.bool)
    for row, tensor in enumerate(tensors):
        padded[row, : len(tensor)] = tensor
        valid[row, : len(tensor)] = True
    return padded, valid


def collate_samples(items: list[dict]) -> dict:
    """Stack items into a batch; ragged fields are zero-padded with a `*_valid` bool mask."""
    batch: dict = {
        "image": torch.stack([item["image"] for item in items]),
        "prompt": [item["prompt"] for item in items],
        "gt_present": torch.tensor([item["gt_present"] for item in items], dtype=torch.bool),
        "gt_target_mask": torch.stack([item["gt_target_mask"] for item in items]),
        "sample_id": [item["sample_id"] for item in items],
        "category": [item["category"] for item in items],
    }
    for key in ("gt_grasps", "gt_all_grasps", "gt_instance_masks"):
        batch[key], batch[f"{key}_valid"] = _pad([item[key] for item in items])
    return batch


def raw_from_scene(scene: Scene, prompt_index: int) -> RawSample:
    """A RawSample for one prompt of an in-memory synthetic scene."""
    prompt = scene.prompts[prompt_index]
    objects = scene.objects
    all_grasps = np.concatenate([o.grasps for o in objects]) if objects else np.zeros((0, 5))
    empty = np.zeros(scene.image.shape[:2], bool)
    if prompt.object_index is None:
        target, mask = np.zeros((0, 5)), empty
        sample_id = f"{scene.scene_id}_absent_{prompt_index - _present_count(scene)}"
    else:
        obj = objects[prompt.object_index]
        target = obj.part_grasps[prompt.part] if prompt.part else obj.grasps
        mask = obj.part_masks[prompt.part] if prompt.part else obj.mask
        suffix = f"_{prompt.part}" if prompt.part else ""
        sample_id = f"{scene.scene_id}_{prompt.object_index}{suffix}"
    return RawSample(
        scene.image,
        prompt.text,
        prompt.object_index is not None,
        target,
        all_grasps,
        [o.mask for o in objects],
        mask,
        sample_id,
        prompt.category,
    )


def _present_count(scene: Scene) -> int:
    return sum(prompt.object_index is not None for prompt in scene.prompts)


def _jpeg_roundtrip(image: np.ndarray) -> np.ndarray:
    """Match the on-disk test sets, whose images went through JPEG."""
    ok, encoded = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
    if decoded is None:
        raise RuntimeError("JPEG decoding failed")
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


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
    ):
        self.index = index_folder(Path(root))
        self.input_size = input_size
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
        return make_item(self.raw(position), self.input_size, self.augment, rng)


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
    ):
        self.seed, self.num_scenes, self.split = seed, num_scenes, split
        self.input_size, self.jpeg, self.generator = input_size, jpeg, generator
        self.augment = Augmentation(enabled=augment)
        self.epoch = 0

    def __len__(self) -> int:
        return self.num_scenes

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, position: int) -> dict:
        scene = generate_scene(self.seed, self.split, position, version=self.generator)
        if self.jpeg:
            scene.image = _jpeg_roundtrip(scene.image)
        rng = np.random.default_rng([self.seed, self.epoch, position, 7])
        if not scene.prompts:  # a scene with nothing graspable and no absent prompt: try the next
            return self[(position + 1) % self.num_scenes]
        raw = raw_from_scene(scene, int(rng.integers(len(scene.prompts))))
        return make_item(raw, self.input_size, self.augment, rng if self.augment.enabled else None)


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
                scene.image = _jpeg_roundtrip(scene.image)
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
