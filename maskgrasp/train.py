"""Training: segmentation pre-training, then the grasp stage, on generated scenes.

The segmentation stage renders scenes on the fly; the grasp stage of frozen-backbone MaskGrasp
recipes takes the fast path (maskgrasp/fastpath.py: pre-rendered views with cached frozen
features), other models render on the fly too: the pool's views (`data.views = "pool"`, the
comparison's same data) or the stream. Recipes: maskgrasp/recipe.py, configs/*.toml.

    python -m maskgrasp.train --config configs/maskgrasp.toml [section.key=value ...]
    torchrun --nproc-per-node 4 -m maskgrasp.train --config configs/maskgrasp.toml

CPU by default, CUDA when present, DistributedDataParallel under torchrun. The run folder
(`run.out_dir`) holds `last.pt` (resumable: model, optimiser, step, stage, RNG, recipe),
`model.pt` (the small final checkpoint for evaluation and export: no optimiser, no text
encoder), `metrics.jsonl` and `text_cache.pt` (the prompts' frozen embeddings, so a machine
without the text model can train with `text.embedding_cache`). Models that define
`compute_losses(outputs, batch)` (the baselines) train with it and skip the segmentation stage.
Fine-tuning on an imported folder: configs/finetune.toml (`train.init_from`, `data.path`),
walked through in docs/own-data.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import random
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from maskgrasp.data.stream import make_loader, to_device
from maskgrasp.fastpath import (
    CachedForward,
    coverage,
    make_pool_loader,
    numerics,
    prepare_pool,
    rendered_views,
    resolved_numerics,
    uses_fast_path,
)
from maskgrasp.losses import maskgrasp_losses, segmentation_loss
from maskgrasp.model.registry import build_model
from maskgrasp.recipe import load_recipe
from maskgrasp.text import TextEncoder
from maskgrasp.train_state import (
    WeightAverage,
    model_checkpoint,
    save_last,
    set_rng_state,
    weight_average,
)
from maskgrasp.warmstart import initial_weights, load_extractor

GRASP_LOSS_KEYS = ("grasp", "correspondence", "proposal_heat", "presence", "positive_fraction")
# Data options only the pool's views carry (maskgrasp.data.pool_batches, maskgrasp.fastpath).
POOL_ONLY_DATA_OPTIONS = ("unfamiliar_objects", "unknown_nouns", "novel_names")


def unwrap(model: nn.Module) -> Any:
    """The model inside DDP; typed Any since models carry their own attributes (config, ...)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def make_optimizer(model: nn.Module, lr: float, weight_decay: float) -> torch.optim.Optimizer:
    decay: list[nn.Parameter] = []
    no_decay: list[nn.Parameter] = []
    for parameter in model.parameters():
        if parameter.requires_grad:
            (decay if parameter.ndim > 1 else no_decay).append(parameter)
    groups = [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=lr)


def learning_rate(step: int, total: int, base: float, warmup: int) -> float:
    if step < warmup:
        return base * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return base * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))


