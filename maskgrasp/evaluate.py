"""Evaluation: top-1 / top-k success, Seen / Unseen / H with bootstrap intervals, absent prompts.

    python -m maskgrasp.evaluate --data DIR (--checkpoint FILE | --model EXPORTED_DIR)
        [--split seen|unseen|all] [--json OUT] [--top-k K] [--limit N] [--calibration C.json]

DIR is a folder in the Grasp-Anything layout (maskgrasp.data.synth writes one); when it holds
seen/ and unseen/ subfolders both are evaluated (so is --split all on one folder, split by
category). A prediction is scored with maskgrasp.metrics.grasp_success in the Grasp-Anything
label convention, in original-image pixels (the model's rectangles go back through the
letterbox). Top-1 is the highest-scored proposal; top-k takes the k best after rotated NMS.
Proposal recall: recall@M is the share of present prompts for which any of the M raw
proposals the scorer ranks (before NMS and gripper filters) succeeds; printed with recall@64,
"top-1 | recalled" and the median rank of the first good proposal, per split and prompt kind.
Absent-target figures use the presence threshold (the checkpoint's calibration file, the
exported card's, or 0.5): the false-grasp rate on absent prompts, and the success rate on
present prompts counting a prompt the model calls absent as a failure.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maskgrasp import geometry
from maskgrasp.metrics import (
    auroc,
    bootstrap_interval,
    grasp_match_matrix,
    harmonic_mean,
    top_k_success,
)
from maskgrasp.predictors import Predictor, add_antialias_argument, build_predictor

NMS_IOU = 0.3
RECALL_AT = 64  # recall@64 is reported beside recall@M whatever M a model has
KINDS = ("name", "colour", "size", "position", "part")
PART_PATTERN = re.compile(r"\bby (its|the) \w+$")
POSITION_PATTERN = re.compile(
    r"\b(left|right|leftmost|rightmost|top|bottom|middle|centre|center)\b"
)
SIZE_WORDS = {"small", "large", "big", "tiny", "smaller", "larger", "bigger", "smallest", "largest"}


@dataclass
class Record:
    """One prompt's outcome (what evaluation and calibration need)."""

    sample_id: str
    category: str
    prompt: str
    present: bool
    success: bool  # top-1
    success_top_k: bool
    top_score: float  # logit of the top-ranked proposal
    presence: float  # presence logit
    kind: str = "name"  # prompt kind: part, position, size, colour or name (prompt_kind)
    proposals: int = 0  # M: how many raw proposals the scorer ranked
    first_good_rank: int | None = None  # 0-based rank of the first successful proposal


def prompt_kind(prompt: str, category: str) -> str:
    """part ("... by its handle"), position, size, colour or a plain name, from the wording."""
    text = prompt.lower().rstrip(".?! ")
    if PART_PATTERN.search(text):
        return "part"
    before, found, after = text.rpartition(category.lower().replace("_", " "))
    if found and POSITION_PATTERN.search(after):
        return "position"
    attributes = before.rpartition(" the ")[2].split() if found else []
    if any(word in SIZE_WORDS for word in attributes):
        return "size"
    return "colour" if attributes else "name"


def first_good_rank(rects: np.ndarray, scores: np.ndarray, gt_labels: np.ndarray) -> int | None:
    """0-based rank (by score) of the first raw proposal that succeeds; None when none does."""
    order = np.argsort(-scores, kind="stable")
    labels = geometry.to_grasp_anything(rects[order])
    good = np.nonzero(grasp_match_matrix(labels, gt_labels).any(axis=1))[0]
    return int(good[0]) if len(good) else None


