"""bench.load end to end: it spawns a real server on loopback (the tiny model), drives it, and
writes the report the targets are read from. Figures are not judged here (benchmarks prove
performance); the test proves the script runs and reports what it claims to.

    python -m pytest -q tests/test_bench_load.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO_ROOT


def run_load(model_dir: Path, *arguments: str) -> subprocess.CompletedProcess[str]:
    """bench.load against a server it spawns on `model_dir`."""
    return subprocess.run(
        [sys.executable, "-m", "bench.load", "--spawn", "--env", f"MASKGRASP_MODEL_DIR={model_dir}"]
        + list(arguments),
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_sweep_multi_prompt_and_direct_model_figures(tiny_model_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "load"
    done = run_load(
        tiny_model_dir,
        "--concurrency",
        "1,2",
        "--requests",
        "8",
        "--warmup",
        "2",
        "--prompts",
        "both",
        "--multi-prompt",
        "1,2",
        "--direct-model",
        str(tiny_model_dir),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads((out / "load.json").read_text())
    closed = [level for level in report["levels"] if level["mode"] == "closed"]
    assert {(level["prompts"], level["concurrency"]) for level in closed} == {
        ("cached", 1),
        ("cached", 2),
        ("uncached", 1),
        ("uncached", 2),
    }
    for level in closed:
        assert level["requests"] == 8 and not level["errors_by_status"]
        assert 0 < level["p50_ms"] <= level["p99_ms"]
        assert level["server_median_ms"]["model"] > 0
    assert report["direct_model"]["model_ms"] > 0
    assert report["multi_prompt_cost"]
    assert report["ratios"]["client_p50_over_model"] > 1.0  # HTTP can only add time
    assert (out / "load.md").is_file() and (out / "load.png").is_file()
    assert "client p50 (cached, c=1) / model time" in done.stdout


def test_overload_answers_only_200_or_503(tiny_model_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "overload"
    done = run_load(
        tiny_model_dir,
        "--env",
        "MASKGRASP_MAX_QUEUED_REQUESTS=2",
        "--overload",
        "--concurrency",
        "24",
        "--requests",
        "6",
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "load.json").read_text())["overload_summary"]
    assert summary["only_200_or_503"]
    assert summary["errors_by_status"].get("503", 0) > 0, "a queue of 2 must shed a burst of 24"


def test_serving_efficiency_overhead_and_window_comparison(
    tiny_model_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "serving"
    done = run_load(
        tiny_model_dir,
        "--prompts",
        "cached",
        "--concurrency",
        "1,8",
        "--requests",
        "8",
        "--warmup",
        "2",
        "--multi-prompt",
        "",
        "--direct-model",
        str(tiny_model_dir),
        "--compare-window",
        "20",
        "--batch-cost",
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads((out / "load.json").read_text())
    ratios, direct = report["ratios"], report["direct_model"]
    level_8 = next(lv for lv in report["levels"] if lv.get("concurrency") == 8)
    level_1 = next(lv for lv in report["levels"] if lv.get("concurrency") == 1)
    assert ratios["serving_efficiency_c8"] == level_8["throughput_rps"] * direct["model_ms"] / 1000
    assert ratios["overhead_ms_c1"] == level_1["p50_ms"] - direct["model_ms"]
    assert len(direct["model_ms_before_after"]) == 2 and direct["provider"]
    assert report["window_run"]["batch_window_ms"] == 20.0
    assert ratios["c1_p50_window_run_over_default"] > 0
    assert ratios["serving_efficiency_c8_window_run"] > 0
    assert set(report["batch_cost"]) == {"1", "2", "4", "8"}
    assert all(cost["cpu_ms_per_frame"] > 0 for cost in report["batch_cost"].values())
    for line in (
        "serving efficiency (req/s at c=8",
        "overhead (client p50 at c=1",
        "20 ms batching",
        "batch cost per frame",
    ):
        assert line in done.stdout, done.stdout[-2000:]


def test_timing_counts_warmup_apart_and_measures_the_call() -> None:
    from maskgrasp.timing import median_ms, sample_ms

    calls: list[float] = []

    def sleep_3ms() -> None:
        calls.append(time.perf_counter())
        time.sleep(0.003)

    samples = sample_ms(sleep_3ms, repeats=4, warmup=2)
    assert len(calls) == 6 and len(samples) == 4
    assert all(3.0 <= sample < 50.0 for sample in samples)
    assert 3.0 <= median_ms(sleep_3ms, repeats=3, warmup=0) < 50.0
    assert len(calls) == 9
