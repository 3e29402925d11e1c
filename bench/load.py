"""Load generator for the maskgrasp service, on the async client (httpx).

One command, a server it starts itself and every figure the targets ask for:

    python -m bench.load --spawn --direct-model models/default          # sweep + multi-prompt
    python -m bench.load --spawn --direct-model models/default --prompts cached \
        --concurrency 1,8 --multi-prompt '' --compare-window 5          # the serving goals
    python -m bench.load --spawn --overload --concurrency 160           # load shedding
    python -m bench.load --url http://127.0.0.1:8000 --rate 5 --duration 20   # open loop

Modes: a closed-loop concurrency sweep (default 1,2,4,8,16) with cached (one repeated prompt)
and/or unique prompts; a multi-prompt run (1,2,4,8 prompts per request, concurrency 1) giving
the cost of each extra prompt; an open-loop fixed-rate run (`--rate R --duration S`); and an
overload burst (`--overload`). Warm-up requests are never counted. `--direct-model DIR` also
times the model through maskgrasp.pipeline as the service sets it up (batch-1 image encoder +
grasp decoder, default threads, spinning off), before the server starts and after it stops,
and prints the figures the targets ask for: serving efficiency = requests/s at concurrency 8
(cached prompt, 640×480 JPEG) × that model time (goal ≥ 0.9), and overhead = client p50 at
concurrency 1 − model time (goal ≤ 4 ms). `--compare-window MS` reruns the load with dynamic
batching on (MASKGRASP_BATCH_WINDOW_MS=MS) and prints its c=1 p50 over the default run's and
its c=8 efficiency.
Writes load.json, load.md and load.png to `--out` (default results/load/).

Closed loops send each worker's requests on its own keep-alive connection (h11,
bench.load_http.KeepAliveConnection; `--client httpx` for the Python client instead): httpx
spends ~2.7 ms of client CPU per request here, on the cores the server uses, which would count
in the c=1 p50 and take CPU from the service at c=8 (measured: 0.5 ms per request with h11).

The overload burst sends each request on its own connection with a minimal HTTP/1.1 client
(h11 over asyncio streams), as that many separate clients would: httpx's connection pool
spends seconds of client CPU dispatching 160 simultaneous requests (measured here: 503 p95
0.6-4.8 s against a server that answers 503 at once, 56 ms with one connection per request),
which would time the load generator instead of the service.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
import uuid
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.load_http import Sample, closed_loop, open_loop, raw_post, raw_request, spawn_server
from bench.load_model import (
    CACHED_PROMPT,
    batch_cost,
    direct_model_times,
    make_test_image,
    unique_prompt,
)
from bench.load_report import STAGES, fmt, print_level, print_summary, write_markdown, write_plot
from maskgrasp_client import AsyncGraspClient, PreparedRequest, prepare_grasp_request

__all__ = ["CACHED_PROMPT", "batch_cost", "direct_model_times", "make_test_image", "main"]

MULTI_PROMPTS = [
    "pick up the red mug by its handle",
    "grab the blue box",
    "give me the green bottle",
    "hold the yellow banana",
    "pick up the scissors by the handle",
    "take the black remote",
    "lift the white bowl by its rim",
    "grasp the orange ball",
]


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(samples: list[Sample], wall_s: float, **labels: Any) -> dict[str, Any]:
    """Requests, errors by status, throughput, latency percentiles, server stage medians."""
    accepted = [s for s in samples if s.status == 200]
    latencies = [s.latency_ms for s in accepted]
    stages = {
        stage: statistics.median(values)
        for stage in STAGES
        if (
            values := [s.timing_ms[stage] for s in accepted if s.timing_ms and stage in s.timing_ms]
        )
    }
    rejected = [s.latency_ms for s in samples if s.status == 503]
    return {
        **labels,
        "requests": len(samples),
        "ok": len(accepted),
        "errors_by_status": dict(Counter(str(s.status) for s in samples if s.status != 200)),
        "throughput_rps": len(accepted) / wall_s if wall_s > 0 else 0.0,
        "wall_s": wall_s,
        **{f"p{q}_ms": percentile(latencies, q) for q in (50, 90, 95, 99)},
        "p95_503_ms": percentile(rejected, 95),
        "server_median_ms": stages,
    }


def constant(body: PreparedRequest) -> Callable[[int], PreparedRequest]:
    return lambda index: body


def body_factory(
    image: bytes, prompts: str, nonce: int, top_k: int
) -> Callable[[int], PreparedRequest]:
    if prompts == "cached":
        cached = prepare_grasp_request(image, CACHED_PROMPT, top_k=top_k)
        return lambda index: cached
    return lambda index: prepare_grasp_request(image, unique_prompt(index, nonce), top_k=top_k)


async def warm_up(
    client: AsyncGraspClient, image: bytes, count: int, concurrency: int = 1, lean: bool = False
) -> None:
    body = prepare_grasp_request(image, CACHED_PROMPT)
    await closed_loop(client, lambda index: body, concurrency, count, lean)


async def run_sweep(
    client: AsyncGraspClient, image: bytes, args: argparse.Namespace
) -> list[dict[str, Any]]:
    kinds = ["cached", "uncached"] if args.prompts == "both" else [args.prompts]
    lean = args.client == "lean"
    nonce = int(uuid.uuid4().int % 10**6) * 1000
    levels = []
    for kind in kinds:
        for concurrency in args.concurrency:
            await warm_up(client, image, concurrency, concurrency, lean)
            total = max(args.requests, 4 * concurrency)
            samples, wall = await closed_loop(
                client, body_factory(image, kind, nonce, args.top_k), concurrency, total, lean
            )
            nonce += total
            levels.append(
                summarise(samples, wall, mode="closed", prompts=kind, concurrency=concurrency)
            )
            print_level(levels[-1])
    return levels


async def run_multi_prompt(
    client: AsyncGraspClient, image: bytes, args: argparse.Namespace
) -> dict[str, Any]:
    rows = []
    for count in args.multi_prompt:
        body = prepare_grasp_request(image, MULTI_PROMPTS[:count], top_k=args.top_k)
        same_body = constant(body)
        lean = args.client == "lean"
        await closed_loop(client, same_body, 1, 3, lean)  # fills the text cache too
        samples, wall = await closed_loop(client, same_body, 1, args.requests, lean)
        rows.append(
            summarise(samples, wall, mode="multi_prompt", prompts_per_request=count, concurrency=1)
        )
        print_level(rows[-1])
    counts = [row["prompts_per_request"] for row in rows]
    client_p50 = [row["p50_ms"] for row in rows]
    model = [row["server_median_ms"].get("model", float("nan")) for row in rows]
    slope = float(np.polyfit(counts, client_p50, 1)[0]) if len(rows) > 1 else None
    model_slope = float(np.polyfit(counts, model, 1)[0]) if len(rows) > 1 else None
    print(f"cost per extra prompt: client {slope:.2f} ms, server model stage {model_slope:.2f} ms")
    return {"levels": rows, "ms_per_extra_prompt": slope, "model_ms_per_extra_prompt": model_slope}


async def run_overload(
    client: AsyncGraspClient, image: bytes, args: argparse.Namespace
) -> dict[str, Any]:
    body = prepare_grasp_request(image, CACHED_PROMPT, top_k=args.top_k)
    single, single_wall = await closed_loop(
        client, lambda index: body, 1, args.requests, args.client == "lean"
    )
    single_p50 = percentile([s.latency_ms for s in single if s.status == 200], 50)
    burst_size = max(args.concurrency)
    request = raw_request(client.base_url, body, client.headers)
    samples: list[Sample] = []
    start = time.perf_counter()
    for _ in range(args.waves):
        samples += await asyncio.gather(*(raw_post(request) for _ in range(burst_size)))
    summary = summarise(
        samples, time.perf_counter() - start, mode="overload", concurrency=burst_size
    )
    statuses = {s.status for s in samples}
    summary.update(
        single_p50_ms=single_p50,
        only_200_or_503=statuses <= {200, 503},
        accepted_p99_over_single_p50=(summary["p99_ms"] / single_p50)
        if summary["p99_ms"] and single_p50
        else None,
    )
    summary["meets_targets"] = bool(
        summary["only_200_or_503"]
        and (summary["p95_503_ms"] is None or summary["p95_503_ms"] <= 250)
        and (summary["accepted_p99_over_single_p50"] or 0) <= 15
    )
    print_level(summary)
    print(
        f"overload: statuses {sorted(statuses)}, 503 p95 {fmt(summary['p95_503_ms'])} ms (≤ 250), "
        f"accepted p99 / single p50 = {fmt(summary['accepted_p99_over_single_p50'])} (≤ 15)"
    )
    return summary


def level_of(report: dict[str, Any], concurrency: int) -> dict[str, Any] | None:
    """The closed-loop cached-prompt level at `concurrency`, if the sweep ran it."""
    return next(
        (
            level
            for level in report["levels"]
            if level.get("mode") == "closed"
            and level.get("prompts") == "cached"
            and level.get("concurrency") == concurrency
        ),
        None,
    )


def serving_figures(report: dict[str, Any]) -> dict[str, float]:
    """Serving efficiency (req/s at c=8 × batch-1 model time) and overhead (c=1 p50 − model)."""
    model_ms = report["direct_model"]["model_ms"]
    figures: dict[str, float] = {}
    single, eight = level_of(report, 1), level_of(report, 8)
    if single and single["p50_ms"]:
        figures["client_p50_over_model"] = single["p50_ms"] / model_ms
        figures["overhead_ms_c1"] = single["p50_ms"] - model_ms
    if eight and eight["throughput_rps"]:
        figures["serving_efficiency_c8"] = eight["throughput_rps"] * model_ms / 1000.0
    other = report.get("window_run")
    if other and single and single["p50_ms"]:
        other_single = level_of(other, 1)
        if other_single and other_single["p50_ms"]:
            figures["c1_p50_window_run_over_default"] = other_single["p50_ms"] / single["p50_ms"]
        other_eight = level_of(other, 8)
        if other_eight and other_eight["throughput_rps"]:
            figures["serving_efficiency_c8_window_run"] = (
                other_eight["throughput_rps"] * model_ms / 1000.0
            )
    return figures


async def run(args: argparse.Namespace, url: str) -> dict[str, Any]:
    image = make_test_image()
    report: dict[str, Any] = {
        "url": url,
        "levels": [],
        "args": {k: str(v) for k, v in vars(args).items()},
    }
    connections = max(max(args.concurrency), int(args.rate or 0) * 4, 8)
    async with AsyncGraspClient(url, max_connections=connections, timeout_s=args.timeout) as client:
        report["model"] = await client.model_info()
        await warm_up(client, image, args.warmup)
        if args.overload:
            report["overload_summary"] = await run_overload(client, image, args)
            report["levels"].append(report["overload_summary"])
        elif args.rate:
            samples, wall = await open_loop(
                client,
                body_factory(
                    image, "cached" if args.prompts == "both" else args.prompts, 10**7, args.top_k
                ),
                args.rate,
                args.duration,
            )
            report["levels"].append(
                summarise(samples, wall, mode="open", prompts=args.prompts, rate=args.rate)
            )
            print_level(report["levels"][-1])
        else:
            report["levels"] += await run_sweep(client, image, args)
            if args.multi_prompt:
                multi = await run_multi_prompt(client, image, args)
                report["levels"] += multi["levels"]
                report["multi_prompt_cost"] = {k: v for k, v in multi.items() if k != "levels"}
    return report


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    def int_list(text: str) -> list[int]:
        return [int(part) for part in text.split(",") if part]

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--url", help="a running server; or use --spawn")
    parser.add_argument(
        "--spawn", action="store_true", help="start python -m service on a free port"
    )
    parser.add_argument(
        "--env", action="append", default=[], metavar="KEY=VALUE", help="for --spawn"
    )
    parser.add_argument("--concurrency", type=int_list, default=[1, 2, 4, 8, 16])
    parser.add_argument(
        "--requests", type=int, default=30, help="requests per level (≥ 4×concurrency)"
    )
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--prompts", choices=["cached", "uncached", "both"], default="both")
    parser.add_argument("--multi-prompt", type=int_list, default=[1, 2, 4, 8], help="'' to skip")
    parser.add_argument("--rate", type=float, help="open loop: requests per second")
    parser.add_argument("--duration", type=float, default=20.0, help="open loop: seconds")
    parser.add_argument(
        "--overload", action="store_true", help="burst of max(--concurrency) requests"
    )
    parser.add_argument("--waves", type=int, default=2, help="overload bursts")
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument(
        "--client",
        choices=["lean", "httpx"],
        default="lean",
        help="closed loops: a keep-alive h11 connection per worker (default; httpx's client "
        "CPU, ~2.7 ms a request here, would be timed and take the server's cores) or httpx",
    )
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument(
        "--direct-model",
        type=Path,
        help="also time the model through maskgrasp.pipeline (before and after the load) and "
        "print serving efficiency and overhead",
    )
    parser.add_argument(
        "--batch-cost",
        action="store_true",
        help="with --direct-model: model time per frame at batch 1, 2, 4, 8 (wall and CPU)",
    )
    parser.add_argument(
        "--compare-window",
        type=float,
        metavar="MS",
        help="with --spawn: rerun the load with MASKGRASP_BATCH_WINDOW_MS=MS (dynamic batching "
        "on) and compare c=1 p50 and c=8 efficiency with the default run",
    )
    parser.add_argument("--out", type=Path, default=Path("results/load"))
    args = parser.parse_args(argv)
    if not args.url and not args.spawn:
        parser.error("give --url or --spawn")
    if args.compare_window is not None and not args.spawn:
        parser.error("--compare-window needs --spawn")
    return args


def served(args: argparse.Namespace, env: list[str]) -> dict[str, Any]:
    """One load run against a server (spawned with `env` when --spawn)."""
    process, url = spawn_server(env) if args.spawn else (None, args.url)
    try:
        return asyncio.run(run(args, url))
    finally:
        if process is not None:
            process.terminate()
            process.wait(timeout=30)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    before = direct_model_times(args.direct_model) if args.direct_model else None
    report = served(args, args.env)
    if args.compare_window is not None:
        window = f"MASKGRASP_BATCH_WINDOW_MS={args.compare_window:g}"
        print(f"the same load again with {window}")
        report["window_run"] = served(args, [*args.env, window])
        report["window_run"]["batch_window_ms"] = args.compare_window
    if args.direct_model and before is not None:
        # Timed before the server started and after it stopped: the machine's load may drift.
        after = direct_model_times(args.direct_model)
        pooled = before["model_samples_ms"] + after["model_samples_ms"]
        report["direct_model"] = {
            **after,
            "model_ms": statistics.median(pooled),
            "model_ms_before_after": [before["model_ms"], after["model_ms"]],
            "model_samples_ms": pooled,
        }
        shown = {k: v for k, v in report["direct_model"].items() if k != "model_samples_ms"}
        print(f"direct model: {shown}")
        report["ratios"] = serving_figures(report)
        print_summary(report)
    if args.batch_cost and args.direct_model:
        report["batch_cost"] = batch_cost(args.direct_model)
        print(
            "batch cost per frame (wall / process CPU ms): "
            + ", ".join(
                f"batch {size} {cost['wall_ms_per_frame']:.1f} / {cost['cpu_ms_per_frame']:.1f}"
                for size, cost in report["batch_cost"].items()
            )
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "load.json").write_text(json.dumps(report, indent=2))
    write_markdown(report, args.out / "load.md")
    if any(level["mode"] == "closed" for level in report["levels"]):
        write_plot(report["levels"], args.out / "load.png")
    print(
        f"wrote {args.out}/load.json, load.md"
        + (", load.png" if (args.out / "load.png").exists() else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
