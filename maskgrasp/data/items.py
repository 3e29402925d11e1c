"""One prompt sample from source pixels to the model's input: the item of docs/interfaces.md.

:class:`RawSample` is a prompt at source resolution (image, masks, grasps); :func:`make_item`
letterboxes it to the input size S (maskgrasp.geometry.Letterbox: the S×S square, or with
`resize` FRAME the input a served camera frame gets) with optional augmentation
(horizontal flip with the prompt's left/right swapped, small rotation and zoom, colour jitter),
moving image, masks and grasps together; :func:`collate_samples` stacks items into a batch.
The datasets (maskgrasp.data.dataset) and the view pool (maskgrasp.data.views) build on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD
from maskgrasp.data.prompts import mirror_prompt
from maskgrasp.data.scene import Scene
from maskgrasp.geometry import SQUARE, Letterbox, wrap_angle
from maskgrasp.preprocess import (
    NO_ANTIALIAS,
    letterbox_matrix,
    normalise,
    pixel_centre_warp,
    prefilter,
    reduced,
    warp_image,
)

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
    box: Letterbox, rng: np.random.Generator | None, augment: Augmentation
) -> tuple[np.ndarray, bool, float, float]:
    """3×3 source→input matrix, and the flip, rotation (rad, CCW displayed) and scale in it."""
    width, height = box.width, box.height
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
            [
                cv2.getRotationMatrix2D(
                    (box.input_width / 2, box.input_height / 2), math.degrees(rotation), zoom
                ),
                [0, 0, 1],
            ]
        )
        matrix = turn @ matrix
    return matrix, flip, rotation, box.scale * zoom


def _move_grasps(
    grasps: np.ndarray,
    matrix: np.ndarray,
    flip: bool,
    rotation: float,
    scale: float,
    box: Letterbox,
) -> np.ndarray:
    if len(grasps) == 0:
        return np.zeros((0, 5), np.float32)
    moved = grasps.astype(np.float64).copy()
    centres = np.concatenate([moved[:, :2], np.ones((len(moved), 1))], axis=1) @ matrix.T
    moved[:, :2] = centres[:, :2]
    moved[:, 2:4] *= scale
    # A mirror reflects direction a to pi - a, i.e. -a modulo pi.
    moved[:, 4] = wrap_angle((-moved[:, 4] if flip else moved[:, 4]) + rotation)
    inside = (moved[:, 0] >= 0) & (moved[:, 0] < box.input_width)
    inside &= (moved[:, 1] >= 0) & (moved[:, 1] < box.input_height)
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
    resize: str = SQUARE,
    antialias: float = NO_ANTIALIAS,
) -> dict:
    """Resize (and augment) one raw sample into the item dict of docs/interfaces.md.

    The input is S×S, or with `resize` FRAME the Hi×Wi a served frame of the picture gets
    (a square picture: S×S either way); `antialias` prefilters the picture for the warp's scale
    (maskgrasp.preprocess.prefilter; the masks stay sharp)."""
    augment = augment or Augmentation()
    height, width = raw.image.shape[:2]
    box = Letterbox.fit(width, height, size, resize)
    input_width, input_height = box.input_width, box.input_height
    matrix, flip, rotation, scale = _affine(box, rng, augment)
    source, reduction = prefilter(raw.image, scale, antialias)
    image = warp_image(source, reduced(matrix, reduction), input_width, input_height)
    if augment.enabled and rng is not None:
        image = _jitter(image, rng, augment)
    normalised = normalise(image, _MEAN, _STD)  # [3, Hi, Wi]
    masks = [*raw.instance_masks, raw.target_mask]
    if masks:
        stacked = np.stack(masks, axis=2).astype(np.float32)  # [H, W, I+1]
        # warpAffine handles at most 4 channels at a time.
        warped = np.concatenate(
            [
                cv2.warpAffine(
                    stacked[:, :, i : i + 4],
                    pixel_centre_warp(matrix),
                    (input_width, input_height),
                    flags=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT,
                ).reshape(input_height, input_width, -1)
                for i in range(0, stacked.shape[2], 4)
            ],
            axis=2,
        )  # [Hi, Wi, I+1]
        binary = (warped > 0.5).astype(np.float32).transpose(2, 0, 1)  # [I+1, Hi, Wi]
    else:
        binary = np.zeros((1, input_height, input_width), np.float32)
    prompt = mirror_prompt(raw.prompt) if flip else raw.prompt
    return {
        "image": torch.from_numpy(normalised),
        "prompt": prompt,
        "gt_present": bool(raw.present),
        "gt_grasps": torch.from_numpy(
            _move_grasps(raw.target_grasps, matrix, flip, rotation, scale, box)
        ),
        "gt_all_grasps": torch.from_numpy(
            _move_grasps(raw.all_grasps, matrix, flip, rotation, scale, box)
        ),
        "gt_instance_masks": torch.from_numpy(np.ascontiguousarray(binary[:-1])),
        "gt_target_mask": torch.from_numpy(np.ascontiguousarray(binary[-1])),
        "sample_id": raw.sample_id,
        "category": raw.category,
        "flipped": flip,
        "input_matrix": matrix,  # source -> input pixels (maskgrasp.data.views moves labels by it)
    }


def pad_ragged(tensors: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Ragged [N_i, ...] tensors -> zero-padded [B, N_max, ...] float32 and validity [B, N_max]."""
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
        batch[key], batch[f"{key}_valid"] = pad_ragged([item[key] for item in items])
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


def jpeg_roundtrip(image: np.ndarray) -> np.ndarray:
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
