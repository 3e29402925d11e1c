"""Calibration: temperature scaling of the top grasp score and of the presence probability.

    python -m maskgrasp.calibration --checkpoint FILE --data VAL_DIR --out calibration.json
        [--test-data TEST_DIR] [--plot reliability.png] [--limit N]

On the held-out VAL_DIR it fits one temperature for the top grasp's score ("is the top
grasp a success?", present prompts) and one for the presence logit ("is the target in the
scene?"), by minimising the binary negative log-likelihood, then picks the presence threshold
for the robot's sake: the lowest one whose false-grasp rate on the validation split's absent
prompts is at most `--max-false-grasp-rate` (default 0.10), so a prompt naming something not
on the table yields "not found" at least nine times in ten; the cost is the share of present
targets also called absent, which the report gives (`presence_operating_point`) with the
presence AUROC and the best-accuracy threshold for comparison. Expected calibration error
(15 equal-width bins) and a reliability plot are reported before and after scaling, on
TEST_DIR when given (else on VAL_DIR, which the report says). The JSON keys
`score_temperature`, `presence_temperature` and `presence_threshold` are what export puts
into the model card.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from maskgrasp.evaluate import Record, collect_records, split_datasets
from maskgrasp.metrics import auroc
from maskgrasp.predictors import CheckpointPredictor, add_antialias_argument

BINS = 15


def sigmoid(values: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(values, -60.0, 60.0)))


def negative_log_likelihood(logits: np.ndarray, labels: np.ndarray, temperature: float) -> float:
    probability = np.clip(sigmoid(logits / temperature), 1e-7, 1 - 1e-7)
    return float(-np.mean(labels * np.log(probability) + (1 - labels) * np.log(1 - probability)))


def fit_temperature(logits: np.ndarray, labels: np.ndarray) -> float:
    """argmin over T of the NLL of sigmoid(logit / T): a log-spaced grid, then a finer one."""
    if len(logits) == 0 or labels.min() == labels.max():
        return 1.0  # nothing to learn from a single class
    grid = np.exp(np.linspace(np.log(0.05), np.log(20.0), 121))
    best = min(grid, key=lambda t: negative_log_likelihood(logits, labels, t))
    fine = best * np.exp(np.linspace(-0.06, 0.06, 25))
    return float(min(fine, key=lambda t: negative_log_likelihood(logits, labels, t)))


def expected_calibration_error(
    probabilities: np.ndarray, labels: np.ndarray, bins: int = BINS
) -> tuple[float, list[dict[str, float]]]:
    """ECE over equal-width bins, and the bins themselves (for the reliability plot)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(probabilities, edges[1:-1]), 0, bins - 1)
    error, table = 0.0, []
    for index in range(bins):
        inside = which == index
        if not inside.any():
            continue
        confidence = float(probabilities[inside].mean())
        accuracy = float(labels[inside].mean())
        error += inside.mean() * abs(confidence - accuracy)
        table.append({"confidence": confidence, "accuracy": accuracy, "count": int(inside.sum())})
    return float(error), table


def best_threshold(probabilities: np.ndarray, labels: np.ndarray) -> float:
    """The presence threshold with the highest accuracy (ties: the one nearest 0.5)."""
    candidates = np.round(np.linspace(0.05, 0.95, 91), 2)
    accuracies = [((probabilities >= c) == labels.astype(bool)).mean() for c in candidates]
    top = max(accuracies)
    return float(
        min(
            (c for c, a in zip(candidates, accuracies, strict=True) if a == top),
            key=lambda c: abs(c - 0.5),
        )
    )


def false_grasp_threshold(
    probabilities: np.ndarray, labels: np.ndarray, max_false_grasp_rate: float
) -> float:
    """The lowest threshold whose false-grasp rate on absent prompts is ≤ the target.

    A prompt is answered (grasps offered) when its presence probability ≥ the threshold; the
    false-grasp rate is the share of absent prompts answered. Lower thresholds answer more
    present prompts, so the lowest admissible one is the most useful.
    """
    absent = probabilities[labels < 0.5]
    if len(absent) == 0:
        return 0.5
    candidates = np.round(np.linspace(0.01, 0.99, 99), 2)
    admissible = [c for c in candidates if (absent >= c).mean() <= max_false_grasp_rate]
    return float(admissible[0]) if admissible else 0.99


def operating_point(probabilities: np.ndarray, labels: np.ndarray, threshold: float) -> dict:
    """What a threshold does: absent prompts answered, present prompts answered."""
    answered = probabilities >= threshold
    present = labels >= 0.5
    return {
        "threshold": threshold,
        "false_grasp_rate": float(answered[~present].mean()) if (~present).any() else None,
        "present_answered_rate": float(answered[present].mean()) if present.any() else None,
    }


