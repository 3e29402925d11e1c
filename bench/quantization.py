"""Does a quantised model answer like its fp32 reference? The rule of targets.md, measured.

A quantised artifact may lose at most 0.01 H and must keep the same top-1 grasp on at least
97% of present test prompts (pooled over Seen and Unseen). Two uses:

    # int8 text encoder: the shipped folder against the fp32 training checkpoint
    python -m bench.quantization --checkpoint runs/maskgrasp_long/model.pt --model models/default \
        --data data/bench_v1/test --json results/quantization.json --require-rule
    # int8 image encoder: an export.image_int8 folder against the fp32 folder, plus model time
    python -m bench.quantization --reference-model models/default --model build/default_int8 \
        --data data/bench_v1/test --json results/image_int8.json [--require-rule]

Both predictors come from maskgrasp.predictors (the exported folder through maskgrasp.pipeline)
and answer the same prompts; success and H carry 95% bootstrap intervals. With two exported
folders the image encoders (and the whole grasp network) are also timed in this process:
median onnxruntime `run`, batch 1, sessions from maskgrasp.sessions with the service's
defaults (threads = this process's share of the cores, spinning off), reference and candidate
runs interleaved so that load from other jobs falls on both. --require-rule exits 3 when the
rule does not hold (the ship script keeps the fp32 encoder then).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maskgrasp import geometry
from maskgrasp.card import ModelCard
from maskgrasp.evaluate import (
    Record,
    harmonic_interval,
    score_sample,
    split_datasets,
    summarise,
)
from maskgrasp.metrics import harmonic_mean
from maskgrasp.predictors import Predictor, build_predictor

SAME_GRASP_IOU = 0.9  # "the same top-1 grasp": nearly the same rectangle
SAME_GRASP_ANGLE_DEG = 5.0
MAX_H_LOSS = 0.01
MIN_SAME_TOP1 = 0.97
Answer = tuple[np.ndarray, np.ndarray, float]  # rects [M,5], score logits [M], presence logit


def same_grasp(first: np.ndarray, second: np.ndarray) -> bool:
    overlap = geometry.rotated_iou(first, second[None, :])[0]
    angle = np.rad2deg(geometry.angle_difference(first[4], second[4]))
    return bool(overlap >= SAME_GRASP_IOU and angle <= SAME_GRASP_ANGLE_DEG)


def top1_agreement(
    reference: Sequence[Answer], candidate: Sequence[Answer], present: Sequence[bool]
) -> tuple[int, int]:
    """(prompts whose top-1 rectangles are the same grasp, present prompts compared)."""
    agree = count = 0
    for (rects_a, scores_a, _), (rects_b, scores_b, _), is_present in zip(
        reference, candidate, present, strict=True
    ):
        if not is_present:
            continue
        count += 1
        agree += same_grasp(rects_a[np.argmax(scores_a)], rects_b[np.argmax(scores_b)])
    return agree, count


def rule_verdict(h_loss: float, same_top1: float) -> dict[str, Any]:
    """targets.md's rule for a quantised artifact, with the margin of each half."""
    return {
        "max_H_loss": MAX_H_LOSS,
        "min_same_top1": MIN_SAME_TOP1,
        "H_margin": MAX_H_LOSS - h_loss,  # >= 0 passes
        "same_top1_margin": same_top1 - MIN_SAME_TOP1,
        "holds": bool(h_loss <= MAX_H_LOSS and same_top1 >= MIN_SAME_TOP1),
    }


def answer_both(
    reference: Predictor, candidate: Predictor, data: Path, limit: int | None, batch: int = 16
) -> dict[str, dict[str, Any]]:
    """Per split: both predictors' records and the top-1 agreement counts."""
    splits: dict[str, dict[str, Any]] = {}
    for name, dataset in split_datasets(data, "all").items():
        count = len(dataset) if limit is None else min(limit, len(dataset))
        records: dict[str, list[Record]] = {"reference": [], "candidate": []}
        agree = present = 0
        for start in range(0, count, batch):
            raws = [dataset.raw(i) for i in range(start, min(count, start + batch))]
            answers_a, answers_b = reference.predict(raws), candidate.predict(raws)
            hits, compared = top1_agreement(answers_a, answers_b, [raw.present for raw in raws])
            agree, present = agree + hits, present + compared
            for raw, a, b in zip(raws, answers_a, answers_b, strict=True):
                records["reference"].append(score_sample(raw, *a, top_k=1))
                records["candidate"].append(score_sample(raw, *b, top_k=1))
        splits[name] = {"records": records, "agree": agree, "present": present}
    return splits


def compare(
    reference: str,
    candidate: str,
    data: Path,
    limit: int | None,
    reference_is_checkpoint: bool = False,
) -> dict[str, Any]:
    """Success per split and H for both (95% intervals), top-1 agreement, the rule's verdict."""
    checkpoint = reference if reference_is_checkpoint else None
    # A checkpoint is fed as the candidate is served, so that only the quantisation differs.
    antialias = ModelCard.read(candidate).antialias if checkpoint else None
    predictor_a, calibration = build_predictor(
        checkpoint, None if checkpoint else reference, antialias=antialias
    )
    predictor_b, _ = build_predictor(None, candidate)
    threshold = float(calibration["presence_threshold"])
    temperature = float(calibration["presence_temperature"])
    splits = answer_both(predictor_a, predictor_b, data, limit)
    report: dict[str, Any] = {
        "reference": reference,
        "candidate": candidate,
        "data": str(data),
        "limit_per_split": limit,
    }
    for name, split in splits.items():
        row: dict[str, Any] = {
            "present_prompts": split["present"],
            "same_top1": split["agree"] / max(split["present"], 1),
        }
        for variant in ("reference", "candidate"):
            summary = summarise(split["records"][variant], threshold, temperature, top_k=1)
            row[variant] = {key: summary[key] for key in ("success", "success_ci95")}
        report[name] = row
    agree = sum(split["agree"] for split in splits.values())
    present = sum(split["present"] for split in splits.values())
    report["present_prompts"] = present
    report["same_top1"] = agree / max(present, 1)
    if "seen" in splits and "unseen" in splits:
        for variant in ("reference", "candidate"):
            seen, unseen = splits["seen"]["records"][variant], splits["unseen"]["records"][variant]
            report[f"H_{variant}"] = harmonic_mean(
                report["seen"][variant]["success"], report["unseen"][variant]["success"]
            )
            report[f"H_{variant}_ci95"] = harmonic_interval(seen, unseen)
        report["H_loss"] = report["H_reference"] - report["H_candidate"]
        report["rule"] = rule_verdict(report["H_loss"], report["same_top1"])
    return report


