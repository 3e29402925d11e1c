"""The comparison benchmark: every model's accuracy, size, FLOPs and latency on this machine.

    python -m bench.compare [--manifest configs/compare.toml] [--quick] [--limit N]
        [--results-dir results] [--markdown docs/results.md] [--readme README.md]

The manifest lists the test folders (Seen, Unseen) and the models: name, label, group (main,
ablation or baseline), checkpoint, optional exported folder, and the paper row it stands in for.
In one process, with the same threads for all (torch.set_num_threads(2), onnxruntime
intra_op 2), it measures for each model:

* top-1 success on Seen and Unseen and H with 95% bootstrap intervals (maskgrasp.evaluate);
  the false-grasp rate on absent prompts and the success on present prompts at the presence
  threshold (the exported card's calibration, else 0.5);
* trainable / frozen / total parameters (text encoder excluded), GFLOPs per 224 forward
  (FlopCounterMode: a multiply-add is 2 FLOPs), batch-1 median latency of the grasp network in
  PyTorch eager (inference_mode) and in onnxruntime (the exported folder's two graphs, or a
  fresh export when the manifest gives none, run by maskgrasp.grasp_network.GraspNetwork with the
  service's session settings: spinning off), after warm-up runs.

Sanity rows come with every table: a random grasp anywhere, a random grasp on the target's
mask (oracle object), and the `shuffle_prompts` model with every prompt swapped for another.
It writes results/compare.json, results/<name>.json and docs/results.md (generated: do not
edit by hand). `--quick` takes a few prompts and a few latency runs, for tests.

Accuracy does not depend on how busy the machine is, latency does: each row's scores are kept
in `--cache-dir` (bench/accuracy_cache.py, keyed by the checkpoint's bytes, the test sets, the
limit, the calibration and the scoring code), `--score-only NAME,...` (row names, or `sanity`)
only scores those rows, e.g. while the next model trains, and the full run reuses every score
whose inputs are unchanged, so on a quiet machine it mostly times the models.

The comparison takes more CPU than one session and `runs/` does not always outlast a machine:
every row written is stamped with its date, commit, checkpoint digest and scoring digest, and a
full run takes the accuracy of a row whose checkpoint is gone from that record, marked † with
its date in the tables, as long as it was scored with this run's code, test sets and limit
(bench/compare_records.py), and times the row's architecture here with fresh weights (as it does
a not_trained row: its recipe's model, the configs/ recipe whose run.out_dir holds the
checkpoint). Rows whose checkpoint is here are always measured.
"""

from __future__ import annotations

import argparse
import inspect
import json
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bench import compare_records, compare_report, results_sections
from bench.accuracy_cache import AccuracyCache, scoring_digest
from bench.compare_manifest import DEFAULT_MANIFEST, Entry, load_manifest, recipe_model, resolve
from bench.compare_speed import THREADS, measure_model


@dataclass
class Scored:
    """One trained row, scored: what its timing and its table row need."""

    checkpoint: Path
    exported: Path | None
    predictor: Any
    calibration: dict[str, float]
    accuracy: dict[str, Any]
    shuffled: dict[str, Any] | None = None


def timed_fresh(entry: Entry, runs: int, warmup: int) -> dict[str, Any]:
    """Size, FLOPs and latency of the row's architecture (its recipe's model) with fresh
    weights: a row whose trained weights are not here is still timed on this machine."""
    from maskgrasp.model.registry import build_model

    name, config = recipe_model(entry.checkpoint) or (entry.name, {})
    return measure_model(build_model(name, config).eval(), None, runs, warmup)


# ------------------------------------------------------------------ accuracy
def test_sets(data: dict[str, Any]) -> dict[str, Any]:
    from maskgrasp.data.dataset import GraspAnythingDataset

    seen, unseen = resolve(data["base"], data["seen"]), resolve(data["base"], data["unseen"])
    if seen == unseen:  # one folder, split by category
        return {name: GraspAnythingDataset(seen, split=name) for name in ("seen", "unseen")}
    return {"seen": GraspAnythingDataset(seen), "unseen": GraspAnythingDataset(unseen)}


