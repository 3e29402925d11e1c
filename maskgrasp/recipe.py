"""Training recipes: DEFAULT_RECIPE, TOML files on top of it, `section.key=value` overrides.

Every key a recipe may set is declared in DEFAULT_RECIPE with its default and, where it is not
obvious, what it means; an unknown section or key is an error (a misspelt setting must not be
silently ignored). configs/*.toml are the project's recipes; maskgrasp.train runs them.

    python -m maskgrasp.recipe configs/maskgrasp_long.toml   # prints the full recipe
"""

from __future__ import annotations

import copy
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from maskgrasp.losses import LOSS_DEFAULTS
from maskgrasp.losses_names import check_name_contrast_settings
from maskgrasp.matching import check_match_rule

DEFAULT_RECIPE: dict[str, Any] = {
    "run": {"name": "maskgrasp", "out_dir": "runs/maskgrasp", "seed": 0, "device": "auto"},
    "data": {
        "seed": 0,
        "split": "seen",
        "num_scenes": 100_000,
        "augment": True,
        "workers": 1,
        # Render each scene once and keep its item (tiny unaugmented recipes: configs/smoke.toml).
        "cache_items": False,
        # An imported Grasp-Anything-layout folder (docs/own-data.md) instead of generated scenes.
        "path": "",
        # Scene generator version ("" = maskgrasp.data.scene.GENERATOR_VERSION); pin it in recipes.
        "generator": "",
        # The grasp stage's fast path (maskgrasp/fastpath.py, docs/training.md): "auto" = on for
        # frozen-backbone MaskGrasp recipes on CPU. Its pool: scenes x views, where it is stored,
        # how many processes render it, the cached features' dtype, the camera simulation.
        "fast_path": "auto",
        "pool_scenes": 50_000,
        "views_per_scene": 2,
        "pool_dir": "data/pools",
        "pool_workers": 2,
        "feature_dtype": "float16",
        # What the frozen backbone and segmentation head compute in while the cache fills.
        "feature_precision": "fp32",
        # What the text encoder computes the pool's prompt embeddings in (once per pool). bf16
        # (AMX) is ~3x faster and within 0.02 of fp32 (cosine >= 0.9999), closer than the
        # service's int8 text encoder (0.05, 0.9995: models/default/card.json). "auto" = bf16
        # where the device computes it natively, else fp32 (maskgrasp.fastpath.resolve_precision).
        "text_precision": "fp32",
        "camera": True,
        # Gaussian prefilter before the letterbox warp, sigma = this / scale source pixels
        # (maskgrasp.preprocess.prefilter); the exported card serves with the same value.
        "antialias": 0.0,
        # "pool": where the fast path is off (the baselines, data.fast_path = false), the grasp
        # stage still trains on the pool's views and prompts, rendered on the fly from the same
        # view recipe (maskgrasp/data/pool_images.py; no feature cache needed). "" = the stream.
        "views": "",
        # How many of the Seen categories v2 adds are only ever called by novel words
        # (maskgrasp.data.novel_names; pool-view training: the fast path and data.views =
        # "pool"). 0 = every name taught. An experiment that did not help (docs/training.md).
        "novel_names": 0,
        # Share of the prompts whose target alone has its colour that call it by the colour and a
        # novel word instead of its name (maskgrasp.data.novel_names.UnknownNouns; pool-view
        # training). 0 = off.
        "unknown_nouns": 0.0,
        # Share of the pool's Seen scenes given one unfamiliar object (random shape, called by a
        # novel word; others get an absent prompt for one): maskgrasp.data.unfamiliar. 0 = off.
        "unfamiliar_objects": 0.0,
    },
    "model": {"name": "maskgrasp", "config": {}},
    "text": {"path": "", "max_tokens": 32, "embedding_cache": ""},
    "segmentation": {"steps": 300, "batch_size": 16, "lr": 1e-3, "weight_decay": 1e-4},
    "train": {
        "steps": 2000,
        "batch_size": 16,
        "lr": 1e-3,
        "weight_decay": 1e-4,
        "warmup_steps": 100,
        "grad_clip": 5.0,
        "log_every": 10,
        "checkpoint_every": 250,
        "resume": True,
        # Start from these weights (a checkpoint, or an exported model folder: its checkpoint.pt,
        # else read back from its ONNX graphs); the model is the checkpoint's, the optimiser new.
        "init_from": "",
        # Start the grasp stage from this checkpoint's segmentation extractor (its backbone and
        # segmentation head; e.g. another run's segmentation_last.pt) and skip the segmentation
        # stage: the ablations and same-budget comparisons share one extractor this way, even
        # when their grasp-stage parts differ. The rest starts from this recipe's initialisation.
        "extractor_from": "",
        # bf16 = the proposal head's convolutional trunk under autocast (the rest and the losses
        # stay fp32: maskgrasp.fastpath.numerics); "auto" = bf16 where the device computes it
        # natively (AMX, AVX512-BF16, CUDA), else fp32: emulated bf16 is slower than fp32 there.
        # Then the memory format.
        "precision": "fp32",
        "channels_last": False,
        # BatchNorm keeps its statistics (eval mode) while the rest trains: read-back weights
        # have them folded away (export/readback.py), and small fine-tuning batches are noisy.
        "freeze_batchnorm": False,
        # The grasp stage's final weights are an exponential moving average of its steps' with
        # this decay (maskgrasp.train_state.weight_average); 0 = the last step's weights.
        "ema_decay": 0.0,
    },
    "loss": dict(LOSS_DEFAULTS),
}


# ------------------------------------------------------------------ recipe
def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def load_recipe(path: str | Path | None, overrides: list[str] | None = None) -> dict[str, Any]:
    """DEFAULT_RECIPE, updated by the TOML file, updated by `section.key=value` overrides.

    Unknown sections or keys raise ValueError (check_recipe_keys)."""
    recipe = copy.deepcopy(DEFAULT_RECIPE)
    if path:
        with open(path, "rb") as handle:
            for section, values in tomllib.load(handle).items():
                recipe.setdefault(section, {}).update(values)
    for override in overrides or []:
        key, _, text = override.partition("=")
        *sections, leaf = key.strip().split(".")
        node = recipe
        for section in sections:
            node = node.setdefault(section, {})
        node[leaf] = _parse_value(text.strip())
    check_recipe_keys(recipe, DEFAULT_RECIPE)
    check_name_contrast_settings(recipe["loss"])
    check_match_rule(recipe["loss"]["match"])
    if float(recipe["loss"]["quality_weight"]) > 0 and not recipe["model"]["config"].get(
        "grasp_quality"
    ):
        raise ValueError("loss.quality_weight > 0 needs model.config.grasp_quality = true")
    return recipe


def check_recipe_keys(recipe: dict[str, Any], defaults: dict[str, Any], where: str = "") -> None:
    """Every section and key must be one DEFAULT_RECIPE has: a misspelt key is an error, not a
    silently ignored setting. A section whose default is an empty table (model.config) is free
    here and checked by its owner (the model's config dataclass)."""
    for key, value in recipe.items():
        name = f"{where}{key}"
        if key not in defaults:
            known = ", ".join(sorted(defaults))
            raise ValueError(f"unknown recipe key {name!r} (known here: {known})")
        default = defaults[key]
        if isinstance(default, dict) and default:
            if not isinstance(value, dict):
                raise ValueError(f"recipe key {name!r} must be a table")
            check_recipe_keys(value, default, f"{name}.")


if __name__ == "__main__":
    print(
        json.dumps(load_recipe(sys.argv[1] if len(sys.argv) > 1 else None, sys.argv[2:]), indent=1)
    )
