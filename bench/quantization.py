"""Does the shipped (int8 text encoder, onnxruntime) model answer like the fp32 checkpoint?

targets.md allows a quantised artifact to lose at most 0.01 H and asks that it keep the same
top-1 grasp on at least 99% of test prompts. This script runs both predictors of
maskgrasp.evaluate on the same prompts and prints (and writes) those two figures.

    python -m bench.quantization --checkpoint runs/maskgrasp/model.pt --model models/default \
        --data data/bench_v1/test --limit 600 --json results/quantization.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from maskgrasp import geometry
from maskgrasp.evaluate import build_predictor, score_sample, split_datasets
from maskgrasp.metrics import harmonic_mean

SAME_GRASP_IOU = 0.9  # "the same top-1 grasp": nearly the same rectangle
SAME_GRASP_ANGLE_DEG = 5.0


def same_grasp(first: np.ndarray, second: np.ndarray) -> bool:
    overlap = geometry.rotated_iou(first, second[None, :])[0]
    angle = np.rad2deg(geometry.angle_difference(first[4], second[4]))
    return bool(overlap >= SAME_GRASP_IOU and angle <= SAME_GRASP_ANGLE_DEG)


def compare(checkpoint: str, model: str, data: Path, limit: int, batch: int = 16) -> dict[str, Any]:
    reference, _ = build_predictor(checkpoint, None, "cpu")
    shipped, _ = build_predictor(None, model, "cpu")
    report: dict[str, Any] = {"checkpoint": checkpoint, "model": model, "limit_per_split": limit}
    for name, dataset in split_datasets(data, "all").items():
        count = min(limit, len(dataset))
        agree = present = 0
        successes: dict[str, list[bool]] = {"fp32": [], "shipped": []}
        for start in range(0, count, batch):
            raws = [dataset.raw(i) for i in range(start, min(count, start + batch))]
            answers = zip(raws, reference.predict(raws), shipped.predict(raws), strict=True)
            for raw, (rects_a, scores_a, presence_a), (rects_b, scores_b, presence_b) in answers:
                if not raw.present:
                    continue
                present += 1
                top_a, top_b = rects_a[np.argmax(scores_a)], rects_b[np.argmax(scores_b)]
                agree += same_grasp(top_a, top_b)
                successes["fp32"].append(
                    score_sample(raw, rects_a, scores_a, presence_a, 1).success
                )
                successes["shipped"].append(
                    score_sample(raw, rects_b, scores_b, presence_b, 1).success
                )
        report[name] = {
            "present_prompts": present,
            "same_top1": agree / max(present, 1),
            "success_fp32": float(np.mean(successes["fp32"])),
            "success_shipped": float(np.mean(successes["shipped"])),
        }
    for variant in ("fp32", "shipped"):
        report[f"H_{variant}"] = harmonic_mean(
            report["seen"][f"success_{variant}"], report["unseen"][f"success_{variant}"]
        )
    report["H_loss"] = report["H_fp32"] - report["H_shipped"]
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.quantization", description=__doc__)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--model", required=True, help="exported folder (models/NAME)")
    parser.add_argument("--data", type=Path, required=True, help="folder with seen/ and unseen/")
    parser.add_argument("--limit", type=int, default=600, help="prompts per split")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    report = compare(args.checkpoint, args.model, args.data, args.limit)
    for split in ("seen", "unseen"):
        row = report[split]
        print(
            f"{split:7s} same top-1 {row['same_top1']:.3f} over {row['present_prompts']} prompts; "
            f"success fp32 {row['success_fp32']:.3f}, shipped {row['success_shipped']:.3f}"
        )
    print(
        f"H fp32 {report['H_fp32']:.3f}, shipped {report['H_shipped']:.3f}, loss {report['H_loss']:+.3f}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
