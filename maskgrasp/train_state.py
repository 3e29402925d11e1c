"""What a training run keeps between its steps: checkpoints, RNG state, the weight average.

`last.pt` (save_last) resumes a run: model, optimiser, step, stage, RNG, recipe and, with
`train.ema_decay` > 0, the exponential moving average of the grasp stage's weights, which
becomes the run's final weights (model.pt). Used by maskgrasp.train.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from maskgrasp.model.registry import config_dict
from maskgrasp.text import TextEncoder


def rng_state() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


class WeightAverage:
    """An exponential moving average of a model's trainable parameters and float buffers.

    Its decay ramps up as (1 + n) / (10 + n) after n updates until it reaches `decay`, so that
    the starting weights fade out of short runs too; at `decay` it spans roughly the last
    1 / (1 − decay) steps. torch.optim.swa_utils.AveragedModel took ~200 ms an update of this
    3M-parameter model here, more than a fast-path step (why was not traced); this one adds
    nothing measurable (4,800-step runs: 0.13 s a step with it, 0.15 s without).
    """

    def __init__(self, model: nn.Module, decay: float):
        if not 0 < decay < 1:
            raise ValueError(f"train.ema_decay must lie in [0, 1), got {decay}")
        self.decay = decay
        self.updates = 0
        # Frozen parameters never move, so only what trains (and the buffers) is averaged.
        moving = {n for n, p in model.named_parameters() if p.requires_grad}
        moving |= {n for n, _ in model.named_buffers()}
        self.weights = {
            k: v.detach().clone()
            for k, v in model.state_dict().items()
            if v.is_floating_point() and k in moving
        }

    def update(self, model: nn.Module) -> None:
        self.updates += 1
        decay = min(self.decay, (1 + self.updates) / (10 + self.updates))
        state = model.state_dict()
        names = list(self.weights)
        torch._foreach_lerp_(
            [self.weights[k] for k in names], [state[k].detach() for k in names], 1 - decay
        )

    def copy_to(self, model: nn.Module) -> None:
        """Give `model` the averaged weights (the rest of its state stays its own)."""
        model.load_state_dict({**model.state_dict(), **self.weights})

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "updates": self.updates, "weights": self.weights}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        self.updates = int(saved["updates"])
        for key, value in saved["weights"].items():
            self.weights[key].copy_(value)


def weight_average(model: nn.Module, decay: float) -> WeightAverage | None:
    """The recipe's weight average (train.ema_decay), or None when it is 0."""
    return WeightAverage(model, decay) if decay else None


def model_checkpoint(
    model: nn.Module,
    recipe: dict[str, Any],
    text: TextEncoder,
    stage: str,
    step: int,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """What evaluation and export need: small, no optimiser, no text encoder weights."""
    return {
        "model_name": recipe["model"]["name"],
        "config": config_dict(model),
        "state_dict": model.state_dict(),
        "stage": stage,
        "step": step,
        "text_encoder": text.describe(),
        "recipe": recipe,
        "data": {k: recipe["data"][k] for k in ("seed", "split", "num_scenes")},
        "seed": recipe["run"]["seed"],
        **extra,
    }


def save_last(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    recipe: dict[str, Any],
    text: TextEncoder,
    stage: str,
    step: int,
    out_dir: Path,
    average: WeightAverage | None = None,
) -> None:
    checkpoint = model_checkpoint(model, recipe, text, stage, step, {})
    checkpoint.update({"optimizer": optimizer.state_dict(), "rng": rng_state()})
    if average is not None:
        checkpoint["weight_average"] = average.state_dict()
    temporary = out_dir / "last.pt.tmp"
    torch.save(checkpoint, temporary)
    os.replace(temporary, out_dir / "last.pt")