# ------------------------------------------------------------------ one stage
class SegmentationForward(nn.Module):
    """The segmentation pre-training forward as a module, so DDP synchronises its gradients."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model: Any = model

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        result: dict[str, torch.Tensor] = self.model.encode_segmentation(image)
        return result


def run_stage(
    stage: str,
    model: nn.Module,
    recipe: dict[str, Any],
    text: TextEncoder,
    device: torch.device,
    rank: int,
    world: int,
    out_dir: Path,
    state: dict[str, Any],
    resolved: dict[str, str],
) -> None:
    """Train one stage to its step budget, resuming from `state` when it holds this stage;
    `resolved`: the recipe's precisions as this device runs them (resolved_numerics)."""
    core: Any = unwrap(model)
    settings = recipe["segmentation" if stage == "segmentation" else "train"]
    train = recipe["train"]
    total = int(settings["steps"])
    if hasattr(core, "set_stage"):
        core.set_stage(stage)
    optimizer = make_optimizer(core, float(settings["lr"]), float(settings["weight_decay"]))
    step = 0
    if state.get("stage") == stage:
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
    if step >= total:
        if stage == "grasp" and "weight_average" in state:
            finished = WeightAverage(core, float(state["weight_average"]["decay"]))
            finished.load_state_dict(state["weight_average"])
            finished.copy_to(core)
        return
    fast = stage == "grasp" and uses_fast_path(recipe, core, device)
    channels_last = bool(train["channels_last"]) and stage == "grasp"
    if channels_last:
        core.to(memory_format=torch.channels_last)
    average = weight_average(core, float(train["ema_decay"])) if stage == "grasp" else None
    if average is not None and "weight_average" in state:
        average.load_state_dict(state["weight_average"])
    pool = (
        prepare_pool(recipe, core, text, rank, world, resolved["data.text_precision"])
        if fast
        else None
    )
    if pool is not None and rank == 0:
        with (out_dir / "metrics.jsonl").open("a") as handle:
            record = {"stage": "pool", "dir": str(pool.dir), **pool.setup, "time": time.time()}
            handle.write(json.dumps(record) + "\n")
    trained: nn.Module = SegmentationForward(core) if stage == "segmentation" else core
    if pool is not None:
        trained = CachedForward(core, pool.feature_meta()["shapes"], channels_last)
    if world > 1:
        trained = nn.parallel.DistributedDataParallel(
            trained, device_ids=[device.index] if device.type == "cuda" else None
        )
    trained.train()
    if train.get("freeze_batchnorm"):
        for module in core.modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm):
                module.eval()
    input_size = int(core.config.input_size)
    batch_size = int(settings["batch_size"])
    # The pool's samples: cached features (fast path), else images rendered (data.views="pool").
    views = rendered_views(recipe, input_size) if stage == "grasp" and pool is None else pool
    if stage == "grasp" and views is None:
        # The on-the-fly stream draws none of these; silently training without them would
        # report a recipe that never ran (e.g. the long recipe on CUDA, where the fast path is off).
        for option in POOL_ONLY_DATA_OPTIONS:
            if float(recipe["data"][option]):
                raise ValueError(f'data.{option} needs pool views (fast path or views = "pool")')
    loader = (
        make_pool_loader(views, recipe, batch_size, step, rank, world)
        if views is not None
        else make_loader(
            recipe,
            input_size,
            batch_size,
            step,
            7919 if stage == "segmentation" else 0,
            rank,
            world,
        )
    )
    precision = resolved["train.precision"] if stage == "grasp" else "fp32"
    stride = int(getattr(core.config, "feature_stride", 4))
    size_reference = float(getattr(core.config, "size_reference", 16.0))
    log_path = out_dir / "metrics.jsonl"
    progress = tqdm(total=total, initial=step, desc=stage, disable=rank != 0, dynamic_ncols=True)
    window: dict[str, list[float]] = {}
    other_prompts = int(recipe["loss"]["name_contrast_prompts"])
    started = window_started = time.perf_counter()
    first_step = window_first = step
    while step < total:
        batch = to_device(next(loader), device)
        lr = learning_rate(step, total, float(settings["lr"]), int(train["warmup_steps"]))
        for group in optimizer.param_groups:
            group["lr"] = lr
        if stage == "segmentation":
            outputs = trained(batch["image"])
            losses = segmentation_loss(
                outputs["pred_foreground"],
                outputs["pred_instance_embedding"],
                batch["gt_instance_masks"],
                batch["gt_instance_masks_valid"],
            )
        else:
            tokens, mask = text.encode(batch["prompt"])
            # Only MaskGrasp's forward takes it (maskgrasp.losses_names); 0 leaves it out.
            contrast = {"other_prompts": other_prompts} if other_prompts else {}
            with numerics(core, precision, device):
                outputs = trained(
                    batch["frozen" if pool is not None else "image"],
                    tokens.to(device),
                    mask.to(device),
                    **contrast,
                )
            if hasattr(core, "compute_losses"):
                losses = core.compute_losses(outputs, batch)
            else:
                losses = maskgrasp_losses(outputs, batch, stride, size_reference, recipe["loss"])
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        trainable = [p for p in core.parameters() if p.requires_grad]
        gradient_norm = torch.nn.utils.clip_grad_norm_(trainable, float(train["grad_clip"]))
        optimizer.step()
        if average is not None:
            average.update(core)
        step += 1
        for key, value in losses.items():
            window.setdefault(key, []).append(float(value.detach()))
        progress.update(1)
        if step % int(train["log_every"]) == 0 or step == total:
            means = {key: sum(v) / len(v) for key, v in window.items()}
            window.clear()
            now = time.perf_counter()
            seconds = (now - started) / (step - first_step)
            window_seconds = (now - window_started) / (step - window_first)
            window_started, window_first = now, step
            shown = {k: f"{means[k]:.3f}" for k in ("loss", *GRASP_LOSS_KEYS) if k in means}
            progress.set_postfix(shown, refresh=False)
            if rank == 0:
                record = {
                    "stage": stage,
                    "step": step,
                    "lr": lr,
                    "seconds_per_step": seconds,
                    "window_seconds_per_step": window_seconds,
                    "gradient_norm": float(gradient_norm),
                    **means,
                    "time": time.time(),
                }
                if views is not None:
                    samples = step * batch_size * world
                    record.update(coverage(views, int(recipe["data"]["seed"]), samples))
                with log_path.open("a") as handle:
                    handle.write(json.dumps(record) + "\n")
        if rank == 0 and (step % int(train["checkpoint_every"]) == 0 or step == total):
            save_last(core, optimizer, recipe, text, stage, step, out_dir, average)
    progress.close()
    if average is not None:  # the run's final weights (model.pt) are the average
        average.copy_to(core)
    state.clear()
    if rank == 0 and stage == "segmentation":
        # Kept apart from last.pt (which the grasp stage overwrites) so that other recipes with
        # the same segmentation extractor, the ablations, can start their grasp stage from it.
        shutil.copyfile(out_dir / "last.pt", out_dir / "segmentation_last.pt")


