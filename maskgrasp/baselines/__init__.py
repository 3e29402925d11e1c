"""The baselines of the comparison, in the same model contract as MaskGrasp (docs/interfaces.md).

* ``grconvnet_text``: GR-ConvNet + FiLM-fused prompt (maskgrasp/baselines/grconvnet.py);
* ``ggcnn_text``: GG-CNN + FiLM-fused prompt (maskgrasp/baselines/ggcnn.py);
* ``clip_fusion``: CLIP-Fusion-style cross-attention fusion (maskgrasp/baselines/clip_fusion.py).

All three predict GR-ConvNet's dense maps and decode their peaks in-graph; their losses are in
maskgrasp/baselines/losses.py (``model.compute_losses(outputs, batch)``). Importing this
package registers them with maskgrasp.model.registry; ``build_baseline(name, config_dict)``
builds one without the registry. Run ``python -m maskgrasp.baselines`` for their sizes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from torch import nn

from maskgrasp.baselines.clip_fusion import CLIPFusion, CLIPFusionConfig
from maskgrasp.baselines.ggcnn import GGCNNText, GGCNNTextConfig
from maskgrasp.baselines.grconvnet import GRConvNetText, GRConvNetTextConfig

BASELINES: dict[str, tuple[type[nn.Module], type]] = {
    "grconvnet_text": (GRConvNetText, GRConvNetTextConfig),
    "ggcnn_text": (GGCNNText, GGCNNTextConfig),
    "clip_fusion": (CLIPFusion, CLIPFusionConfig),
}


def config_from_dict(config_class: type, values: dict[str, Any] | None) -> Any:
    """A baseline config from a (checkpoint or TOML) dict; unknown keys are an error."""
    values = dict(values or {})
    fields = {field.name: field for field in dataclasses.fields(config_class)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"{config_class.__name__} has no fields {unknown}")
    for name, value in values.items():
        # TOML and JSON give lists where the dataclass holds tuples.
        if isinstance(value, list):
            values[name] = tuple(value)
    return config_class(**values)


def build_baseline(name: str, config_dict: dict[str, Any] | None = None) -> nn.Module:
    if name not in BASELINES:
        raise KeyError(f"unknown baseline {name!r}; known: {sorted(BASELINES)}")
    model_class, config_class = BASELINES[name]
    return model_class(config_from_dict(config_class, config_dict))


def _register_all() -> None:
    from maskgrasp.model.registry import register_model

    def builder_for(name: str) -> Callable[[dict[str, Any]], nn.Module]:
        return lambda config: build_baseline(name, config)

    for name in BASELINES:
        register_model(name, builder_for(name))


_register_all()

__all__ = [
    "BASELINES",
    "CLIPFusion",
    "CLIPFusionConfig",
    "GGCNNText",
    "GGCNNTextConfig",
    "GRConvNetText",
    "GRConvNetTextConfig",
    "build_baseline",
    "config_from_dict",
]
