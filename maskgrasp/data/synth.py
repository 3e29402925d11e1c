"""Write synthetic scenes to disk in the Grasp-Anything(++) layout, plus our additive files.

    python -m maskgrasp.data.synth --out DIR --scenes N --seed S --split seen|unseen|all
        [--generator 1.1.0|2.0.0] [--workers 2]

writes, per scene (ids are sha256 hex, see maskgrasp.data.scene.scene_id):

* ``image/<scene>.jpg`` (416×416), ``scene_description/<scene>.pkl`` = (caption, [names]);
* ``mask/<scene>_<obj>.npy`` (bool, visible pixels), ``grasp_label_positive/<scene>_<obj>.pt``
  and ``grasp_label_negative/<scene>_<obj>.pt`` (float32 [N, 6]: quality, x, y, w, h, θ°);
* per nameable part with grasps: ``part_mask/<scene>_<obj>_<part>.npy`` and
  ``grasp_label_positive/<scene>_<obj>_<part>.pt``; ``grasp_instructions/<scene>_<obj>_<part>.pkl``
  (str) when that part is the object's prompt;
* ours: ``object_instructions/<scene>_<obj>.pkl`` (str, whole-object prompt),
  ``absent_prompts/<scene>.pkl`` (list of (prompt, category)), and ``benchmark.json`` at the root
  (generator version, seed, split, counts, category lists).

The same (seed, split, scenes, generator) always gives identical files. Work is spread over
processes. ``--generator`` defaults to 1.1.0, benchmark v1's frozen generator; 2.0.0 is
maskgrasp.data.scene_v2 (benchmark v2, docs/data.md).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from maskgrasp.data.categories import SEEN_CATEGORIES, UNSEEN_CATEGORIES, categories_for
from maskgrasp.data.scene import (
    GENERATOR_V1,
    GENERATORS,
    IMAGE_SIZE,
    Scene,
    generate_scene,
    generator_version,
)
from maskgrasp.geometry import to_grasp_anything, wrap_angle

FOLDERS = (
    "image",
    "scene_description",
    "mask",
    "grasp_label_positive",
    "grasp_label_negative",
    "part_mask",
    "grasp_instructions",
    "object_instructions",
    "absent_prompts",
)
JPEG_QUALITY = 95


def _labels(grasps: np.ndarray, quality: float) -> np.ndarray:
    """Our grasps → Grasp-Anything rows [N, 6] (float32), θ° = -degrees(angle)."""
    if len(grasps) == 0:
        return np.zeros((0, 6), np.float32)
    return to_grasp_anything(grasps, quality=quality).astype(np.float32)


def _negatives(grasps: np.ndarray) -> np.ndarray:
    """Closing along the object instead of across it: the classic failed grasp."""
    turned = grasps.copy()
    turned[:, 4] = wrap_angle(turned[:, 4] + np.pi / 2)
    return turned


def _pickle(path: Path, value: object) -> None:
    # Protocol 4 writes str/tuple/list natively, which is all the restricted reader accepts.
    with path.open("wb") as handle:
        pickle.dump(value, handle, protocol=4)


def write_scene(root: Path, scene: Scene) -> dict[str, int]:
    """Write one scene; returns counts of what it wrote."""
    import torch  # only writing .pt files needs torch

    sid = scene.scene_id
    ok = cv2.imwrite(
        str(root / "image" / f"{sid}.jpg"),
        cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY],
    )
    if not ok:
        raise OSError(f"could not write image for scene {sid} under {root}")
    _pickle(
        root / "scene_description" / f"{sid}.pkl",
        (scene.caption, [obj.category for obj in scene.objects]),
    )
    counts = {"objects": 0, "parts": 0, "grasps": 0, "prompts": 0, "absent": 0}
    for index, obj in enumerate(scene.objects):
        stem = f"{sid}_{index}"
        np.save(root / "mask" / f"{stem}.npy", obj.mask)
        torch.save(
            torch.from_numpy(_labels(obj.grasps, 1.0)), root / "grasp_label_positive" / f"{stem}.pt"
        )
        torch.save(
            torch.from_numpy(_labels(_negatives(obj.grasps), 0.0)),
            root / "grasp_label_negative" / f"{stem}.pt",
        )
        for part, part_grasps in obj.part_grasps.items():
            np.save(root / "part_mask" / f"{stem}_{part}.npy", obj.part_masks[part])
            torch.save(
                torch.from_numpy(_labels(part_grasps, 1.0)),
                root / "grasp_label_positive" / f"{stem}_{part}.pt",
            )
            counts["parts"] += 1
        counts["objects"] += 1
        counts["grasps"] += len(obj.grasps)
    absent: list[tuple[str, str]] = []
    for prompt in scene.prompts:
        if prompt.object_index is None:
            absent.append((prompt.text, prompt.category))
        elif prompt.part is not None:
            _pickle(
                root / "grasp_instructions" / f"{sid}_{prompt.object_index}_{prompt.part}.pkl",
                prompt.text,
            )
        else:
            _pickle(root / "object_instructions" / f"{sid}_{prompt.object_index}.pkl", prompt.text)
        counts["prompts"] += 1
    if absent:
        _pickle(root / "absent_prompts" / f"{sid}.pkl", absent)
    counts["absent"] = len(absent)
    return counts


def _work(job: tuple[str, int, str, int, int, str]) -> dict[str, int]:
    root, seed, split, start, stop, version = job
    totals: dict[str, int] = {}
    for index in range(start, stop):
        scene = generate_scene(seed, split, index, version=version)
        for key, value in write_scene(Path(root), scene).items():
            totals[key] = totals.get(key, 0) + value
    return totals


def _category_lists(version: str, split: str) -> tuple[tuple[str, ...], ...]:
    """(Seen, Unseen, target categories of `split`) of a generator version."""
    if version == GENERATOR_V1:
        return SEEN_CATEGORIES, UNSEEN_CATEGORIES, categories_for(split)
    from maskgrasp.data import vocabulary

    return vocabulary.SEEN, vocabulary.UNSEEN, vocabulary.categories_for(split)


def generate_folder(
    out: Path,
    scenes: int,
    seed: int,
    split: str,
    workers: int = 2,
    chunk: int = 25,
    version: str = GENERATOR_V1,
) -> dict:
    """Write `scenes` scenes of (seed, split) under `out` and its benchmark.json; returns it."""
    version = generator_version(version)
    seen, unseen, targets = _category_lists(version, split)  # validates the split name too
    out.mkdir(parents=True, exist_ok=True)
    for folder in FOLDERS:
        (out / folder).mkdir(exist_ok=True)
    jobs = [
        (str(out), seed, split, start, min(start + chunk, scenes), version)
        for start in range(0, scenes, chunk)
    ]
    totals = {"objects": 0, "parts": 0, "grasps": 0, "prompts": 0, "absent": 0}
    if workers > 1 and len(jobs) > 1:
        with get_context("spawn").Pool(workers) as pool:
            results = pool.map(_work, jobs)
    else:
        results = [_work(job) for job in jobs]
    for result in results:
        for key, value in result.items():
            totals[key] += value
    command = (
        f"python -m maskgrasp.data.synth --out DIR --scenes {scenes} --seed {seed} --split {split}"
    )
    if version != GENERATOR_V1:
        command += f" --generator {version.removeprefix('maskgrasp-synth-')}"
    info = {
        "generator_version": version,
        "seed": seed,
        "split": split,
        "scenes": scenes,
        "image_size": IMAGE_SIZE,
        "counts": totals,
        "seen_categories": list(seen),
        "unseen_categories": list(unseen),
        "target_categories": list(targets),
        "command": command,
    }
    (out / "benchmark.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes")
    parser.add_argument("--seed", type=int, required=True, help="stream seed")
    parser.add_argument("--split", choices=("seen", "unseen", "all"), required=True)
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument(
        "--generator",
        default="1.1.0",
        choices=[full.removeprefix("maskgrasp-synth-") for full in GENERATORS],
        help="generator version (default 1.1.0 = benchmark v1; 2.0.0 = benchmark v2)",
    )
    args = parser.parse_args(argv)
    if args.scenes <= 0:
        parser.error("--scenes must be positive")
    start = time.perf_counter()
    info = generate_folder(
        args.out, args.scenes, args.seed, args.split, args.workers, version=args.generator
    )
    elapsed = time.perf_counter() - start
    counts = info["counts"]
    print(
        f"wrote {args.scenes} {args.split} scenes ({info['generator_version']}) to {args.out} in {elapsed:.1f} s "
        f"({args.scenes / elapsed:.1f} scenes/s): {counts['objects']} objects, "
        f"{counts['prompts']} prompts ({counts['absent']} absent), {counts['grasps']} grasps"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
