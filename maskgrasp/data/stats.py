"""Benchmark-v1 statistics of a folder in the Grasp-Anything(++) layout.

    python -m maskgrasp.data.stats DIR [--json] [--draws K] [--check]

prints scenes, objects, prompts, the fraction of scenes with ≥ 3 objects, of prompts that need
an attribute or a position (another object of the target's category is in the scene), of part
prompts and of absent prompts, and two sanity baselines scored with the official metric
(maskgrasp.metrics.grasp_success): a random grasp on the correct object's visible mask
("oracle object") and a random grasp anywhere in the image. Random grasps take a uniform
angle and a (w, h) pair drawn from the folder's own ground-truth grasps. ``--check`` exits
non-zero when a benchmark threshold (docs/data.md) is missed: v1's, and for a generator-v2
folder also v2's (≥ 2,000 prompts, relational and description prompts, and no Seen-split
prompt saying an Unseen word). Prompt kinds come from the text (maskgrasp.data.phrasing).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maskgrasp.data.layout import index_folder, read_grasp_labels, read_mask
from maskgrasp.data.phrasing import prompt_kind
from maskgrasp.data.scene import GENERATOR_V2, Scene
from maskgrasp.data.vocabulary import mentions_unseen
from maskgrasp.geometry import to_grasp_anything
from maskgrasp.metrics import grasp_match_matrix

THRESHOLDS = {
    "fraction_scenes_3plus_objects": (">=", 0.60),
    "fraction_attribute_or_position_prompts": (">=", 0.25),
    "oracle_object_random_grasp_success": ("<=", 0.30),
}
V2_THRESHOLDS = {
    "fraction_relational_prompts": (">=", 0.10),
    "fraction_description_prompts": (">=", 0.08),
}
V2_TEST_THRESHOLDS = {"prompts": (">=", 2000)}  # each test split (seen, unseen)
# A Seen-split folder (training and the Seen test) never says an Unseen category's words.
V2_SEEN_THRESHOLDS = {"prompts_saying_unseen_words": ("<=", 0)}


@dataclass
class PromptFacts:
    kind: str  # part, object, name or absent
    needs_attribute: bool
    category: str
    object_mask: np.ndarray | None  # bool [H, W] of the target object (None when absent)
    target_grasps: np.ndarray  # [G, 5] our convention
    text: str = ""


def facts_from_folder(root: Path) -> tuple[list[int], list[PromptFacts], list[np.ndarray], tuple]:
    """Objects per scene, per-prompt facts, every object's grasps, and the image shape."""
    index = index_folder(root)
    objects_per_scene = [len(index.object_names[scene]) for scene in index.scenes]
    cache: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    all_grasps: list[np.ndarray] = []
    shape: tuple = (416, 416)
    facts: list[PromptFacts] = []
    for scene in index.scenes:
        for obj in range(len(index.object_names[scene])):
            label = root / "grasp_label_positive" / f"{scene}_{obj}.pt"
            if label.is_file():
                all_grasps.append(read_grasp_labels(label))
    for record in index.samples:
        names = index.object_names[record.scene]
        if record.object_index is None:
            facts.append(
                PromptFacts("absent", False, record.category, None, np.zeros((0, 5)), record.prompt)
            )
            continue
        if record.scene not in cache:
            masks, grasps = [], []
            for obj in range(len(names)):
                stem = f"{record.scene}_{obj}"
                masks.append(read_mask(root / "mask" / f"{stem}.npy"))
                label = root / "grasp_label_positive" / f"{stem}.pt"
                grasps.append(read_grasp_labels(label) if label.is_file() else np.zeros((0, 5)))
            cache = {record.scene: (masks, grasps)}  # samples come grouped by scene
            shape = masks[0].shape if masks else shape
        masks, grasps = cache[record.scene]
        if record.part is not None:
            stem = f"{record.scene}_{record.object_index}_{record.part}"
            target = read_grasp_labels(root / "grasp_label_positive" / f"{stem}.pt")
        else:
            target = grasps[record.object_index]
        twins = sum(name == names[record.object_index] for name in names) > 1
        mask = masks[record.object_index]
        facts.append(PromptFacts(record.kind, twins, record.category, mask, target, record.prompt))
    return objects_per_scene, facts, all_grasps, shape


def facts_from_scenes(
    scenes: Iterable[Scene],
) -> tuple[list[int], list[PromptFacts], list[np.ndarray], tuple]:
    """The same facts from in-memory scenes (no disk round trip)."""
    objects_per_scene: list[int] = []
    facts: list[PromptFacts] = []
    all_grasps: list[np.ndarray] = []
    shape: tuple = (416, 416)
    for scene in scenes:
        shape = scene.image.shape[:2]
        objects_per_scene.append(len(scene.objects))
        all_grasps.extend(obj.grasps for obj in scene.objects)
        names = [obj.category for obj in scene.objects]
        for prompt in scene.prompts:
            if prompt.object_index is None:
                facts.append(
                    PromptFacts(
                        "absent", False, prompt.category, None, np.zeros((0, 5)), prompt.text
                    )
                )
                continue
            obj = scene.objects[prompt.object_index]
            target = obj.part_grasps[prompt.part] if prompt.part else obj.grasps
            twins = names.count(obj.category) > 1
            facts.append(
                PromptFacts(
                    "part" if prompt.part else "object",
                    twins,
                    prompt.category,
                    obj.mask,
                    target,
                    prompt.text,
                )
            )
    return objects_per_scene, facts, all_grasps, shape


