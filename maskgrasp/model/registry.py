"""Model registry: build any model (MaskGrasp, ablations, baselines) by name.

Checkpoints carry `{"model_name", "config", "state_dict", "step", "text_encoder", ...}`;
`load_checkpoint` rebuilds the model from one. Baselines register themselves:

    from maskgrasp.model.registry import register_model
    register_model("ggcnn_text", lambda config: GGCNNText(GGCNNTextConfig.from_dict(config)))

    python -m maskgrasp.model.registry   # lists the registered names
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from maskgrasp.geometry import RESIZE_MODES, SQUARE
from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.maskgrasp import MaskGrasp
from maskgrasp.preprocess import NO_ANTIALIAS

ModelBuilder = Callable[[dict[str, Any]], nn.Module]
_BUILDERS: dict[str, ModelBuilder] = {}
# Modules imported on a miss, so that baselines register without the caller importing them.
_PLUGIN_MODULES = ("maskgrasp.baselines",)


def register_model(name: str, builder: ModelBuilder) -> None:
    _BUILDERS[name] = builder


def registered_models() -> list[str]:
    _load_plugins()
    return sorted(_BUILDERS)


def _load_plugins() -> None:
    for module in _PLUGIN_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as error:
            if error.name is None or not module.startswith(error.name):
                raise


def build_model(name: str, config: dict[str, Any] | None = None) -> nn.Module:
    if name not in _BUILDERS:
        _load_plugins()
    if name not in _BUILDERS:
        raise KeyError(f"unknown model {name!r}; registered: {sorted(_BUILDERS)}")
    return _BUILDERS[name](dict(config or {}))


def _build_maskgrasp(config: dict[str, Any]) -> nn.Module:
    return MaskGrasp(MaskGraspConfig.from_dict(config))


def _build_maskgrasp_no_segmentation(config: dict[str, Any]) -> nn.Module:
    return MaskGrasp(MaskGraspConfig.from_dict({**config, "use_segmentation": False}))


register_model("maskgrasp", _build_maskgrasp)
register_model("maskgrasp_no_seg", _build_maskgrasp_no_segmentation)
# The correspondence ablation differs only in its loss weight; the name labels its checkpoints.
register_model("maskgrasp_no_cor", _build_maskgrasp)


def config_dict(model: nn.Module) -> dict[str, Any]:
    config = getattr(model, "config", None)
    if config is None:
        return {}
    to_dict = getattr(config, "to_dict", None)
    if callable(to_dict):
        result: dict[str, Any] = to_dict()
        return result
    import dataclasses

    return dataclasses.asdict(config)


def load_checkpoint(
    path: str | Path, map_location: str = "cpu", pretrained_backbone: bool = False
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a model from a checkpoint -> (model in eval mode, checkpoint dict).

    The backbone's ImageNet weights are not reloaded (the checkpoint has its own).
    """
    checkpoint = torch.load(path, map_location=map_location, weights_only=False)
    config = dict(checkpoint["config"])
    if "pretrained_backbone" in config:
        config["pretrained_backbone"] = pretrained_backbone
    model = build_model(checkpoint["model_name"], config)
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    return model, checkpoint


def input_fit(model: nn.Module, recipe: dict[str, Any] | None = None) -> str:
    """How pictures become this model's input when it is evaluated and served (maskgrasp.geometry
    RESIZE_MODES; the card's preprocess.resize).

    Training always fits its pictures into the S×S square. Generated scenes are square, where
    the frame fit (the shorter side at S) gives the same input, so a model trained on them is
    served by its own fit: FRAME on a model class whose parts take any input height and width
    (`input_resize = FRAME`: MaskGrasp), else SQUARE. A model trained on an imported folder
    (`data.path`, whose pictures may be 4:3) is served as it was trained: SQUARE."""
    own = str(getattr(model, "input_resize", SQUARE))
    if own not in RESIZE_MODES:
        raise ValueError(f"{type(model).__name__}.input_resize {own!r} not in {RESIZE_MODES}")
    if ((recipe or {}).get("data") or {}).get("path"):
        return SQUARE
    return own


def input_antialias(recipe: dict[str, Any] | None = None) -> float:
    """The prefilter a checkpoint is evaluated and exported with unless told otherwise
    (maskgrasp.preprocess.prefilter; the card's preprocess.antialias): what its training views
    had, `data.antialias`; none for recipes from before the prefilter existed."""
    return float(((recipe or {}).get("data") or {}).get("antialias", NO_ANTIALIAS))


def count_parameters(model: nn.Module) -> dict[str, dict[str, int]]:
    """{component: {trainable, frozen, total}} per top-level child, plus "total"."""
    counts: dict[str, dict[str, int]] = {}
    for name, child in model.named_children():
        trainable = sum(p.numel() for p in child.parameters() if p.requires_grad)
        total = sum(p.numel() for p in child.parameters())
        counts[name] = {"trainable": trainable, "frozen": total - trainable, "total": total}
    own = [p for p in model.parameters(recurse=False)]
    if own:
        trainable = sum(p.numel() for p in own if p.requires_grad)
        total = sum(p.numel() for p in own)
        counts["(own)"] = {"trainable": trainable, "frozen": total - trainable, "total": total}
    counts["total"] = {
        key: sum(c[key] for c in counts.values()) for key in ("trainable", "frozen", "total")
    }
    return counts


if __name__ == "__main__":
    print("\n".join(registered_models()))