def time_models(reference: str, candidate: str, runs: int = 200) -> dict[str, Any]:
    """Median ms of the image encoder and of encoder + decoder, both folders, interleaved."""
    from maskgrasp.pipeline import GraspPipeline

    pipelines = [GraspPipeline(reference), GraspPipeline(candidate)]
    rng = np.random.default_rng(0)
    picture = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    frame = pipelines[0].prepare(picture)
    image = frame.model_input[None]  # [1,3,S,S]
    embeddings = pipelines[0].encode_text(["the red mug by its handle"])
    encoder_ms: list[list[float]] = [[], []]
    network_ms: list[list[float]] = [[], []]
    for index in range(runs + 5):
        for slot, pipeline in enumerate(pipelines):
            started = time.perf_counter()
            pipeline.image_encoder.run(pipeline.feature_names, {"image": image})
            encoded = time.perf_counter()
            pipeline.grasp_network(image, [1], embeddings)
            finished = time.perf_counter()
            if index >= 5:  # warm-up runs are not counted
                encoder_ms[slot].append((encoded - started) * 1000.0)
                network_ms[slot].append((finished - encoded) * 1000.0)
    encoder = [statistics.median(values) for values in encoder_ms]
    network = [statistics.median(values) for values in network_ms]
    return {
        "runs": runs,
        "intra_op_threads": pipelines[0].intra_op_threads,
        "spinning": pipelines[0].sessions.spinning,
        "image_encoder_ms": {"reference": encoder[0], "candidate": encoder[1]},
        "image_encoder_ratio": encoder[1] / encoder[0],
        "grasp_network_ms": {"reference": network[0], "candidate": network[1]},
        "grasp_network_ratio": network[1] / network[0],
    }


def print_report(report: dict[str, Any]) -> None:
    def rate(row: dict[str, Any]) -> str:
        low, high = row["success_ci95"] or (float("nan"), float("nan"))
        return f"{row['success']:.3f} [{low:.3f}, {high:.3f}]"

    for split in ("seen", "unseen"):
        if split in report:
            row = report[split]
            print(
                f"{split:7s} same top-1 {row['same_top1']:.3f} over {row['present_prompts']} "
                f"present prompts; top-1 reference {rate(row['reference'])}, "
                f"candidate {rate(row['candidate'])}"
            )
    print(f"same top-1 pooled {report['same_top1']:.4f} over {report['present_prompts']} prompts")
    if "H_loss" in report:
        low_a, high_a = report["H_reference_ci95"]
        low_b, high_b = report["H_candidate_ci95"]
        print(
            f"H reference {report['H_reference']:.3f} [{low_a:.3f}, {high_a:.3f}], candidate "
            f"{report['H_candidate']:.3f} [{low_b:.3f}, {high_b:.3f}], loss {report['H_loss']:+.4f}"
        )
        print(f"rule (H loss <= 0.01, same top-1 >= 0.97): holds = {report['rule']['holds']}")
    if "timing" in report:
        timing = report["timing"]
        encoder, network = timing["image_encoder_ms"], timing["grasp_network_ms"]
        print(
            f"image encoder {encoder['reference']:.2f} -> {encoder['candidate']:.2f} ms "
            f"(ratio {timing['image_encoder_ratio']:.3f}); encoder + decoder "
            f"{network['reference']:.2f} -> {network['candidate']:.2f} ms "
            f"(ratio {timing['grasp_network_ratio']:.3f}); {timing['intra_op_threads']} threads"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.quantization", description=__doc__)
    reference = parser.add_mutually_exclusive_group(required=True)
    reference.add_argument("--checkpoint", help="fp32 training checkpoint (.pt) as reference")
    reference.add_argument("--reference-model", help="fp32 exported folder as reference")
    parser.add_argument("--model", required=True, help="quantised exported folder")
    parser.add_argument("--data", type=Path, required=True, help="folder with seen/ and unseen/")
    parser.add_argument("--limit", type=int, help="prompts per split (default: all)")
    parser.add_argument("--timing-runs", type=int, default=200, help="0: no timing")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--require-rule", action="store_true", help="exit 3 if the rule fails")
    args = parser.parse_args(argv)
    source = args.checkpoint or args.reference_model
    report = compare(source, args.model, args.data, args.limit, args.checkpoint is not None)
    if args.reference_model and args.timing_runs > 0:
        report["timing"] = time_models(args.reference_model, args.model, args.timing_runs)
    print_report(report)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    holds = bool(report.get("rule", {}).get("holds", False))
    return 3 if args.require_rule and not holds else 0


if __name__ == "__main__":
    raise SystemExit(main())