def targets(records: list[Record]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    present = [r for r in records if r.present]
    return {
        "score": (
            np.array([r.top_score for r in present], dtype=float),
            np.array([r.success for r in present], dtype=float),
        ),
        "presence": (
            np.array([r.presence for r in records], dtype=float),
            np.array([r.present for r in records], dtype=float),
        ),
    }


def reliability_plot(curves: dict[str, dict[str, list[dict[str, float]]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4.5))
    for axis, (name, variants) in zip(np.atleast_1d(axes), curves.items(), strict=True):
        axis.plot([0, 1], [0, 1], color="grey", linestyle=":", label="perfect")
        for variant, table in variants.items():
            axis.plot(
                [b["confidence"] for b in table],
                [b["accuracy"] for b in table],
                marker="o",
                label=variant,
            )
        axis.set_title(f"{name}")
        axis.set_xlabel("predicted probability")
        axis.set_ylabel("observed frequency")
        axis.set_xlim(0, 1)
        axis.set_ylim(0, 1)
        axis.legend(loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def calibrate(
    val_records: list[Record],
    test_records: list[Record] | None = None,
    plot: Path | None = None,
    max_false_grasp_rate: float = 0.10,
) -> dict[str, Any]:
    """Fit on validation records, measure on test records (or validation again)."""
    fit = targets(val_records)
    score_temperature = fit_temperature(*fit["score"])
    presence_temperature = fit_temperature(*fit["presence"])
    presence_logits, present = fit["presence"]
    val_presence = sigmoid(presence_logits / presence_temperature)
    threshold = false_grasp_threshold(val_presence, present, max_false_grasp_rate)
    measured_on = "test" if test_records is not None else "validation"
    measure = targets(test_records if test_records is not None else val_records)
    temperatures = {"score": score_temperature, "presence": presence_temperature}
    measured_presence = sigmoid(measure["presence"][0] / presence_temperature)
    report: dict[str, Any] = {
        "score_temperature": score_temperature,
        "presence_temperature": presence_temperature,
        "presence_threshold": threshold,
        "presence_threshold_rule": f"lowest with validation false-grasp rate <= {max_false_grasp_rate}",
        "presence_threshold_best_accuracy": best_threshold(val_presence, present),
        "presence_auroc": auroc(measured_presence, measure["presence"][1]),
        "presence_operating_point": operating_point(
            measured_presence, measure["presence"][1], threshold
        ),
        "fitted_on": {"prompts": len(val_records), "present": int(present.sum())},
        "measured_on": measured_on,
        "ece": {},
    }
    curves: dict[str, dict[str, list[dict[str, float]]]] = {}
    for name, (logits, labels) in measure.items():
        raw_error, raw_table = expected_calibration_error(sigmoid(logits), labels)
        scaled = sigmoid(logits / temperatures[name])
        scaled_error, scaled_table = expected_calibration_error(scaled, labels)
        report["ece"][name] = {"before": raw_error, "after": scaled_error, "n": len(labels)}
        curves[f"{name} ({measured_on}, n={len(labels)})"] = {
            f"T=1 (ECE {raw_error:.3f})": raw_table,
            f"T={temperatures[name]:.2f} (ECE {scaled_error:.3f})": scaled_table,
        }
    if plot is not None:
        plot.parent.mkdir(parents=True, exist_ok=True)
        reliability_plot(curves, plot)
        report["plot"] = str(plot)
    return report


def records_for(predictor: CheckpointPredictor, data: Path, limit: int | None) -> list[Record]:
    return [
        record
        for dataset in split_datasets(data, "all").values()
        for record in collect_records(predictor, dataset, limit=limit)
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.calibration", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", required=True, type=Path, help="held-out validation folder")
    parser.add_argument("--test-data", type=Path, help="folder to measure ECE on")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--plot", type=Path, help="reliability plot PNG (default: next to --out)")
    parser.add_argument("--limit", type=int, help="at most N prompts per split")
    parser.add_argument(
        "--max-false-grasp-rate",
        type=float,
        default=0.10,
        help="the presence threshold answers at most this share of absent prompts (validation)",
    )
    parser.add_argument("--device", default="cpu")
    add_antialias_argument(parser)
    args = parser.parse_args(argv)
    predictor = CheckpointPredictor(args.checkpoint, args.device, args.antialias)
    val_records = records_for(predictor, args.data, args.limit)
    test_records = records_for(predictor, args.test_data, args.limit) if args.test_data else None
    plot = args.plot or args.out.with_suffix(".png")
    report = calibrate(val_records, test_records, plot, args.max_false_grasp_rate)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(
        json.dumps(
            {
                k: report[k]
                for k in (
                    "score_temperature",
                    "presence_temperature",
                    "presence_threshold",
                    "presence_auroc",
                    "presence_operating_point",
                    "ece",
                )
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
