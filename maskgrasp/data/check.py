"""Check a folder in the Grasp-Anything(++) layout (a download or one we generated).

    python -m maskgrasp.data check DIR [--json] [--limit N]

Reads every file the loader would read, with the same safe readers (no pickle globals,
``weights_only`` tensors, no pickled .npy), and reports counts (scenes, objects, instructions,
grasps, ...) and a ``problems`` list: missing files, bad shapes, refused pickles, grasps off the
image, instructions naming objects that do not exist, files of unknown scenes. Exit status:
0 clean, 1 problems found (the listed samples are unusable, the rest load), 2 unusable folder
(no images, or not one loadable sample).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from maskgrasp.data.layout import (
    DataError,
    index_folder,
    read_grasp_labels,
    read_mask,
    split_stem,
)

MAX_LISTED_PROBLEMS = 200


@dataclass
class CheckReport:
    root: str
    counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    problem_count: int = 0
    usable: bool = True

    def problem(self, text: str) -> None:
        self.problem_count += 1
        if len(self.problems) < MAX_LISTED_PROBLEMS:
            self.problems.append(text)

    @property
    def exit_status(self) -> int:
        if not self.usable:
            return 2
        return 1 if self.problem_count else 0


def _check_grasps(path: Path, shape: tuple[int, int], report: CheckReport) -> int:
    """Read one label file, report what is wrong with it; returns its number of grasps."""
    try:
        grasps = read_grasp_labels(path)
    except DataError as error:
        report.problem(str(error))
        return 0
    height, width = shape
    off = (
        (grasps[:, 0] < 0) | (grasps[:, 0] >= width) | (grasps[:, 1] < 0) | (grasps[:, 1] >= height)
    )
    if off.any():
        report.problem(f"{path}: {int(off.sum())} grasp centres outside the {width}x{height} image")
    if (grasps[:, 2:4] <= 0).any():
        report.problem(f"{path}: grasps with non-positive width or height")
    return len(grasps)


def check_folder(root: Path, limit: int | None = None) -> CheckReport:
    root = Path(root)
    report = CheckReport(str(root))
    try:
        index = index_folder(root, strict=False)
    except DataError as error:
        report.problem(str(error))
        report.usable = False
        return report
    for text in index.problems:
        report.problem(text)
    scenes = index.scenes[:limit] if limit else index.scenes
    counts = dict.fromkeys(
        ("scenes", "objects", "instructions", "grasps", "negative_grasps", "part_labels", "masks"),
        0,
    )
    counts["scenes"] = len(scenes)
    shapes: dict[str, tuple[int, int]] = {}
    for scene in scenes:
        image_path = root / "image" / f"{scene}.jpg"
        image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if image is None:
            report.problem(f"{image_path}: missing or undecodable image")
            continue
        shapes[scene] = image.shape[:2]
        names = index.object_names.get(scene)
        if names is None:
            continue  # its scene_description problem is already listed
        for obj in range(len(names)):
            stem = f"{scene}_{obj}"
            counts["objects"] += 1
            try:
                mask = read_mask(root / "mask" / f"{stem}.npy", shapes[scene])
                counts["masks"] += 1
                if not mask.any():
                    report.problem(f"{root / 'mask' / stem}.npy: empty mask")
            except DataError as error:
                report.problem(str(error))
            positive = root / "grasp_label_positive" / f"{stem}.pt"
            if positive.is_file():
                counts["grasps"] += _check_grasps(positive, shapes[scene], report)
            else:
                report.problem(f"{positive}: missing file")
            negative = root / "grasp_label_negative" / f"{stem}.pt"
            if negative.is_file():
                counts["negative_grasps"] += _check_grasps(negative, shapes[scene], report)
            for part in index.part_labels.get((scene, obj), []):
                counts["part_labels"] += 1
                _check_grasps(
                    root / "grasp_label_positive" / f"{stem}_{part}.pt", shapes[scene], report
                )
                part_mask = root / "part_mask" / f"{stem}_{part}.npy"
                if part_mask.is_file():
                    try:
                        read_mask(part_mask, shapes[scene])
                    except DataError as error:
                        report.problem(str(error))
    checked = set(scenes)
    samples = [s for s in index.samples if s.scene in checked and s.scene in shapes]
    for sample in samples:
        if sample.kind == "part":
            label = root / "grasp_label_positive" / f"{sample.sample_id}.pt"
            if not label.is_file():
                report.problem(
                    f"{root / 'grasp_instructions' / sample.sample_id}.pkl: no part grasps at {label}"
                )
    counts["instructions"] = sum(s.kind in ("part", "object") for s in samples)
    counts["part_instructions"] = sum(s.kind == "part" for s in samples)
    counts["absent_prompts"] = sum(s.kind == "absent" for s in samples)
    counts["name_prompts"] = sum(s.kind == "name" for s in samples)
    counts["samples"] = len(samples)
    known = set(index.scenes)
    for folder, suffix in (("mask", ".npy"), ("grasp_label_positive", ".pt")):
        directory = root / folder
        if not directory.is_dir():
            continue
        for path in directory.iterdir():
            try:
                scene, obj, _ = split_stem(path.name.removesuffix(suffix))
            except DataError:
                report.problem(f"{path}: name is not <scene>_<obj>[_<part>]{suffix}")
                continue
            if scene not in known:
                report.problem(f"{path}: no image for scene {scene}")
            elif scene in index.object_names and obj >= len(index.object_names[scene]):
                report.problem(f"{path}: object {obj} is not in the scene description")
    report.counts = counts
    if counts["scenes"] == 0 or counts["samples"] == 0:
        report.usable = False
        report.problem(f"{root}: no loadable scene or prompt sample")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.data check", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("folder", type=Path)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--limit", type=int, default=None, help="check only the first N scenes")
    args = parser.parse_args(argv)
    report = check_folder(args.folder, args.limit)
    if args.json:
        print(
            json.dumps(
                {
                    "root": report.root,
                    "usable": report.usable,
                    "counts": report.counts,
                    "problem_count": report.problem_count,
                    "problems": report.problems,
                },
                indent=2,
            )
        )
    else:
        print(f"{report.root}: {'usable' if report.usable else 'UNUSABLE'}")
        for key, value in report.counts.items():
            print(f"  {key:18s} {value}")
        print(f"  problems           {report.problem_count}")
        for text in report.problems:
            print(f"    - {text}")
    return report.exit_status


if __name__ == "__main__":
    sys.exit(main())
