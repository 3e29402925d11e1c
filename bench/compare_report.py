"""docs/results.md from bench.compare's results: our tables beside the paper's printed ones.

`render(results)` is called by ``python -m bench.compare``; nothing here measures anything.
The paper's numbers are transcribed from /work/shared/paper/maskgrasp.tex (Table 1
"lgd_results" and the ablation table "loss"); they were measured on Grasp-Anything with a GPU,
a different dataset and machine, so they sit in their own tables, never in ours.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bench.compare_records import carried_note

# (row, Seen, Unseen, H as printed, parameters, inference time as printed)
PAPER_TABLE_1 = [
    ("GR-ConvNet + CLIP", 0.37, 0.18, 0.24, "2.07M", "0.022 s"),
    ("Det-Seg-Refine + CLIP", 0.30, 0.15, 0.20, "1.82M", "0.200 s"),
    ("GG-CNN + CLIP", 0.12, 0.08, 0.10, "1.24M", "0.040 s"),
    ("CLIPORT", 0.36, 0.26, 0.29, "10.65M", "0.131 s"),
    ("CLIP-Fusion", 0.40, 0.29, 0.33, "13.51M", "0.157 s"),
    ("MaskGrasp + BERT", 0.47, 0.43, 0.42, "4.91M", "0.127 s"),
    ("MaskGrasp + CLIP", 0.50, 0.46, 0.45, "4.72M", "0.116 s"),
]
PAPER_ABLATION = [
    ("Ours w/o segmentation mask", 0.432, 0.314, 0.349),
    ("Ours w/o correspondence loss", 0.483, 0.429, 0.447),
    ("Ours", 0.500, 0.460, 0.451),
]
# The printed H differs from 2SU/(S+U) by more than rounding on these rows.
H_MISMATCH = 0.01  # more than two-decimal rounding of S and U explains


def _rate(value: float | None, interval: list[float] | None = None) -> str:
    if value is None:
        return "–"
    if not interval:
        return f"{value:.3f}"
    return f"{value:.3f} [{interval[0]:.3f}, {interval[1]:.3f}]"


def _millions(count: int) -> str:
    return f"{count / 1e6:.2f}M"


def _recomputed_h(seen: float, unseen: float) -> float:
    return 2 * seen * unseen / (seen + unseen)


def _flagged_h(seen: float, unseen: float, printed: float) -> str:
    recomputed = _recomputed_h(seen, unseen)
    return f"{recomputed:.3f}" + (" ⚠" if abs(recomputed - printed) > H_MISMATCH else "")


def _label(row: dict[str, Any]) -> str:
    """The row's label, † when it was carried from an earlier run (bench/compare_records.py)."""
    label = row["label"] if row["group"] != "sanity" else f"*sanity:* {row['label']}"
    return label + (" †" if row.get("carried") else "")


def _accuracy_cells(row: dict[str, Any]) -> list[str]:
    accuracy = row["accuracy"]
    if accuracy is None:
        return [f"not trained: {row.get('not_trained') or 'no checkpoint'}", "–", "–"]
    return [
        _rate(accuracy["seen"]["success"], accuracy["seen"]["success_ci95"]),
        _rate(accuracy["unseen"]["success"], accuracy["unseen"]["success_ci95"]),
        _rate(accuracy.get("H"), accuracy.get("H_ci95")),
    ]


def _recall_pair_cells(row: dict[str, Any]) -> list[str]:
    """Seen / Unseen recall@M and top-1 | recalled, for Table 1."""
    accuracy = row.get("accuracy") or {}
    seen, unseen = accuracy.get("seen") or {}, accuracy.get("unseen") or {}

    def pair(key: str) -> str:
        if seen.get(key) is None or unseen.get(key) is None:
            return "–"
        return f"{seen[key]:.3f} / {unseen[key]:.3f}"

    return [pair("recall"), pair("success_given_recalled")]


def _size_cells(row: dict[str, Any]) -> list[str]:
    if "params" not in row:
        return ["–"] * 6
    params, latency = row["params"], row["latency_ms"]
    training = row.get("training") or {}
    budget = (
        f"{training.get('steps')} × {training.get('batch_size')}" if training.get("steps") else "–"
    )
    if training.get("segmentation_steps"):
        budget += f" (+{training['segmentation_steps']} seg.)"
    return [
        f"{_millions(params['trainable'])} / {_millions(params['total'])}",
        f"{row['gflops']:.2f}",
        f"{latency['eager']:.1f}",
        f"{latency['onnxruntime']:.1f}",
        budget,
        row.get("paper_row") or "–",
    ]


def table(header: list[str], lines: list[list[str]]) -> list[str]:
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows += ["| " + " | ".join(line) + " |" for line in lines]
    return rows + [""]


