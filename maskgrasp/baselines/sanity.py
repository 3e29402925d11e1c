"""Sanity rows of every results table: predictors that know nothing (or only where the object is).

They follow maskgrasp.evaluate's Predictor protocol (``predict(raws)`` → per sample
``(rects [M,5] source pixels, score logits [M], presence logit)``), so they are scored by the
same code as the models:

* :class:`RandomGraspAnywhere`: a centre uniform over the image, a uniform angle, and the size
  of a grasp drawn at random from all of the scene's ground-truth grasps (a plausible size,
  no location). Its presence logit is standard logistic noise: a coin toss on absent prompts.
* :class:`RandomGraspOnTarget` (oracle object): the same, but the centre is a uniform pixel
  of the target's mask (the part's, for part prompts). It knows whether the target is present.
  If it scores above ~0.3 the ground truth is so dense that the metric says little
  (docs/results.md, targets.md).
* :class:`ShuffledPrompts`: a dataset view that gives every sample another sample's prompt
  (a fixed seeded derangement) while keeping its image and its own target: a model that
  really reads the prompt must collapse on it.

Run ``python -m maskgrasp.baselines.sanity DIR`` to score the two random rows on a test folder.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np

ORACLE_PRESENCE_LOGIT = 20.0


def _random_sizes(raw: Any, rng: np.random.Generator) -> tuple[float, float]:
    grasps = raw.all_grasps if len(raw.all_grasps) else raw.target_grasps
    if len(grasps) == 0:
        side = 0.1 * max(raw.image.shape[:2])
        return side, side / 2
    row = grasps[int(rng.integers(len(grasps)))]
    return float(row[2]), float(row[3])


class RandomGraspAnywhere:
    """One random rectangle anywhere in the image, with a plausible size."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, raws: list[Any]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        results = []
        for raw in raws:
            height, width = raw.image.shape[:2]
            opening, jaw = _random_sizes(raw, self.rng)
            centre_x, centre_y = self.rng.uniform(0, width), self.rng.uniform(0, height)
            angle = self.rng.uniform(-math.pi / 2, math.pi / 2)
            rect = np.array([[centre_x, centre_y, opening, jaw, angle]])
            presence = float(self.rng.logistic())
            results.append((rect, np.zeros(1), presence))
        return results


class RandomGraspOnTarget:
    """One random rectangle centred on a random pixel of the target's mask (oracle object)."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, raws: list[Any]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        results = []
        for raw in raws:
            rows, columns = np.nonzero(raw.target_mask)
            opening, jaw = _random_sizes(raw, self.rng)
            angle = self.rng.uniform(-math.pi / 2, math.pi / 2)
            if len(rows) == 0:
                height, width = raw.image.shape[:2]
                rect = np.array([[width / 2, height / 2, opening, jaw, angle]])
                results.append((rect, np.zeros(1), -ORACLE_PRESENCE_LOGIT))
                continue
            pick = int(self.rng.integers(len(rows)))
            # Pixel centres are at +0.5 in the continuous coordinates grasps use.
            rect = np.array([[columns[pick] + 0.5, rows[pick] + 0.5, opening, jaw, angle]])
            results.append((rect, np.zeros(1), ORACLE_PRESENCE_LOGIT))
        return results


class ShuffledPrompts:
    """A view of a dataset (with `raw(i)` and `samples[i].prompt`) with prompts deranged."""

    def __init__(self, dataset: Any, seed: int = 0) -> None:
        self.dataset = dataset
        count = len(dataset)
        rng = np.random.default_rng(seed)
        order = rng.permutation(count)
        # Rotating a random order by one is a derangement: nobody keeps their own prompt.
        self.source = np.empty(count, dtype=np.int64)
        if count > 1:
            self.source[order] = np.roll(order, 1)
        else:
            self.source[:] = np.arange(count)

    def __len__(self) -> int:
        return len(self.dataset)

    def raw(self, position: int) -> Any:
        raw = self.dataset.raw(position)
        prompt = self.dataset.samples[int(self.source[position])].prompt
        return dataclasses.replace(raw, prompt=prompt)


if __name__ == "__main__":
    from maskgrasp.data.dataset import GraspAnythingDataset
    from maskgrasp.evaluate import collect_records, summarise

    test_set = GraspAnythingDataset(sys.argv[1])
    for predictor in (RandomGraspAnywhere(), RandomGraspOnTarget()):
        summary = summarise(collect_records(predictor, test_set), threshold=0.5)
        print(type(predictor).__name__, summary["n"], summary["success"], summary["success_ci95"])