def score(
    predictor: Any, datasets: dict[str, Any], calibration: dict[str, float], limit: int | None
) -> dict[str, Any]:
    """Per-split summaries (maskgrasp.evaluate), H with its interval, absent-target figures."""
    from maskgrasp.evaluate import collect_records, harmonic_interval, summarise
    from maskgrasp.metrics import harmonic_mean

    threshold = float(calibration.get("presence_threshold", 0.5))
    temperature = float(calibration.get("presence_temperature", 1.0))
    records = {
        name: collect_records(predictor, dataset, limit=limit) for name, dataset in datasets.items()
    }
    report: dict[str, Any] = {
        name: summarise(rows, threshold, temperature) for name, rows in records.items()
    }
    seen, unseen = report["seen"]["success"], report["unseen"]["success"]
    if seen is not None and unseen is not None:
        report["H"] = harmonic_mean(seen, unseen)
        report["H_ci95"] = harmonic_interval(records["seen"], records["unseen"])
    pooled = summarise([row for rows in records.values() for row in rows], threshold, temperature)
    report["absent"] = {
        "presence_threshold": threshold,
        "n_absent": pooled["n_absent"],
        "false_grasp_rate": pooled["absent_false_grasp_rate"],
        "false_grasp_rate_ci95": pooled["absent_false_grasp_rate_ci95"],
        "n_present": pooled["n"],
        "success_at_threshold": pooled["success_at_presence_threshold"],
        "success_at_threshold_ci95": pooled["success_at_presence_threshold_ci95"],
        # Threshold-free: how well presence alone tells present from absent targets.
        "presence_auroc": pooled["presence_auroc"],
    }
    return report


def calibration_of(exported: Path | None) -> dict[str, float]:
    """The exported card's calibration (maskgrasp.card), else an uncalibrated model's."""
    from maskgrasp.card import Calibration, ModelCard

    if exported is not None and (exported / "card.json").is_file():
        return ModelCard.read(exported).calibration.to_dict()
    return Calibration().to_dict()


def training_budget(checkpoint: dict[str, Any]) -> dict[str, Any]:
    recipe = checkpoint.get("recipe") or {}
    train = recipe.get("train") or {}
    return {
        "steps": checkpoint.get("step", train.get("steps")),
        "batch_size": train.get("batch_size"),
        "segmentation_steps": checkpoint.get("segmentation_steps", 0),
        "data": checkpoint.get("data"),
    }


def benchmark_info(data: dict[str, Any]) -> dict[str, Any]:
    info = {}
    for split in ("seen", "unseen"):
        path = resolve(data["base"], data[split]) / "benchmark.json"
        info[split] = json.loads(path.read_text()) if path.is_file() else {"folder": data[split]}
    return info


