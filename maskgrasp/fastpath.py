"""The grasp stage's fast path: frozen features from the view pool, a bf16 trunk, channels-last.

`maskgrasp.train` uses it by default (`data.fast_path = "auto"`) for MaskGrasp recipes whose
backbone is frozen, on CPU: the pool of pre-rendered views and their cached frozen features
(maskgrasp.data.pool) is built before the grasp stage, by several processes, once per
(view recipe, frozen weights, dtype), and the step runs only the learnable part
(`MaskGrasp.forward_frozen`). It is off for the baselines (they train their whole network),
for imported folders (`data.path`), for the segmentation stage (its head learns) and, under
"auto", on CUDA, where the backbone costs little and the view pool's disk traffic would be the
bottleneck; `data.fast_path = true` forces it on there. docs/training.md has the figures.
Where it is off, `data.views = "pool"` still trains on the pool's views and prompts, rendered on
the fly (`rendered_views`, maskgrasp.data.pool_images): the comparison's "same data".

    python -m bench.train_speed --steps 20 --json results/train_speed.json
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from collections.abc import Iterator
from typing import Any

import torch
from torch import nn
from torch.nn.attention import SDPBackend, sdpa_kernel

from maskgrasp.data.augment import CameraSimulation
from maskgrasp.data.items import Augmentation
from maskgrasp.data.novel_names import NovelNames, UnknownNouns
from maskgrasp.data.pool import ViewPool, ViewSource, feature_key
from maskgrasp.data.pool_batches import PoolDataset, collate_pool, split_frozen
from maskgrasp.data.pool_images import RenderedViews, collate_pool_images
from maskgrasp.data.scene import generator_version
from maskgrasp.data.stream import StepSampler, epoch_order, step_loader
from maskgrasp.data.views import ViewRecipe
from maskgrasp.text import TextEncoder


def uses_fast_path(recipe: dict[str, Any], core: Any, device: torch.device) -> bool:
    setting = recipe["data"]["fast_path"]
    config = getattr(core, "config", None)
    eligible = (
        hasattr(core, "forward_frozen")
        and not hasattr(core, "compute_losses")
        and bool(getattr(config, "freeze_backbone", False))
        and not recipe["data"].get("path")
    )
    if setting == "auto":
        return eligible and device.type == "cpu"
    if setting and not eligible:
        raise ValueError("data.fast_path needs a MaskGrasp model with a frozen backbone")
    return bool(setting)


def view_recipe(recipe: dict[str, Any], input_size: int) -> ViewRecipe:
    data = recipe["data"]
    augment = bool(data["augment"])
    return ViewRecipe(
        seed=int(data["seed"]),
        split=str(data["split"]),
        num_scenes=int(data["pool_scenes"]),
        views_per_scene=int(data["views_per_scene"]),
        input_size=input_size,
        generator=generator_version(str(data["generator"]) or None),
        augmentation=Augmentation(enabled=augment),
        camera=CameraSimulation(enabled=augment and bool(data["camera"])),
        antialias=float(data["antialias"]),
        unfamiliar=float(data["unfamiliar_objects"]),
    )


class CachedForward(nn.Module):
    """MaskGrasp.forward_frozen as a module of its own, so DDP synchronises its gradients."""

    def __init__(self, model: nn.Module, shapes: list[tuple[int, ...]], channels_last: bool):
        super().__init__()
        self.model: Any = model
        self.shapes, self.channels_last = shapes, channels_last

    def forward(
        self,
        frozen: torch.Tensor,
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
        other_prompts: int = 0,
    ) -> dict[str, torch.Tensor]:
        features = split_frozen(frozen, self.shapes, self.channels_last)
        result: dict[str, torch.Tensor] = self.model.forward_frozen(
            features, text_tokens, text_mask, other_prompts
        )
        return result


def prepare_pool(
    recipe: dict[str, Any],
    core: Any,
    text: TextEncoder,
    rank: int,
    world: int,
    text_precision: str,
) -> ViewPool:
    """Build (or finish building) this run's pool, then warm the text cache with its prompts,
    embedded in `text_precision` (data.text_precision as resolved_numerics resolves it)."""
    data = recipe["data"]
    dtype, precision = str(data["feature_dtype"]), str(data["feature_precision"])
    key = [feature_key(core, dtype, precision)]
    if world > 1:
        # Rank 0's weights are the run's: DDP broadcasts them to the other ranks next.
        torch.distributed.broadcast_object_list(key, src=0)
    pool = ViewPool(data["pool_dir"], view_recipe(recipe, int(core.config.input_size)), key[0])
    started = time.perf_counter()
    built = {"views": 0.0}
    # Rank 0 builds and embeds, the others wait and read: no two processes write one file.
    if rank == 0 and not pool.complete():
        was_training = core.training
        core.eval()
        built = pool.build(core, int(data["pool_workers"]), dtype, precision=precision)
        core.train(was_training)
    cache = pool.dir / f"text_{text.name}_{text.max_tokens}_{text_precision}.pt"
    missing: list[str] = []
    if rank == 0:
        if cache.is_file():
            text.load_cache(cache)
        texts = pool.texts()
        # By length, so each batch of 256 pads to about its own prompts' length.
        missing = sorted((t for t in texts if not text.has(t)), key=len)
        bf16 = text_precision == "bf16"
        with torch.autocast(text.device.type, torch.bfloat16, enabled=bf16):
            for start in range(0, len(missing), 256):
                text.embed_prompts(missing[start : start + 256])
        if missing:
            temporary = cache.with_suffix(".tmp")
            text.save_cache(temporary, only=texts)
            os.replace(temporary, cache)
    if world > 1:
        torch.distributed.barrier()
        if rank != 0 and cache.is_file():
            text.load_cache(cache)
    pool.setup = {
        "views_built": int(built["views"]),
        "setup_seconds": time.perf_counter() - started,
        "prompts_embedded": len(missing),
    }
    return pool


def rendered_views(recipe: dict[str, Any], input_size: int) -> RenderedViews | None:
    """`data.views = "pool"` off the fast path: the pool's views, rendered on the fly by the
    loader's workers (maskgrasp.data.pool_images), for models that cannot read cached features;
    None (the default "") keeps the on-the-fly stream of `data.num_scenes` scenes."""
    setting = str(recipe["data"]["views"])
    if setting not in ("", "pool"):
        raise ValueError(f'data.views must be "" or "pool", got {setting!r}')
    if setting and recipe["data"].get("path"):
        raise ValueError('data.views = "pool" renders generated scenes; data.path is a folder')
    return RenderedViews(view_recipe(recipe, input_size)) if setting else None


def make_pool_loader(
    pool: ViewSource, recipe: dict[str, Any], batch_size: int, step: int, rank: int, world: int
) -> Iterator[dict[str, Any]]:
    """The pool's samples in StepSampler order; from RenderedViews the same ones, as images."""
    seed, renamed = int(recipe["data"]["seed"]), int(recipe["data"]["novel_names"])
    unknown = float(recipe["data"]["unknown_nouns"])
    dataset = PoolDataset(
        pool,
        seed,
        NovelNames(renamed, seed) if renamed else None,
        UnknownNouns(unknown) if unknown else None,
    )
    sampler = StepSampler(len(dataset), batch_size, seed, rank, world, step, encode_epoch=True)
    collate = collate_pool_images if isinstance(pool, RenderedViews) else collate_pool
    return step_loader(dataset, sampler, batch_size, int(recipe["data"]["workers"]), collate)