def score_sample(
    raw: Any, rects: np.ndarray, scores: np.ndarray, presence: float, top_k: int
) -> Record:
    """Top-1, top-k and proposal recall of one prompt against its target's grasps.

    `rects` [M,5] / `scores` [M] are the raw ranking, before NMS and gripper filters; the
    target's grasps are the part's for part prompts (the dataset's `target_grasps`).
    """
    success = success_k = False
    rank = None
    order = np.argsort(-scores, kind="stable")
    top_score = float(scores[order[0]]) if len(scores) else float("-inf")
    if raw.present and len(raw.target_grasps) and len(rects):
        gt_labels = geometry.to_grasp_anything(raw.target_grasps)
        rank = first_good_rank(rects, scores, gt_labels)
        success = rank == 0
        kept = geometry.rotated_nms(rects, scores, iou_threshold=NMS_IOU, max_keep=top_k)
        success_k = top_k_success(geometry.to_grasp_anything(rects[kept]), gt_labels, k=top_k)
    return Record(
        raw.sample_id,
        raw.category,
        raw.prompt,
        bool(raw.present),
        bool(success),
        bool(success_k),
        top_score,
        presence,
        prompt_kind(raw.prompt, raw.category),
        len(rects),
        rank,
    )


def collect_records(
    predictor: Predictor,
    dataset: Any,
    top_k: int = 5,
    limit: int | None = None,
    batch_size: int = 16,
    progress: bool = False,
) -> list[Record]:
    """Run the predictor over a dataset with a `raw(i)` accessor (GraspAnythingDataset)."""
    count = len(dataset) if limit is None else min(limit, len(dataset))
    return [
        score_sample(raw, rects, scores, presence, top_k)
        for _, raw, (rects, scores, presence) in predict_in_batches(
            predictor, dataset, range(count), batch_size, progress
        )
    ]


def predict_in_batches(
    predictor: Predictor,
    dataset: Any,
    positions: Sequence[int],
    batch_size: int = 16,
    progress: bool = False,
) -> Iterator[tuple[int, Any, tuple[np.ndarray, np.ndarray, float]]]:
    """(position, raw sample, (rects, scores, presence)) for each dataset position, in order,
    the predictor called on `batch_size` raw samples at a time."""
    starts = range(0, len(positions), batch_size)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="evaluate", unit="batch")
    for start in starts:
        chunk = positions[start : start + batch_size]
        raws = [dataset.raw(i) for i in chunk]
        yield from zip(chunk, raws, predictor.predict(raws), strict=True)


def _sigmoid(value: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-value))


def summarise(
    records: list[Record], threshold: float, presence_temperature: float = 1.0, top_k: int = 5
) -> dict[str, Any]:
    """Rates with 95% bootstrap intervals for one split."""
    present = [r for r in records if r.present]
    absent = [r for r in records if not r.present]
    top1 = np.array([r.success for r in present], dtype=float)
    topk = np.array([r.success_top_k for r in present], dtype=float)
    said_present = _sigmoid(np.array([r.presence for r in records]) / presence_temperature)
    said_present = said_present >= threshold
    present_flags = np.array([r.present for r in records], dtype=bool)
    false_grasp = said_present[~present_flags].astype(float)
    answered = said_present[present_flags].astype(float)
    gated = top1 * answered if len(present) else np.zeros(0)

    def rate(values: np.ndarray) -> float | None:
        return float(values.mean()) if len(values) else None

    def interval(values: np.ndarray) -> list[float] | None:
        return list(bootstrap_interval(values)) if len(values) else None

    return {
        **proposal_recall(present),
        "by_kind": {
            kind: proposal_recall(rows)
            for kind in KINDS
            if (rows := [r for r in present if r.kind == kind])
        },
        "n": len(present),
        "n_absent": len(absent),
        "success": rate(top1),
        "success_ci95": interval(top1),
        f"success_top{top_k}": rate(topk),
        f"success_top{top_k}_ci95": interval(topk),
        "presence_threshold": threshold,
        "absent_false_grasp_rate": rate(false_grasp),
        "absent_false_grasp_rate_ci95": interval(false_grasp),
        # Present targets the service answers with grasps (presence >= threshold).
        "present_answered_rate": rate(answered),
        "present_answered_rate_ci95": interval(answered),
        "success_at_presence_threshold": rate(gated),
        "success_at_presence_threshold_ci95": interval(gated),
        # How well presence alone separates present from absent targets (0.5 = chance).
        "presence_auroc": auroc(
            np.array([r.presence for r in records]), present_flags.astype(float)
        ),
    }


