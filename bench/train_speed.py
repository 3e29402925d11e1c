"""Training speed: today's on-the-fly path against the fast path, same model, batch and threads.

    python -m bench.train_speed --steps 20 --json results/train_speed.json

Both paths run the real trainer (maskgrasp.train) on the shipped long recipe
(configs/maskgrasp_long.toml) without its segmentation stage, in this one process, three
repeats each, alternating: the old path renders scenes on the fly and runs the whole network in
fp32 (`data.fast_path = false`, as before the fast path existed); the new path is the recipe as it
ships (pool of pre-rendered views with cached frozen features, its precision and memory format).
Steady state = the optimiser steps after `--warmup`. The one-off set-up of the new path
(rendering the pool, filling the feature cache, embedding its prompts) is measured on a pool of
`--pool-scenes` scenes and charged per view; `ratio` amortises it over the long recipe, where each
of its views is used samples / views times:

    ratio = old s/sample / (new s/sample + setup s/view * views / samples)
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path
from typing import Any

import torch

from maskgrasp.train import load_recipe, train


def _steady_seconds_per_step(metrics: Path) -> float:
    records = [json.loads(line) for line in metrics.read_text().splitlines()]
    grasp = [r for r in records if r["stage"] == "grasp"]
    first, last = grasp[0], grasp[-1]  # the first record closes the warm-up
    return (last["time"] - first["time"]) / (last["step"] - first["step"])


def _run(config: str, folder: Path, overrides: list[str]) -> Path:
    train(load_recipe(config, [f"run.out_dir={folder}", "train.resume=false", *overrides]))
    return folder / "metrics.jsonl"


def measure(
    config: str, steps: int, warmup: int, repeats: int, pool_scenes: int, work: Path
) -> dict[str, Any]:
    long = load_recipe(config)
    batch = int(long["train"]["batch_size"])
    common = [
        "segmentation.steps=0",
        f"train.steps={warmup + steps}",
        f"train.log_every={warmup}",
        f"train.checkpoint_every={10 * (warmup + steps)}",
        f"data.pool_dir={work / 'pools'}",
        f"data.pool_scenes={pool_scenes}",
    ]
    old = [*common, "data.fast_path=false", 'train.precision="fp32"', "train.channels_last=false"]
    new = [*common, "data.fast_path=true"]
    setup = json.loads((_run(config, work / "setup", new)).read_text().splitlines()[0])
    assert setup["stage"] == "pool" and setup["views_built"] > 0
    setup_per_view = setup["setup_seconds"] / setup["views_built"]
    old_seconds, new_seconds = [], []
    for repeat in range(repeats):
        old_seconds.append(_steady_seconds_per_step(_run(config, work / f"old{repeat}", old)))
        new_seconds.append(_steady_seconds_per_step(_run(config, work / f"new{repeat}", new)))
    old_per_sample = statistics.median(old_seconds) / batch
    new_per_sample = statistics.median(new_seconds) / batch
    samples = int(long["train"]["steps"]) * batch
    views = int(long["data"]["pool_scenes"]) * int(long["data"]["views_per_scene"])
    amortised = new_per_sample + setup_per_view * views / samples
    return {
        "command": "python -m bench.train_speed",
        "config": config,
        "batch_size": batch,
        "threads": torch.get_num_threads(),
        "steps": steps,
        "warmup": warmup,
        "old_seconds_per_step": old_seconds,
        "new_seconds_per_step": new_seconds,
        "old_samples_per_s": 1.0 / old_per_sample,
        "new_samples_per_s": 1.0 / new_per_sample,
        "steady_state_new_over_old": old_per_sample / new_per_sample,
        "setup_s_per_view": setup_per_view,
        "setup_views": setup["views_built"],
        "long_recipe_samples": samples,
        "long_recipe_views": views,
        "uses_per_view": samples / views,
        "new_amortised_samples_per_s": 1.0 / amortised,
        "ratio": old_per_sample / amortised,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.train_speed", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--config", default="configs/maskgrasp_long.toml")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pool-scenes", type=int, default=256, help="scenes of the set-up pool")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args(argv)
    if args.steps % args.warmup:
        parser.error("--steps must be a multiple of --warmup (log records close the windows)")
    with tempfile.TemporaryDirectory(prefix="train_speed_") as folder:
        result = measure(
            args.config, args.steps, args.warmup, args.repeats, args.pool_scenes, Path(folder)
        )
    print(f"old (on the fly, fp32)      {result['old_samples_per_s']:7.1f} samples/s")
    print(f"new (view pool + cache)     {result['new_samples_per_s']:7.1f} samples/s")
    print(f"steady state new/old        {result['steady_state_new_over_old']:7.2f}")
    print(f"set-up                      {result['setup_s_per_view'] * 1000:7.1f} ms per view")
    print(
        f"amortised over {result['long_recipe_samples']:,} samples / "
        f"{result['long_recipe_views']:,} views ({result['uses_per_view']:.2f} uses each): "
        f"{result['new_amortised_samples_per_s']:.1f} samples/s"
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    print(f"ratio {result['ratio']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