def _by_name(results: dict[str, Any], name_fragment: str) -> dict[str, Any] | None:
    for row in results["models"]:
        if row.get("model_name") == name_fragment:
            return row
    return None


def table_1(models: list[dict[str, Any]]) -> list[str]:
    """Our Table 1: baselines and main rows, then the sanity rows (markdown lines)."""
    header = [
        "Model",
        "Seen",
        "Unseen",
        "H",
        "Recall@M S / U",
        "Top-1 \\| recalled S / U",
        "Params trainable / total",
        "GFLOPs",
        "Eager ms",
        "ORT ms",
        "Training steps × batch",
        "Stands for (paper)",
    ]
    main_rows = [row for row in models if row["group"] in ("baseline", "main")]
    sanity = [row for row in models if row["group"] == "sanity"]
    lines = [
        [_label(row), *_accuracy_cells(row), *_recall_pair_cells(row), *_size_cells(row)]
        for row in main_rows + sanity
    ]
    return table(header, lines) + carried_note(models)


def recall_cells(figures: dict[str, Any] | None) -> list[str]:
    """top-1, recall@M, recall@64, top-1 | recalled, median rank of the first good proposal."""
    if not figures or figures.get("recall") is None:
        return ["–"] * 5
    median = figures.get("median_first_good_rank")
    return [
        _rate(figures.get("success")),
        f"{figures['recall']:.3f} @{figures.get('proposals', '?')}",
        _rate(figures.get("recall_at_64")),
        _rate(figures.get("success_given_recalled")),
        "–" if median is None else f"{median:g}",
    ]


RECALL_HEADER = ["top-1", "recall@M", "recall@64", "top-1 \\| recalled", "median first-good rank"]


def recall_tables(models: list[dict[str, Any]]) -> list[str]:
    """Proposal recall per model and split, then by prompt kind for the main rows."""
    lines = []
    for row in models:
        if row.get("accuracy") is None:
            continue
        for split in ("seen", "unseen"):
            lines.append([_label(row), split, *recall_cells(row["accuracy"].get(split))])
    out = table(["Model", "Split", *RECALL_HEADER], lines)
    kind_lines = []
    for row in models:
        if row["group"] != "main" or row.get("accuracy") is None:
            continue
        for split in ("seen", "unseen"):
            kinds = (row["accuracy"].get(split) or {}).get("by_kind") or {}
            for kind, figures in kinds.items():
                kind_lines.append(
                    [_label(row), split, kind, str(figures["n"]), *recall_cells(figures)]
                )
    if kind_lines:
        out += ["### By prompt kind (main rows)", ""]
        out += table(["Model", "Split", "Prompt kind", "n", *RECALL_HEADER], kind_lines)
    return out


README_BEGIN = "<!-- bench.compare: table 1 -->"
README_END = "<!-- /bench.compare -->"


def update_readme(path: Path, results: dict[str, Any]) -> bool:
    """Replace the README's block between the two markers with Table 1; False if absent."""
    text = path.read_text()
    if README_BEGIN not in text or README_END not in text:
        return False
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    table = "\n".join(table_1(results["models"]))
    machine = results["machine"]
    note = (
        f"Generated by `{results['generated_by']}` on {results['date']}; latencies on "
        f"{machine['processor']}, {machine['threads']} threads."
    )
    path.write_text(f"{head}{README_BEGIN}\n{note}\n\n{table}\n{README_END}{tail}")
    return True