def select_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device(name)


def train(recipe: dict[str, Any]) -> Path:
    """Run both stages; returns the path of the final small checkpoint (model.pt)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = select_device(str(recipe["run"]["device"]), local_rank)
    if world > 1:
        # Ranks wait for each other while the fast path's view pool is built (an hour or so).
        dist.init_process_group(
            "nccl" if device.type == "cuda" else "gloo", timeout=datetime.timedelta(hours=12)
        )
    seed = int(recipe["run"]["seed"])
    torch.manual_seed(seed + rank)
    np.random.seed(seed + rank)
    random.seed(seed + rank)
    out_dir = Path(recipe["run"]["out_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)

    initial = initial_weights(recipe)
    model: Any = build_model(recipe["model"]["name"], recipe["model"].get("config", {})).to(device)
    if initial is not None:
        model.load_state_dict(initial["state_dict"])
        if rank == 0:
            print(f"initialised from {recipe['train']['init_from']} (step {initial.get('step')})")
    text_settings = recipe["text"]
    text = TextEncoder(
        text_settings.get("path") or None,
        max_tokens=int(text_settings["max_tokens"]),
        device=device,
        embedding_cache=text_settings.get("embedding_cache") or None,
    )
    extractor = str(recipe["train"]["extractor_from"])
    if extractor:
        copied = load_extractor(model, extractor)
        if rank == 0:
            print(f"segmentation extractor from {extractor} ({copied} tensors)")
    state: dict[str, Any] = {}
    last = out_dir / "last.pt"
    if recipe["train"].get("resume", True) and last.is_file():
        state = torch.load(last, map_location=device, weights_only=False)
        model.load_state_dict(state["state_dict"])
        set_rng_state(state["rng"])
        if rank == 0:
            print(f"resuming {last}: stage {state['stage']}, step {state['step']}")
    resolved = resolved_numerics(recipe, device)  # once: an explicit emulated bf16 warns once
    timings: dict[str, float] = {}
    stages = ["grasp"]
    core_config = getattr(model, "config", None)
    pretrain = (
        hasattr(model, "set_stage")
        and bool(getattr(core_config, "use_segmentation", False))
        and not extractor
    )
    if pretrain:
        stages.insert(0, "segmentation")
    if state.get("stage") == "grasp":
        stages = ["grasp"]
    for stage in stages:
        started = time.perf_counter()
        run_stage(stage, model, recipe, text, device, rank, world, out_dir, state, resolved)
        timings[f"{stage}_seconds"] = time.perf_counter() - started
    final = out_dir / "model.pt"
    if rank == 0:
        unwrap(model).eval()
        extra = {
            "timings": timings,
            # What "auto" chose on this machine (maskgrasp.fastpath.resolve_precision).
            "numerics": resolved,
            # This run's recipe pretrains segmentation (a resumed grasp stage included).
            "segmentation_steps": int(recipe["segmentation"]["steps"]) if pretrain else 0,
            "world_size": world,
        }
        torch.save(
            model_checkpoint(
                unwrap(model), recipe, text, "grasp", int(recipe["train"]["steps"]), extra
            ),
            final,
        )
        if text.cache_size():
            text.save_cache(out_dir / "text_cache.pt")
        print(json.dumps({"checkpoint": str(final), **timings}))
    if world > 1:
        dist.destroy_process_group()
    return final


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.train", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--config", required=True, help="TOML recipe (configs/*.toml)")
    parser.add_argument("overrides", nargs="*", help="section.key=value, e.g. train.steps=100")
    args = parser.parse_args(argv)
    train(load_recipe(args.config, args.overrides))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
