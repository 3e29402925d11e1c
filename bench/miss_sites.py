"""Where a model's top-1 grasp lands, per test split: on the target, on a twin, on another object.

For every present prompt (up to --limit per split) the top-1 grasp's centre is given to the
object whose mask is nearest (within --radius source pixels, else "nowhere"), and the prompt is
counted by that object's relation to the target and by the official success criterion:

- target object, success / target object, missed (the right object, a grasp that fails: wrong
  part, angle or size);
- twin: another object of the target's category (an attribute or a position was needed);
- other Unseen object (Unseen split: another Unseen category on the table);
- other object: a Seen object that is not the target (in the Unseen split, a Seen distractor,
  often the target's look-alike).

With --by-clue the Unseen split is also counted by what names its target when the Unseen name
is of no help (bench.unseen_ceiling): its colour alone, elimination of the Seen objects alone,
or neither (a guess among Unseen objects).

    python -m bench.miss_sites --checkpoint runs/maskgrasp/model.pt \
        --data data/bench_v1/test --limit 800 [--by-clue] [--json results/miss_sites.json]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from bench.unseen_ceiling import clue, folder_colours
from maskgrasp.data.categories import UNSEEN_CATEGORIES
from maskgrasp.data.dataset import GraspAnythingDataset
from maskgrasp.evaluate import predict_in_batches, score_sample
from maskgrasp.predictors import CheckpointPredictor

CLUES = ("colour", "elimination", "guess")
SITES = (
    "target object, success",
    "target object, missed",
    "twin",
    "other Unseen object",
    "other object",
    "nowhere",
)


def site_of(
    centre: np.ndarray, masks: list[np.ndarray], names: list[str], target: int, radius: float
) -> str:
    """The relation to the target of the object nearest to `centre` (x, y source pixels)."""
    distances = []
    for mask in masks:
        rows_cols = np.argwhere(mask)
        if not len(rows_cols):
            distances.append(np.inf)
            continue
        gaps = np.hypot(rows_cols[:, 0] - centre[1], rows_cols[:, 1] - centre[0])
        distances.append(float(gaps.min()))
    nearest = int(np.argmin(distances))
    if distances[nearest] > radius:
        return "nowhere"
    if nearest == target:
        return "target object"
    if names[nearest] == names[target]:
        return "twin"
    return "other Unseen object" if names[nearest] in UNSEEN_CATEGORIES else "other object"


def shares(counts: Counter[str]) -> dict[str, float]:
    total = max(1, sum(counts.values()))
    return {"prompts": float(sum(counts.values()))} | {s: counts[s] / total for s in SITES}


def miss_sites(
    predictor: Any, dataset: GraspAnythingDataset, limit: int, radius: float, by_clue: bool = False
) -> dict[str, dict[str, float]]:
    """Share of present prompts per site (SITES) over the first `limit` present prompts: "all",
    and with `by_clue` per clue of bench.unseen_ceiling too."""
    present = [i for i in range(len(dataset)) if dataset.samples[i].present][:limit]
    seen = set((dataset.index.benchmark or {}).get("seen_categories", []))
    if by_clue and not seen:
        raise SystemExit(f"{dataset.index.root}: --by-clue needs benchmark.json's Seen categories")
    colours = folder_colours(dataset.index.root, dataset.index.scenes) if by_clue else {}
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    for i, raw, (rects, scores, presence) in predict_in_batches(predictor, dataset, present):
        sample = dataset.samples[i]
        assert sample.object_index is not None  # present prompts only
        names = dataset.index.object_names[sample.scene]
        centre = np.asarray(rects[int(np.argmax(scores))][:2])
        site = site_of(centre, raw.instance_masks, names, int(sample.object_index), radius)
        if site == "target object":
            success = score_sample(raw, rects, scores, presence, 1).success
            site += ", success" if success else ", missed"
        counts["all"][site] += 1
        if by_clue:
            counts[clue(sample, names, colours[sample.scene], seen)][site] += 1
    return {group: shares(counts[group]) for group in ("all", *CLUES) if group in counts}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, default=Path("data/bench_v1/test"))
    parser.add_argument("--limit", type=int, default=800, help="present prompts per split")
    parser.add_argument("--radius", type=float, default=12.0, help="source pixels")
    parser.add_argument("--by-clue", action="store_true", help="Unseen split by clue too")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    predictor = CheckpointPredictor(args.checkpoint)
    groups = {
        split: miss_sites(
            predictor,
            GraspAnythingDataset(args.data / split),
            args.limit,
            args.radius,
            by_clue=args.by_clue and split == "unseen",
        )
        for split in ("seen", "unseen")
    }
    report = {
        (split if group == "all" else f"{split}, {group}"): figures
        for split, by_group in groups.items()
        for group, figures in by_group.items()
    }
    print(f"| site | {' | '.join(report)} |\n|" + "---|" * (len(report) + 1))
    for site in SITES:
        print(f"| {site} | " + " | ".join(f"{report[s][site]:.3f}" for s in report) + " |")
    print("| present prompts | " + " | ".join(f"{report[s]['prompts']:.0f}" for s in report) + " |")
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), **report}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