def proposal_recall(present: list[Record]) -> dict[str, Any]:
    """recall@M, recall@64, top-1 | recalled and the median rank of the first good proposal.

    recall@M: the share of present prompts for which some raw proposal (before NMS and
    gripper filters) succeeds; "top-1 | recalled": top-1 success among those prompts.
    """
    ranks = [r.first_good_rank for r in present]
    recalled = [r for r, rank in zip(present, ranks, strict=True) if rank is not None]
    good = [rank for rank in ranks if rank is not None]

    def share(count: int, total: int) -> float | None:
        return count / total if total else None

    return {
        "n": len(present),
        "success": share(sum(r.success for r in present), len(present)),
        "proposals": max((r.proposals for r in present), default=0),
        "recall": share(len(recalled), len(present)),
        f"recall_at_{RECALL_AT}": share(sum(rank < RECALL_AT for rank in good), len(present)),
        "success_given_recalled": share(sum(r.success for r in recalled), len(recalled)),
        "median_first_good_rank": float(np.median(good)) if good else None,
    }


def harmonic_interval(
    seen: list[Record], unseen: list[Record], resamples: int = 2000, seed: int = 0
) -> list[float]:
    """95% bootstrap interval of H, resampling each split's present prompts independently."""
    s = np.array([r.success for r in seen if r.present], dtype=float)
    u = np.array([r.success for r in unseen if r.present], dtype=float)
    if not len(s) or not len(u):
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    s_means = rng.binomial(len(s), s.mean(), resamples) / len(s)
    u_means = rng.binomial(len(u), u.mean(), resamples) / len(u)
    values = [harmonic_mean(a, b) for a, b in zip(s_means, u_means, strict=True)]
    return [float(np.quantile(values, 0.025)), float(np.quantile(values, 0.975))]


def split_datasets(data: Path, split: str, input_size: int = 224) -> dict[str, Any]:
    """{split name: dataset} for a folder (seen/ and unseen/ subfolders, or category split)."""
    from maskgrasp.data.dataset import GraspAnythingDataset

    subfolders = {name: data / name for name in ("seen", "unseen") if (data / name).is_dir()}
    wanted = ["seen", "unseen"] if split == "all" else [split]
    if subfolders:
        wanted = (
            [name for name in wanted if name in subfolders] if split != "all" else list(subfolders)
        )
        return {name: GraspAnythingDataset(subfolders[name], input_size) for name in wanted}
    if split == "all":
        return {name: GraspAnythingDataset(data, input_size, split=name) for name in wanted}
    return {split: GraspAnythingDataset(data, input_size)}


def print_table(report: dict[str, Any], top_k: int) -> None:
    header = f"{'split':<8} {'n':>6} {'top-1':>7} {'95% CI':>15} {f'top-{top_k}':>7} {'absent n':>8} {'false grasp':>11} {'top-1@thr':>9}"
    print(header)
    for name in ("seen", "unseen", "all"):
        row = report.get(name)
        if not isinstance(row, dict):
            continue
        low, high = row["success_ci95"] or (float("nan"), float("nan"))

        def show(value: float | None) -> str:
            return "-" if value is None else f"{value:.3f}"

        print(
            f"{name:<8} {row['n']:>6} {show(row['success']):>7} {f'[{low:.3f},{high:.3f}]':>15} {show(row[f'success_top{top_k}']):>7} {row['n_absent']:>8} {show(row['absent_false_grasp_rate']):>11} {show(row['success_at_presence_threshold']):>9}"
        )
    print_recall(report)
    if "H" in report:
        low, high = report["H_ci95"]
        print(f"H = 2SU/(S+U) = {report['H']:.3f}  95% CI [{low:.3f}, {high:.3f}]")