def render(results: dict[str, Any]) -> str:
    models = results["models"]
    machine = results["machine"]
    out = [
        "# Results",
        "",
        f"Generated by `{results['generated_by']}` on {results['date']} from `{results['manifest']}`"
        " — do not edit by hand; rerun the command.",
        "",
    ]
    if results["quick"]:
        out += ["> **QUICK RUN**: a few prompts and latency runs, for tests. Not results.", ""]
    limit = results.get("prompt_limit_per_split")
    out += [
        f"Machine: {machine['platform']} ({machine['processor']}), torch {machine['torch']}, "
        f"onnxruntime {machine['onnxruntime']}, {machine['threads']} threads for both; latency = "
        f"median of {machine['latency_runs']} batch-1 runs after {machine['warmup_runs']} warm-up "
        "runs of the grasp network alone (image encoder + grasp decoder, 224×224, "
        "12 text tokens; the text encoder is excluded).",
        "",
        "Benchmark: "
        + "; ".join(
            f"{split}: generator {info.get('generator_version', '?')}, seed {info.get('seed', '?')}, "
            f"{info.get('scenes', info.get('num_scenes', '?'))} scenes"
            for split, info in results["benchmark"].items()
        )
        + (f" (at most {limit} prompts per split)." if limit else "."),
        "",
        "Success = top-1 grasp with angle ≤ 30° and IoU > 0.25 to one of the target's grasps "
        "(maskgrasp.metrics); brackets are 95% bootstrap intervals. H = 2SU/(S+U).",
        "",
        "## Table 1 on our benchmark",
        "",
    ]
    out += table_1(models)
    out += [
        "Parameters exclude the frozen text encoder (all-MiniLM-L6-v2, 22.7M); frozen parts of the "
        "grasp network (e.g. MaskGrasp's segmentation extractor) are in the total. The dense "
        "baselines' jaw size is fixed at half the predicted opening, as in GR-ConvNet's evaluation.",
        "",
        "### The paper's Table 1 (Grasp-Anything, GPU: a different dataset and machine)",
        "",
    ]
    paper_lines = []
    for name, seen, unseen, printed, params, seconds in PAPER_TABLE_1:
        paper_lines.append(
            [
                name,
                f"{seen:.2f}",
                f"{unseen:.2f}",
                f"{printed:.2f}",
                _flagged_h(seen, unseen, printed),
                params,
                seconds,
            ]
        )
    out += table(
        ["Paper row", "Seen", "Unseen", "H printed", "2SU/(S+U)", "#Params", "Time"], paper_lines
    )
    out += ["⚠: the printed H is not 2SU/(S+U) (e.g. MaskGrasp + CLIP prints 0.45 for 0.48).", ""]

    out += ["## Ablations on our benchmark", ""]
    ablation_rows = [row for row in models if row["group"] in ("ablation", "main")]
    out += table(
        ["Model", "Seen", "Unseen", "H", "Stands for (paper)"],
        [
            [_label(row), *_accuracy_cells(row), row.get("paper_row") or "–"]
            for row in ablation_rows
        ],
    )
    out += ["### The paper's ablation table (Grasp-Anything)", ""]
    out += table(
        ["Paper row", "Seen", "Unseen", "H printed", "2SU/(S+U)"],
        [
            [n, f"{s:.3f}", f"{u:.3f}", f"{h:.3f}", _flagged_h(s, u, h)]
            for n, s, u, h in PAPER_ABLATION
        ],
    )

    out += [
        "## Proposal recall",
        "",
        "recall@M: the share of present prompts for which any of the M raw proposals the scorer "
        "ranks (before NMS and gripper filters) succeeds by the same criterion against the "
        "target's grasps (the part's grasps for part prompts); recall@64 beside it whatever M "
        "is. top-1 | recalled: top-1 success among the recalled prompts. The rank is 0-based "
        "(0 = the top-1 is good). Prompt kinds: maskgrasp.evaluate.prompt_kind.",
        "",
    ]
    out += recall_tables(models)
    out += [
        "## Absent targets",
        "",
        "Prompts naming an object that is not in the scene. False-grasp rate: absent prompts "
        "the model answers with a grasp (presence ≥ threshold). Success at threshold: present "
        "prompts whose top-1 grasp succeeds and that the model calls present. Both splits pooled.",
        "",
    ]
    absent_lines = []
    for row in models:
        if row["accuracy"] is None:
            continue
        absent = row["accuracy"]["absent"]
        absent_lines.append(
            [
                _label(row),
                f"{absent['presence_threshold']:.2f}",
                f"{absent['n_absent']}",
                _rate(absent["false_grasp_rate"], absent["false_grasp_rate_ci95"]),
                f"{absent['n_present']}",
                _rate(absent["success_at_threshold"], absent["success_at_threshold_ci95"]),
                _rate(absent.get("presence_auroc")),
            ]
        )
    out += table(
        [
            "Model",
            "Threshold",
            "Absent n",
            "False-grasp rate",
            "Present n",
            "Success at threshold",
            "Presence AUROC",
        ],
        absent_lines,
    )
    out += [
        "Presence AUROC is threshold-free (0.5 = chance). Thresholds: the exported card's "
        "calibration (chosen for a validation false-grasp rate ≤ 0.10, maskgrasp.calibration), "
        "else 0.5 on the raw logit.",
        "",
    ]

    out += ["## Speed ratios", ""]
    maskgrasp, grconvnet = _by_name(results, "maskgrasp"), _by_name(results, "grconvnet_text")
    if maskgrasp and grconvnet:
        ratio = maskgrasp["latency_ms"]["onnxruntime"] / grconvnet["latency_ms"]["onnxruntime"]
        out += [
            f"- MaskGrasp / GR-ConvNet + text latency (onnxruntime): {ratio:.2f} "
            "(target ≤ 2.0; the paper's 0.116 s / 0.022 s = 5.3)."
        ]
    for row in models:
        if "latency_ms" in row:
            latency = row["latency_ms"]
            out.append(
                f"- {row['label']}: onnxruntime / eager = "
                f"{latency['onnxruntime'] / latency['eager']:.2f} ({row['onnx_source']})."
            )
    out += ["", "Raw numbers: `results/compare.json` (one file per row beside it).", ""]
    return "\n".join(out)
