"""Where a training run's first weights come from, other than a fresh initialisation.

- `train.init_from`: a whole model (a checkpoint, or an exported model folder), for fine-tuning;
  its model name and config replace the recipe's [model] (docs/own-data.md);
- `train.extractor_from`: only the segmentation extractor (backbone + segmentation head) of
  another run, e.g. its segmentation_last.pt, so that ablations and same-budget comparisons
  share one extractor while their grasp-stage parts differ (the segmentation stage is skipped).

Used by maskgrasp.train; nothing to run here.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


def initial_weights(recipe: dict[str, Any]) -> dict[str, Any] | None:
    """train.init_from's checkpoint, or None; its model name and config replace [model]'s."""
    source = str(recipe["train"].get("init_from") or "")
    if not source:
        return None
    from export.readback import load_weights

    checkpoint = load_weights(source)
    # [model.config] may still change training switches (freeze_backbone, ...) on top.
    config = {**checkpoint["config"], **recipe["model"].get("config", {})}
    recipe["model"] = {"name": checkpoint["model_name"], "config": config}
    config["pretrained_backbone"] = False  # the checkpoint holds the backbone's weights
    return checkpoint


EXTRACTOR_PARTS = ("backbone.", "segmentation_head.")


def load_extractor(model: nn.Module, source: str) -> int:
    """Copy `source`'s backbone and segmentation head into `model`; returns the tensors copied."""
    state = torch.load(source, map_location="cpu", weights_only=False)["state_dict"]
    extractor = {k: v for k, v in state.items() if k.startswith(EXTRACTOR_PARTS)}
    if not extractor:
        raise ValueError(f"{source} holds no backbone or segmentation head")
    missing = [k for k in model.state_dict() if k.startswith(EXTRACTOR_PARTS) and k not in state]
    if missing:
        raise ValueError(f"{source} lacks {len(missing)} extractor tensors, e.g. {missing[0]}")
    model.load_state_dict(extractor, strict=False)
    return len(extractor)