def print_recall(report: dict[str, Any]) -> None:
    """Proposal recall per split and prompt kind (issue: recall as a first-class figure)."""

    def show(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    print(
        f"{'split':<8} {'kind':<9} {'n':>5} {'top-1':>7} {'recall@M':>9} {f'recall@{RECALL_AT}':>9}"
        f" {'top-1|rec':>9} {'med rank':>8}"
    )
    for name in ("seen", "unseen", "all"):
        row = report.get(name)
        if not isinstance(row, dict):
            continue
        for kind, figures in [("any", row), *row["by_kind"].items()]:
            median = figures["median_first_good_rank"]
            recall_m = f"{show(figures['recall'])}@{figures['proposals']}"
            print(
                f"{name:<8} {kind:<9} {figures['n']:>5} {show(figures['success']):>7}"
                f" {recall_m:>9} {show(figures[f'recall_at_{RECALL_AT}']):>9}"
                f" {show(figures['success_given_recalled']):>9}"
                f" {'-' if median is None else f'{median:g}':>8}"
            )


def evaluate(
    data: str | Path,
    checkpoint: str | None = None,
    model: str | None = None,
    split: str = "all",
    top_k: int = 5,
    limit: int | None = None,
    calibration: dict[str, float] | None = None,
    device: str = "cpu",
    progress: bool = False,
    antialias: float | None = None,
) -> dict[str, Any]:
    predictor, settings = build_predictor(checkpoint, model, device, antialias)
    settings.update(calibration or {})
    threshold = float(settings["presence_threshold"])
    temperature = float(settings["presence_temperature"])
    records = {
        name: collect_records(predictor, dataset, top_k, limit, progress=progress)
        for name, dataset in split_datasets(Path(data), split).items()
    }
    report: dict[str, Any] = {
        name: summarise(rows, threshold, temperature, top_k) for name, rows in records.items()
    }
    everything = [r for rows in records.values() for r in rows]
    if len(records) > 1:
        report["all"] = summarise(everything, threshold, temperature, top_k)
    if "seen" in report and "unseen" in report:
        seen_rate, unseen_rate = report["seen"]["success"], report["unseen"]["success"]
        if seen_rate is not None and unseen_rate is not None:
            report["H"] = harmonic_mean(seen_rate, unseen_rate)
            report["H_ci95"] = harmonic_interval(records["seen"], records["unseen"])
    pooled = report["all"] if "all" in report else next(iter(report.values()))
    report["n"], report["success"] = pooled["n"], pooled["success"]
    report["source"] = {"checkpoint": checkpoint, "model": model, "data": str(data), "split": split}
    if antialias is not None:
        report["source"]["antialias"] = antialias
    report["calibration"] = settings
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.evaluate", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--data", required=True, type=Path)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="training checkpoint (.pt)")
    source.add_argument("--model", help="exported model folder (models/NAME)")
    parser.add_argument("--split", default="all", choices=("seen", "unseen", "all"))
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument("--limit", type=int, help="at most N prompts per split")
    parser.add_argument("--calibration", type=Path, help="calibration JSON (presence threshold)")
    parser.add_argument("--device", default="cpu")
    add_antialias_argument(parser)
    args = parser.parse_args(argv)
    calibration = json.loads(args.calibration.read_text()) if args.calibration else None
    if calibration:
        calibration = {
            k: float(v)
            for k, v in calibration.items()
            if k in ("presence_threshold", "presence_temperature", "score_temperature")
        }
    report = evaluate(
        args.data,
        args.checkpoint,
        args.model,
        args.split,
        args.top_k,
        args.limit,
        calibration,
        args.device,
        progress=sys.stderr.isatty(),
        antialias=args.antialias,
    )
    print_table(report, args.top_k)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
