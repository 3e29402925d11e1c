"""The training data stream: an endless, resumable, rank-sharded order of on-the-fly scenes.

`make_loader(recipe, ...)` renders scenes of `SyntheticSceneDataset` in DataLoader workers, in
the order of `StepSampler`: epoch e is a seeded permutation, and a run resumed at step s (or
one rank of a DistributedDataParallel run) starts exactly where it would have been. Used by
maskgrasp.train; ``python -m pytest -q tests/test_train.py`` checks resumption.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler

from maskgrasp.data.dataset import GraspAnythingDataset, SyntheticSceneDataset
from maskgrasp.data.items import collate_samples


class StepSampler(Sampler[int]):
    """An endless, resumable order: epoch e is a seeded permutation; rank r takes its share."""

    def __init__(
        self,
        size: int,
        batch_size: int,
        seed: int,
        rank: int,
        world: int,
        step: int,
        dataset: Any = None,
        encode_epoch: bool = False,
    ):
        self.size, self.batch_size, self.seed, self.dataset = size, batch_size, seed, dataset
        self.rank, self.world, self.start_step = rank, world, step
        # Yield epoch * size + index, so datasets in DataLoader workers (which never see
        # set_epoch) can still draw per-epoch choices (maskgrasp.data.pool.PoolDataset).
        self.encode_epoch = encode_epoch

    def __iter__(self) -> Iterator[int]:
        position = (self.start_step * self.world + self.rank) * self.batch_size
        while True:
            for offset in range(self.batch_size):
                index = position + offset
                epoch, within = divmod(index, self.size)
                # One permutation per epoch, recomputed lazily: cheap for the sizes used here.
                if getattr(self, "_epoch", None) != epoch:
                    self._epoch, self._order = epoch, epoch_order(self.size, self.seed, epoch)
                    # Another prompt of each scene next epoch (effective with workers = 0,
                    # i.e. small scene sets; large runs never finish an epoch).
                    if self.dataset is not None and hasattr(self.dataset, "set_epoch"):
                        self.dataset.set_epoch(epoch)
                yield int(self._order[within]) + (epoch * self.size if self.encode_epoch else 0)
            position += self.world * self.batch_size

    def __len__(self) -> int:
        return sys.maxsize


def epoch_order(size: int, seed: int, epoch: int) -> torch.Tensor:
    """The permutation StepSampler walks in `epoch`."""
    return torch.randperm(size, generator=torch.Generator().manual_seed(seed * 100_003 + epoch))


class CachedItems(torch.utils.data.Dataset):
    """Keeps each rendered (epoch, scene) item: for small scene sets without augmentation."""

    def __init__(self, dataset: SyntheticSceneDataset):
        self.dataset = dataset
        self.epoch = 0
        self.items: dict[tuple[int, int], dict[str, Any]] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        self.dataset.set_epoch(epoch)

    def __getitem__(self, position: int) -> dict[str, Any]:
        key = (self.epoch, position)
        if key not in self.items:
            self.items[key] = self.dataset[position]
        return self.items[key]


def make_loader(
    recipe: dict[str, Any],
    input_size: int,
    batch_size: int,
    step: int,
    seed_offset: int,
    rank: int,
    world: int,
) -> Iterator[dict[str, Any]]:
    data = recipe["data"]
    dataset: Any
    if data.get("path"):
        # An imported folder (python -m maskgrasp.data import, docs/own-data.md).
        dataset = GraspAnythingDataset(
            str(data["path"]),
            input_size,
            augment=bool(data["augment"]),
            seed=int(data["seed"]),
            antialias=float(data["antialias"]),
        )
    else:
        dataset = SyntheticSceneDataset(
            seed=int(data["seed"]),
            num_scenes=int(data["num_scenes"]),
            split=str(data["split"]),
            input_size=input_size,
            augment=bool(data["augment"]),
            generator=str(data["generator"]) or None,
            antialias=float(data["antialias"]),
        )
    if data.get("cache_items", False):
        if bool(data["augment"]) or int(data["workers"]) > 0:
            raise ValueError("data.cache_items needs augment = false and workers = 0")
        dataset = CachedItems(dataset)  # type: ignore[assignment]
    sampler = StepSampler(
        len(dataset), batch_size, int(data["seed"]) + seed_offset, rank, world, step, dataset
    )
    return step_loader(dataset, sampler, batch_size, int(data["workers"]), collate_samples)


def step_loader(
    dataset: Any, sampler: StepSampler, batch_size: int, workers: int, collate: Any
) -> Iterator[dict[str, Any]]:
    """Batches of `dataset` in the sampler's order, rendered or read by `workers` processes."""
    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
    )
    return iter(loader)


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