def _random_success(
    facts: list[PromptFacts], sizes: np.ndarray, shape: tuple, draws: int, on_mask: bool, seed: int
) -> float:
    rng = np.random.default_rng(seed)
    outcomes: list[bool] = []
    height, width = shape
    for fact in facts:
        if fact.object_mask is None or len(fact.target_grasps) == 0:
            continue
        gt_labels = to_grasp_anything(fact.target_grasps)
        rows, cols = np.nonzero(fact.object_mask)
        predictions = []
        for _ in range(draws):
            if on_mask:
                pick = rng.integers(len(rows))
                x, y = cols[pick] + rng.random(), rows[pick] + rng.random()
            else:
                x, y = rng.uniform(0, width), rng.uniform(0, height)
            w, h = sizes[rng.integers(len(sizes))]
            predictions.append([x, y, w, h, rng.uniform(-90, 90)])
        matched = grasp_match_matrix(np.array(predictions), gt_labels)  # [draws, G]
        outcomes.extend(bool(row.any()) for row in matched)
    return float(np.mean(outcomes)) if outcomes else float("nan")


def summarise(
    objects_per_scene: list[int],
    facts: list[PromptFacts],
    all_grasps: list[np.ndarray],
    shape: tuple,
    draws: int = 10,
    seed: int = 0,
) -> dict:
    """The statistics dict printed by the CLI."""
    scenes = len(objects_per_scene)
    prompts = len(facts)
    kinds = Counter(fact.kind for fact in facts)
    wordings = Counter(prompt_kind(fact.text) for fact in facts)
    present = [fact for fact in facts if fact.object_mask is not None]
    stacked = (
        np.concatenate([g for g in all_grasps if len(g)])
        if any(len(g) for g in all_grasps)
        else np.zeros((0, 5))
    )
    sizes = stacked[:, 2:4] if len(stacked) else np.array([[20.0, 10.0]])
    return {
        "scenes": scenes,
        "objects": int(sum(objects_per_scene)),
        "prompts": prompts,
        "present_prompts": len(present),
        "grasps": int(len(stacked)),
        "mean_objects_per_scene": float(np.mean(objects_per_scene)) if scenes else 0.0,
        "fraction_scenes_3plus_objects": float(np.mean([n >= 3 for n in objects_per_scene]))
        if scenes
        else 0.0,
        "fraction_attribute_or_position_prompts": sum(f.needs_attribute for f in facts)
        / max(prompts, 1),
        "fraction_part_prompts": kinds["part"] / max(prompts, 1),
        "fraction_absent_prompts": kinds["absent"] / max(prompts, 1),
        "fraction_relational_prompts": wordings["relation"] / max(prompts, 1),
        "fraction_description_prompts": wordings["description"] / max(prompts, 1),
        "prompts_saying_unseen_words": sum(bool(mentions_unseen(f.text)) for f in facts),
        "distinct_prompts": len({fact.text for fact in facts}),
        "mean_grasps_per_target": float(np.mean([len(f.target_grasps) for f in present]))
        if present
        else 0.0,
        "oracle_object_random_grasp_success": _random_success(
            present, sizes, shape, draws, True, seed
        ),
        "random_grasp_anywhere_success": _random_success(
            present, sizes, shape, draws, False, seed + 1
        ),
        "random_draws_per_prompt": draws,
        "categories": len({f.category for f in facts}),
    }


def failed_thresholds(stats: dict) -> list[str]:
    """Thresholds missed: v1's, plus v2's when stats["generator_version"] is generator v2."""
    thresholds = dict(THRESHOLDS)
    if stats.get("generator_version") == GENERATOR_V2:
        thresholds.update(V2_THRESHOLDS)
        if stats.get("split") in ("seen", "unseen"):
            thresholds.update(V2_TEST_THRESHOLDS)
        if stats.get("split") == "seen":
            thresholds.update(V2_SEEN_THRESHOLDS)
    failures = []
    for key, (op, limit) in thresholds.items():
        value = stats[key]
        ok = value >= limit if op == ">=" else value <= limit
        if not ok:
            failures.append(f"{key} = {value:.3f}, needs {op} {limit}")
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--draws", type=int, default=10, help="random grasps per prompt")
    parser.add_argument("--check", action="store_true", help="exit 1 when a threshold fails")
    args = parser.parse_args(argv)
    stats = summarise(*facts_from_folder(args.folder), draws=args.draws)
    benchmark = args.folder / "benchmark.json"
    if benchmark.is_file():
        info = json.loads(benchmark.read_text())
        stats["generator_version"] = info.get("generator_version")
        stats["split"] = info.get("split")
        stats["seed"] = info.get("seed")
    failures = failed_thresholds(stats)
    stats["benchmark_failures"] = failures
    if args.json:
        print(json.dumps(stats, indent=2))
    else:
        for key, value in stats.items():
            shown = f"{value:.3f}" if isinstance(value, float) else value
            print(f"{key:40s} {shown}")
    return 1 if args.check and failures else 0


if __name__ == "__main__":
    sys.exit(main())