def coverage(pool: ViewSource, seed: int, samples: int) -> dict[str, int]:
    """Distinct views and scenes that `samples` draws of make_pool_loader have shown so far."""
    views = pool.recipe.num_views
    if samples >= views:
        return {"views_seen": views, "scenes_seen": pool.recipe.num_scenes}
    shown = epoch_order(views, seed, 0)[:samples]
    scenes = torch.unique(torch.div(shown, pool.recipe.views_per_scene, rounding_mode="floor"))
    return {"views_seen": int(samples), "scenes_seen": int(scenes.numel())}


def native_bf16(device: torch.device) -> bool:
    """Whether `device` computes bf16 in hardware (AMX or AVX512-BF16 on CPU, a bf16-capable
    GPU). Elsewhere oneDNN emulates it: a GR-ConvNet + text step (16 x 224², forward and
    backward) took 124 s in bf16 against 13 s in fp32 on an AVX2-only EPYC of this project."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, probe, lambda: False)()) for probe in probes)


def resolve_precision(setting: str, device: torch.device, key: str) -> str:
    """A recipe's precision setting (`key`, for the error) -> "fp32" or "bf16": "auto" is bf16
    where the device computes it natively, else fp32; "bf16" is kept even where it is emulated
    (a warning says so), for the numerics tests."""
    if setting not in ("fp32", "bf16", "auto"):
        raise ValueError(f"{key} must be fp32, bf16 or auto, got {setting!r}")
    if setting == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if setting == "bf16" and not native_bf16(device):
        warnings.warn(
            f'{key} = "bf16" on a {device.type} without native bf16: emulated, several times '
            'slower than fp32 ("auto" picks fp32 here)',
            stacklevel=2,
        )
    return setting


def resolved_numerics(recipe: dict[str, Any], device: torch.device) -> dict[str, str]:
    """The recipe's precision settings as this device runs them ("auto" resolved), by key:
    what the grasp stage and the pool's text embeddings use, and what checkpoints record."""
    return {
        key: resolve_precision(str(recipe[section][name]), device, key)
        for key, section, name in (
            ("train.precision", "train", "precision"),
            ("data.text_precision", "data", "text_precision"),
        )
    }


def trunk_dtype(precision: str) -> torch.dtype | None:
    """A resolved train.precision -> the proposal trunk's autocast dtype (None = fp32)."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"train.precision must resolve to fp32 or bf16, got {precision!r}")
    return torch.bfloat16 if precision == "bf16" else None


@contextlib.contextmanager
def numerics(core: Any, precision: str, device: torch.device) -> Iterator[None]:
    """The grasp stage's training numerics.

    bf16 runs only the convolutional trunk under autocast (oneDNN uses AMX where present;
    ProposalHead.trunk_dtype, and DenseMapModel.trunk_dtype for the baselines): for MaskGrasp
    with the whole forward in bf16, 200-step runs ended 7-10% above fp32's loss, the dense
    predictions, rectangles and scores needing more than bf16's 8 bits. On CPU the plain
    ("math") attention kernel trains these short sequences (M = 64 proposals, a few text
    tokens) ~13% faster per step than the flash kernel's backward.
    """
    # MaskGrasp's trunk is its proposal head's; a dense baseline's is the model's own.
    owner = getattr(core, "proposal_head", core)
    with contextlib.ExitStack() as stack:
        if hasattr(owner, "trunk_dtype"):
            owner.trunk_dtype = trunk_dtype(precision)
            stack.callback(setattr, owner, "trunk_dtype", None)
        if device.type == "cpu":
            stack.enter_context(sdpa_kernel(SDPBackend.MATH))
        yield