# ------------------------------------------------------------------ main
def run(
    manifest: Path,
    quick: bool,
    results_dir: Path,
    markdown: Path,
    limit: int | None,
    cache_dir: Path | None = None,
    score_only: set[str] | None = None,
) -> dict[str, Any]:
    """The whole comparison; with `score_only`, only those rows' accuracies (into the cache)."""
    import onnxruntime as ort
    import torch

    from maskgrasp.baselines.sanity import RandomGraspAnywhere, RandomGraspOnTarget, ShuffledPrompts
    from maskgrasp.card import ModelCard
    from maskgrasp.predictors import CheckpointPredictor

    torch.set_num_threads(THREADS)
    data, entries = load_manifest(manifest)
    runs, warmup = (5, 2) if quick else (50, 10)
    limit = limit if limit is not None else (8 if quick else None)
    datasets = test_sets(data)
    folders = {split: resolve(data["base"], data[split]) for split in ("seen", "unseen")}
    scoring = "".join(inspect.getsource(code) for code in (test_sets, score, calibration_of))
    cache = AccuracyCache(cache_dir, scoring) if cache_dir is not None else None
    scored_with = scoring_digest(folders, limit, scoring)
    started = time.time()

    def accuracy(
        name: str,
        predictor: Any,
        sets: dict[str, Any],
        calibration: dict[str, float],
        checkpoint: Path | None,
    ) -> dict[str, Any]:
        key = ""
        if cache is not None:
            key = cache.key(
                name,
                checkpoint=checkpoint,
                test_sets=folders,
                limit=limit,
                calibration=calibration,
                antialias=float(getattr(predictor, "antialias", 0.0)),
            )
            if (kept := cache.get(name, key)) is not None:
                print(f"[compare] {name}: accuracy from {cache.folder}", file=sys.stderr)
                return kept
        scored = score(predictor, sets, calibration, limit)
        if cache is not None:
            cache.put(name, key, scored)
        return scored

    def score_entry(entry: Entry) -> Scored:
        """A trained row's predictor and accuracy (and its shuffled-prompts sanity row's)."""
        checkpoint_path = resolve(data["base"], entry.checkpoint)
        exported = resolve(data["base"], entry.exported) if entry.exported else None
        print(f"[compare] {entry.name}: {checkpoint_path}", file=sys.stderr)
        # A row with an exported folder is fed as that folder is served (its card's prefilter).
        antialias = ModelCard.read(exported).antialias if exported is not None else None
        predictor = CheckpointPredictor(checkpoint_path, antialias=antialias)
        calibration = calibration_of(exported)
        scored = Scored(
            checkpoint_path,
            exported,
            predictor,
            calibration,
            accuracy(entry.name, predictor, datasets, calibration, checkpoint_path),
        )
        if entry.shuffle_prompts:
            shuffled = {name: ShuffledPrompts(dataset) for name, dataset in datasets.items()}
            scored.shuffled = accuracy(
                f"{entry.name}_shuffled_prompts", predictor, shuffled, calibration, checkpoint_path
            )
        return scored

    sanity_names = {"sanity", "random_anywhere", "random_on_target"}
    unknown = (score_only or set()) - {entry.name for entry in entries} - sanity_names
    if unknown:
        raise ValueError(f"--score-only: no rows named {sorted(unknown)} in {manifest}")
    # Before any scoring: a full run takes minutes a row, and one missing file would end it.
    wanted = [e for e in entries if score_only is None or e.name in score_only]
    absent = [
        e for e in wanted if not e.not_trained and not resolve(data["base"], e.checkpoint).is_file()
    ]
    # A full run takes such a row from its record in results_dir (bench/compare_records.py).
    carried: dict[str, list[dict[str, Any]]] = {}
    for entry in absent if score_only is None else []:
        names = [entry.name] + ([f"{entry.name}_shuffled_prompts"] if entry.shuffle_prompts else [])
        records = [compare_records.carried(results_dir, name, scored_with) for name in names]
        if all(record is not None for record in records):
            carried[entry.name] = [record for record in records if record is not None]
    missing = [f"{e.name} ({e.checkpoint})" for e in absent if e.name not in carried]
    if missing:
        raise FileNotFoundError(
            f"no checkpoint for {', '.join(missing)}: train it (scripts/comparison.sh) or mark "
            f"the row not_trained in {manifest}"
        )
    rows: list[dict[str, Any]] = []
    for entry in entries:
        if score_only is not None:
            if entry.name in score_only and not entry.not_trained:
                score_entry(entry)
            continue
        if entry.name in carried:
            print(f"[compare] {entry.name}: carried from {results_dir}", file=sys.stderr)
            row, *shuffled_row = carried[entry.name]
            # Latency is this machine's: the architecture timed with fresh weights, where the
            # recipe still builds the one recorded (same parameter counts).
            timing = timed_fresh(entry, runs, warmup)
            if timing["params"] == row.get("params"):
                row = {**row, **timing, "timed_here": True}
            rows += [row, *shuffled_row]
            continue
        if entry.not_trained:
            print(f"[compare] {entry.name}: not trained ({entry.not_trained})", file=sys.stderr)
            rows.append(
                {
                    **asdict(entry),
                    "model_name": entry.name,
                    "training": {"steps": 0, "batch_size": 0},
                    **timed_fresh(entry, runs, warmup),
                    "accuracy": None,
                }
            )
            continue
        scored = score_entry(entry)
        checkpoint = torch.load(scored.checkpoint, map_location="cpu", weights_only=False)
        measured = {
            **asdict(entry),
            "model_name": checkpoint["model_name"],
            "training": training_budget(checkpoint),
            "calibration": scored.calibration,
            **measure_model(scored.predictor.model, scored.exported, runs, warmup),
            "accuracy": scored.accuracy,
        }
        rows.append(
            compare_records.stamp(measured, scoring=scored_with, checkpoint=scored.checkpoint)
        )
        if scored.shuffled is not None:
            shuffled = {
                "name": f"{entry.name}_shuffled_prompts",
                "label": f"{entry.label}, shuffled prompts",
                "group": "sanity",
                "accuracy": scored.shuffled,
            }
            rows.append(
                compare_records.stamp(shuffled, scoring=scored_with, checkpoint=scored.checkpoint)
            )
    for name, label, sanity_predictor in (
        ("random_anywhere", "Random grasp anywhere", RandomGraspAnywhere(seed=0)),
        (
            "random_on_target",
            "Random grasp on the target's mask (oracle object)",
            RandomGraspOnTarget(seed=0),
        ),
    ):
        if score_only is not None and not {name, "sanity"} & score_only:
            continue
        sanity = accuracy(name, sanity_predictor, datasets, {"presence_threshold": 0.5}, None)
        rows.append({"name": name, "label": label, "group": "sanity", "accuracy": sanity})
    if score_only is not None:
        return {"seconds": time.time() - started, "scored": sorted(score_only)}

    results = {
        "generated_by": "python -m bench.compare"
        + (" --quick" if quick else "")
        + (f" --limit {limit}" if limit and not quick else ""),
        "quick": quick,
        "manifest": str(manifest),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "seconds": time.time() - started,
        "machine": {
            "platform": platform.platform(),
            "processor": compare_records.machine(),
            "torch": torch.__version__,
            "onnxruntime": ort.__version__,
            "threads": THREADS,
            "latency_runs": runs,
            "warmup_runs": warmup,
        },
        "prompt_limit_per_split": limit,
        "benchmark": benchmark_info(data),
        "models": rows,
    }
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
    for row in rows:
        # A carried row's record stays the measurement it was (compare.json says it was carried).
        if not row.get("carried"):
            (results_dir / f"{row['name']}.json").write_text(json.dumps(row, indent=2) + "\n")
    markdown.parent.mkdir(parents=True, exist_ok=True)
    # Sections other benches wrote (bench.sampling, bench.realframes) survive the rewrite.
    kept = results_sections.kept_sections(markdown)
    markdown.write_text(compare_report.render(results) + kept)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.compare", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--manifest", type=Path, default=DEFAULT_MANIFEST)
    parser.add_argument("--quick", action="store_true", help="few prompts, few latency runs")
    parser.add_argument("--limit", type=int, help="at most N prompts per split")
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--markdown", type=Path, default=Path("docs/results.md"))
    parser.add_argument(
        "--readme", type=Path, help="also rewrite this file's Table 1 block (README.md)"
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=Path("runs/compare_cache"),
        help="where rows' accuracies are kept and reused (bench/accuracy_cache.py)",
    )
    parser.add_argument(
        "--score-only",
        help="comma-separated row names (or `sanity`): only score these, into the cache",
    )
    args = parser.parse_args(argv)
    only = set(args.score_only.split(",")) if args.score_only else None
    results = run(
        args.manifest,
        args.quick,
        args.results_dir,
        args.markdown,
        args.limit,
        args.cache_dir,
        only,
    )
    if only is not None:
        print(json.dumps({"scored": results["scored"], "cache": str(args.cache_dir)}))
        return 0
    if args.readme and not compare_report.update_readme(args.readme, results):
        print(f"{args.readme} has no {compare_report.README_BEGIN} block", file=sys.stderr)
        return 1
    print(
        json.dumps(
            {
                "results": str(args.results_dir / "compare.json"),
                "markdown": str(args.markdown),
                "seconds": round(results["seconds"], 1),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
