"""What bench.load prints and writes: per-level lines, the summary, load.md and load.png.

Nothing here measures anything; ``python -m bench.load`` calls these with its report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from maskgrasp.pipeline_types import STAGES as PIPELINE_STAGES

STAGES = (*PIPELINE_STAGES, "total")


def fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def print_level(level: dict[str, Any]) -> None:
    label = level.get("prompts_per_request", level.get("prompts", ""))
    print(
        f"{level['mode']:>12} {label!s:>9} c={level.get('concurrency', level.get('rate'))!s:>4} "
        f"n={level['requests']:>4} errors={level['errors_by_status']} rps={level['throughput_rps']:.2f} "
        f"p50={fmt(level['p50_ms'])} p90={fmt(level['p90_ms'])} p95={fmt(level['p95_ms'])} "
        f"p99={fmt(level['p99_ms'])} server={ {k: round(v, 1) for k, v in level['server_median_ms'].items()} }",
        flush=True,
    )


def print_summary(report: dict[str, Any]) -> None:
    """The figures the targets ask for, side by side: client latency, model, text, ratio."""
    direct = report["direct_model"]
    print("summary:")
    for level in report["levels"]:
        if level["mode"] == "closed":
            print(
                f"  client ({level['prompts']} prompt, c={level['concurrency']}): "
                f"p50 {fmt(level['p50_ms'])} ms, p99 {fmt(level['p99_ms'])} ms, "
                f"errors {level['errors_by_status'] or 'none'}"
            )
    print(
        f"  model (image encoder + grasp decoder, batch 1, {direct['intra_op_threads']:.0f} "
        f"threads, spinning off, {direct.get('provider', 'CPUExecutionProvider')}): "
        f"{direct['model_ms']:.2f} ms (before / after the load: "
        f"{' / '.join(fmt(value) for value in direct.get('model_ms_before_after', []))} ms); "
        f"decode + letterbox of the 640x480 JPEG {direct.get('decode_ms', float('nan')):.2f} ms"
    )
    print(
        f"  text stage: cached {direct['text_cached_ms']:.4f} ms (≤ 0.1), "
        f"new prompt {direct['text_uncached_ms']:.2f} ms (≤ 3)"
    )
    ratios = report.get("ratios", {})

    def shown(key: str, digits: int = 2) -> str:
        value = ratios.get(key)
        return "-" if value is None else f"{value:.{digits}f}"

    print(f"  client p50 (cached, c=1) / model time = {shown('client_p50_over_model')} (≤ 1.5)")
    print(
        f"  serving efficiency (req/s at c=8 × model time) = {shown('serving_efficiency_c8')}"
        " (≥ 0.9)"
    )
    print(f"  overhead (client p50 at c=1 − model time) = {shown('overhead_ms_c1', 1)} ms (≤ 4)")
    if "window_run" in report:
        window = report["window_run"].get("batch_window_ms")
        print(
            f"  with a {window:g} ms batching window: c=1 p50 / the default run's = "
            f"{shown('c1_p50_window_run_over_default', 3)} (≤ 1.10 when batching is on); "
            f"serving efficiency {shown('serving_efficiency_c8_window_run')}"
        )


def write_markdown(report: dict[str, Any], path: Path) -> None:
    header = (
        "| mode | prompts | load | requests | errors | req/s | p50 | p90 | p95 | p99 | "
        + " | ".join(f"server {stage}" for stage in STAGES)
        + " |"
    )
    lines = [f"# Load results ({report['url']})", "", header, "|" + "---|" * (10 + len(STAGES))]
    for level in report["levels"]:
        stages = " | ".join(fmt(level["server_median_ms"].get(stage)) for stage in STAGES)
        load = level.get("concurrency", level.get("rate"))
        lines.append(
            f"| {level['mode']} | {level.get('prompts_per_request', level.get('prompts', ''))} | {load} | "
            f"{level['requests']} | {level['errors_by_status'] or '-'} | {level['throughput_rps']:.2f} | "
            f"{fmt(level['p50_ms'])} | {fmt(level['p90_ms'])} | {fmt(level['p95_ms'])} | {fmt(level['p99_ms'])} | {stages} |"
        )
    lines += [
        "",
        "Latencies in ms (client side, accepted requests); server stages are medians of timing_ms.",
    ]
    for key in ("direct_model", "multi_prompt_cost", "overload_summary", "ratios"):
        if key in report:
            lines += ["", f"**{key}**: `{json.dumps(report[key])}`"]
    path.write_text("\n".join(lines) + "\n")


def write_plot(levels: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4.5))
    for kind in ("cached", "uncached"):
        rows = [level for level in levels if level["mode"] == "closed" and level["prompts"] == kind]
        if rows:
            load = [row["concurrency"] for row in rows]
            axis.plot(load, [row["p50_ms"] for row in rows], "o-", label=f"p50 ({kind})")
            axis.plot(load, [row["p99_ms"] for row in rows], "s--", label=f"p99 ({kind})")
    axis.set_xscale("log", base=2)
    axis.set_xlabel("concurrent requests")
    axis.set_ylabel("client latency (ms)")
    axis.set_title("POST /grasp latency against load")
    axis.grid(True, alpha=0.3)
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
