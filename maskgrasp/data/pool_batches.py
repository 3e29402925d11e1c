"""Training batches read from a built view pool (maskgrasp.data.pool): the dataset that draws one
prompt per view and epoch, the collate that stacks its items, and the two conversions the
batch goes through (flat cached feature rows -> FrozenFeatures for the trainer; id maps -> the
on-the-fly form of masks, which the tests compare with).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from maskgrasp.data.items import pad_ragged
from maskgrasp.data.novel_names import NovelNames, UnknownNouns
from maskgrasp.data.pool import ViewSource
from maskgrasp.data.views import BACKGROUND, prompt_targets, prompt_text
from maskgrasp.model.maskgrasp import FrozenFeatures


class PoolDataset(Dataset):
    """Training samples of a built pool: item `epoch * V + view` is one prompt of that view.

    The prompt is drawn from (seed, epoch, view), so a resumed run or another rank draws the
    same one; items carry the cached frozen features instead of an image. With `novel`, the
    prompts that name its categories say a novel word instead, and with `unknown` some prompts
    name their target by its colour and a novel word (maskgrasp.data.novel_names).
    """

    def __init__(
        self,
        pool: ViewSource,
        seed: int,
        novel: NovelNames | None = None,
        unknown: UnknownNouns | None = None,
    ):
        self.pool, self.seed, self.novel, self.unknown = pool, seed, novel, unknown
        self.meta = pool.feature_meta()
        if unknown is not None and not pool.prompts_carry_colours():
            raise ValueError(
                "data.unknown_nouns needs the prompts' target colours, which this pool's "
                "prompts lack (built before they were stored): delete the pool and rebuild"
            )

    def __len__(self) -> int:
        return self.pool.recipe.num_views

    def __getitem__(self, index: int) -> dict[str, Any]:
        epoch, view = divmod(int(index), len(self))
        k = self.pool.recipe.views_per_scene
        # A scene with nothing to ask for (no object left graspable, no absent prompt) lends
        # its place to the next scene's view, as the on-the-fly dataset does.
        while not (prompts := self.pool.scene_prompts(view // k)):
            view = (view + k) % len(self)
        rng = np.random.default_rng([self.seed, epoch, view, 17])
        prompt = prompts[int(rng.integers(len(prompts)))]
        read = self.pool.read_view(view, self.meta)
        target, every = prompt_targets(read.grasps, prompt)
        text = prompt_text(prompt, read.flipped)
        if self.novel is not None:
            text = self.novel.rename(text, rng)
        if self.unknown is not None:
            text = self.unknown.rename(text, prompt, rng)
        return {
            "frozen": torch.from_numpy(read.features),
            "gt_instance_ids": torch.from_numpy(read.instance_ids),
            "prompt": text,
            "gt_present": prompt.object_index is not None,
            "gt_grasps": torch.from_numpy(np.ascontiguousarray(target)),
            "gt_all_grasps": torch.from_numpy(np.ascontiguousarray(every)),
            "sample_id": f"v{view}",
            "category": prompt.category,
        }


def split_frozen(
    frozen: torch.Tensor, shapes: list[tuple[int, ...]], channels_last: bool = False
) -> FrozenFeatures:
    """Flat cached rows [B,F] (each tensor stored channels-last) -> float32 FrozenFeatures.

    One copy per tensor, straight into float32 and the model's memory format.
    """
    tensors, offset = [], 0
    for channels, height, width in shapes:
        size = channels * height * width
        stored = frozen[:, offset : offset + size].reshape(-1, height, width, channels)  # [B,H,W,C]
        tensor = stored.permute(0, 3, 1, 2).float()  # [B,C,H,W], channels-last strides
        tensors.append(tensor if channels_last else tensor.contiguous())
        offset += size
    return FrozenFeatures(tensors[:4], tensors[4] if len(tensors) > 4 else None)


def collate_pool(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack pool items; the ragged grasp lists are zero-padded with `*_valid` masks."""
    batch: dict[str, Any] = {
        "frozen": torch.stack([item["frozen"] for item in items]),
        "gt_instance_ids": torch.stack([item["gt_instance_ids"] for item in items]),
        "prompt": [item["prompt"] for item in items],
        "gt_present": torch.tensor([item["gt_present"] for item in items], dtype=torch.bool),
        "sample_id": [item["sample_id"] for item in items],
        "category": [item["category"] for item in items],
    }
    for key in ("gt_grasps", "gt_all_grasps"):
        tensors = [item[key].reshape(-1, 5) for item in items]
        batch[key], batch[f"{key}_valid"] = pad_ragged(tensors)
    return batch


def ids_to_masks(instance_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Id maps [B,S,S] -> binary masks [B,I,S,S] and validity [B,I] (the on-the-fly form)."""
    ids = instance_ids.long()
    count = int(ids.masked_fill(ids == BACKGROUND, -1).max()) + 1
    objects = torch.arange(max(count, 0), device=ids.device)
    masks = (ids[:, None] == objects[None, :, None, None]).float()  # [B,I,S,S]
    return masks, masks.flatten(2).any(-1)
