"""The training fast path's data: a pool of pre-rendered scene views and their frozen features.

In the grasp stage the MobileNetV2 backbone and the segmentation head do not learn, yet the
on-the-fly path recomputes them, and renders every scene, at every step. The pool does both
once: scenes are rendered by several processes into K augmented views each
(maskgrasp.data.views), the frozen part's outputs (the four backbone taps and F^seg,
`MaskGrasp.frozen_features`) are computed once per view, and training reads them from
memory-mapped files. What a view costs on disk at input 224 (docs/training.md):

    labels   ids.npy      uint8   [V,224,224]     instance id map (correspondence loss)  49 KB
             grasps.npy   float32 [V,Gmax,7]      tagged grasps                          ~7 KB
    features frozen.npy   float16 [V,185024]      taps 4/8/16/32 + F^seg, channels-last 361 KB

Labels live in `ROOT/<view key>/` (ViewRecipe.key: generator version, seeds, sizes, augmentation)
and features in `ROOT/<view key>/features/<feature key>/` (the view key plus a digest of the
frozen weights and the storage dtype), so a change to any of them builds a new cache instead of
reading a stale one. Building is resumable by chunks of scenes; `python -m maskgrasp.data.pool
--help` builds one from a checkpoint, the trainer builds its own (maskgrasp.train); the trainer's
batches come from it by maskgrasp.data.pool_batches.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from maskgrasp.data.views import (
    ScenePrompt,
    ViewRecipe,
    prompt_text,
    render_views,
)

CHUNK_SCENES = 512
MAX_GRASPS = 192
DTYPES = {"float16": np.float16, "float32": np.float32}
PRECISIONS = ("fp32", "bf16")  # what the frozen modules compute in while the cache fills


def frozen_digest(model: Any) -> str:
    """A digest of the frozen modules' weights and buffers (backbone, segmentation head)."""
    digest = hashlib.sha256()
    modules = [("backbone", model.backbone)]
    if model.segmentation_head is not None:
        modules.append(("segmentation_head", model.segmentation_head))
    for prefix, module in modules:
        for name, tensor in sorted(module.state_dict().items()):
            digest.update(f"{prefix}.{name}".encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def feature_key(model: Any, dtype: str, precision: str = "fp32") -> str:
    """What invalidates a feature cache beyond its views: the frozen weights, the precision they
    ran in, the stored dtype and the storage layout (channels-last rows)."""
    if precision not in PRECISIONS:
        raise ValueError(f"feature precision must be one of {PRECISIONS}, got {precision!r}")
    return f"{frozen_digest(model)}-{precision}-{dtype}-nhwc"


def feature_shapes(model: Any) -> list[tuple[int, ...]]:
    """Per-view shapes of the cached tensors: four taps, then F^seg when the model has it."""
    with torch.inference_mode():
        probe = torch.zeros(1, 3, model.config.input_size, model.config.input_size)
        frozen = model.frozen_features(probe)
    tensors = [*frozen.taps] + ([frozen.segmentation] if frozen.segmentation is not None else [])
    return [tuple(t.shape[1:]) for t in tensors]


def frozen_rows(model: Any, images: np.ndarray, precision: str) -> np.ndarray:
    """Normalised views [n,3,S,S] -> their frozen features as cache rows [n,F] float32: the four
    taps and F^seg, each stored channels-last (NHWC), the memory format training reads them in."""
    batch = torch.from_numpy(images).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
        frozen = model.frozen_features(batch)
    parts = [*frozen.taps] + ([frozen.segmentation] if frozen.segmentation is not None else [])
    flat = [p.float().permute(0, 2, 3, 1).reshape(len(images), -1) for p in parts]
    return torch.cat(flat, dim=1).numpy()  # [n,F]


def _as_is(item: Any) -> Any:
    return item


class _SceneRenderer(IterableDataset):
    """Scenes [start, stop) of a recipe rendered into views, and (with a model) the views'
    frozen features computed in the same worker process: only the small cache rows, not the
    images, then travel back to the writer."""

    def __init__(
        self,
        recipe: ViewRecipe,
        start: int,
        stop: int,
        model: Any | None,
        precision: str,
        dtype: Any,
    ):
        self.recipe, self.start, self.stop = recipe, start, stop
        self.model, self.precision, self.dtype = model, precision, dtype

    def __iter__(self) -> Iterator[tuple[int, list[Any], list[ScenePrompt], np.ndarray | None]]:
        worker = get_worker_info()
        offset, step = (worker.id, worker.num_workers) if worker is not None else (0, 1)
        for index in range(self.start + offset, self.stop, step):
            views, prompts = render_views(self.recipe, index)
            rows = None
            if self.model is not None:
                images = np.stack([view.image for view in views])
                rows = frozen_rows(self.model, images, self.precision).astype(self.dtype)
            for view in views:
                view.image = np.zeros((0,), np.float32)  # not needed past this point
            yield index, views, prompts, rows


class ViewRead(NamedTuple):
    """What PoolDataset reads of one view."""

    instance_ids: np.ndarray  # [S,S] uint8
    grasps: np.ndarray  # [G,7] tagged grasps
    flipped: bool
    features: np.ndarray  # [F] cached frozen features, or RenderedViews' image [3,S,S]


class ViewSource(Protocol):
    """Where PoolDataset's samples come from: a built ViewPool, or RenderedViews (rendered)."""

    recipe: ViewRecipe

    def feature_meta(self) -> dict[str, Any]: ...
    def prompts_carry_colours(self) -> bool: ...
    def scene_prompts(self, scene: int) -> list[ScenePrompt]: ...
    def read_view(self, view: int, meta: dict[str, Any]) -> ViewRead: ...


class ViewPool:
    """One pool folder: labels of every view, and the frozen features of one model."""

    def __init__(self, root: str | Path, recipe: ViewRecipe, feature_key: str | None = None):
        self.recipe = recipe
        self.dir = Path(root) / recipe.key()
        self.feature_key = feature_key
        self._arrays: dict[str, np.ndarray] = {}
        self._prompts: list[list[ScenePrompt]] | None = None
        self._prompts_carry_colours = True
        self.setup: dict[str, float] = {}  # what preparing it cost in this process (fastpath)

    # ----------------------------------------------------------------- files
    @property
    def feature_dir(self) -> Path:
        assert self.feature_key is not None, "this pool has no feature cache"
        return self.dir / "features" / self.feature_key

    def _done(self, folder: Path, chunk: int) -> Path:
        return folder / "done" / f"{chunk:05d}"

    def chunks(self) -> range:
        return range((self.recipe.num_scenes + CHUNK_SCENES - 1) // CHUNK_SCENES)

    def complete(self) -> bool:
        folders = [self.dir] + ([self.feature_dir] if self.feature_key else [])
        return all(self._done(f, c).is_file() for f in folders for c in self.chunks())

    def _open(self, path: Path, dtype: Any, shape: tuple[int, ...], write: bool) -> np.ndarray:
        key = str(path)
        if key not in self._arrays:
            if write and not path.is_file():
                path.parent.mkdir(parents=True, exist_ok=True)
                np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape).flush()
            self._arrays[key] = np.load(path, mmap_mode="r+" if write else "r")
        return self._arrays[key]

    def labels(self, write: bool = False) -> dict[str, np.ndarray]:
        views, size = self.recipe.num_views, self.recipe.input_size
        return {
            "ids": self._open(self.dir / "ids.npy", np.uint8, (views, size, size), write),
            "grasps": self._open(
                self.dir / "grasps.npy", np.float32, (views, MAX_GRASPS, 7), write
            ),
            "counts": self._open(self.dir / "counts.npy", np.int16, (views,), write),
            "flipped": self._open(self.dir / "flipped.npy", np.bool_, (views,), write),
        }

    def features(self, write: bool = False, meta: dict[str, Any] | None = None) -> np.ndarray:
        meta = meta or self.feature_meta()
        width = sum(int(np.prod(s)) for s in meta["shapes"])
        dtype = DTYPES[meta["dtype"]]
        return self._open(
            self.feature_dir / "frozen.npy", dtype, (self.recipe.num_views, width), write
        )

    def feature_meta(self) -> dict[str, Any]:
        return json.loads((self.feature_dir / "meta.json").read_text())

    def prompts(self) -> list[list[ScenePrompt]]:
        """Every scene's prompts, in scene order."""
        if self._prompts is None:
            scenes: list[list[ScenePrompt]] = []
            for chunk in self.chunks():
                stored = json.loads((self.dir / "prompts" / f"{chunk:05d}.json").read_text())
                scenes += [[ScenePrompt(**p) for p in scene] for scene in stored]
                if any("unique_colour" not in p for scene in stored for p in scene):
                    self._prompts_carry_colours = False
            self._prompts = scenes
        return self._prompts

    def prompts_carry_colours(self) -> bool:
        """Whether the stored prompts have `unique_colour` (pools built before it lack it)."""
        self.prompts()
        return self._prompts_carry_colours

    def scene_prompts(self, scene: int) -> list[ScenePrompt]:
        """One scene's prompts (PoolDataset's reader; RenderedViews renders them instead)."""
        return self.prompts()[scene]

    def read_view(self, view: int, meta: dict[str, Any]) -> ViewRead:
        """One view's labels and row of cached features (PoolDataset's reader)."""
        labels = self.labels()
        return ViewRead(
            instance_ids=np.array(labels["ids"][view]),
            grasps=np.asarray(labels["grasps"][view, : int(labels["counts"][view])]),
            flipped=bool(labels["flipped"][view]),
            features=np.array(self.features(meta=meta)[view]),
        )

    def texts(self) -> list[str]:
        """Every prompt as training may show it (mirrored in flipped views), deduplicated."""
        flipped = self.labels()["flipped"]
        k = self.recipe.views_per_scene
        seen: dict[str, None] = {}
        for scene, prompts in enumerate(self.prompts()):
            for view in range(k):
                for prompt in prompts:
                    seen.setdefault(prompt_text(prompt, bool(flipped[scene * k + view])))
        return list(seen)

    # ----------------------------------------------------------------- building
    def build(
        self,
        model: Any | None,
        workers: int = 2,
        dtype: str = "float16",
        log: Any = print,
        precision: str = "fp32",
    ) -> dict[str, float]:
        """Render every missing chunk (and fill its features when `model` is given); resumable.

        Returns the seconds spent and views written, for the set-up cost per view.
        """
        started = time.perf_counter()
        written = 0
        if model is not None:
            self.feature_dir.mkdir(parents=True, exist_ok=True)
            meta_path = self.feature_dir / "meta.json"
            if not meta_path.is_file():
                meta = {
                    "dtype": dtype,
                    "precision": precision,
                    "shapes": feature_shapes(model),
                    "view_key": self.recipe.key(),
                }
                meta_path.write_text(json.dumps(meta))
        (self.dir / "recipe.json").parent.mkdir(parents=True, exist_ok=True)
        (self.dir / "recipe.json").write_text(json.dumps(self.recipe.to_dict(), indent=1))
        for chunk in self.chunks():
            need_labels = not self._done(self.dir, chunk).is_file()
            need_features = model is not None and not self._done(self.feature_dir, chunk).is_file()
            if need_labels or need_features:
                written += self._build_chunk(chunk, model if need_features else None, workers)
                log(
                    f"pool {self.dir.name}: chunk {chunk + 1} of {len(self.chunks())} built, "
                    f"{written} views in {time.perf_counter() - started:.0f} s"
                )
        return {"seconds": time.perf_counter() - started, "views": float(written)}

    def _build_chunk(self, chunk: int, model: Any | None, workers: int) -> int:
        k = self.recipe.views_per_scene
        start = chunk * CHUNK_SCENES
        stop = min(self.recipe.num_scenes, start + CHUNK_SCENES)
        labels = self.labels(write=True)
        features = self.features(write=True) if model is not None else None
        meta = self.feature_meta() if model is not None else None
        prompts: dict[int, list[dict[str, Any]]] = {}
        precision = meta["precision"] if meta is not None else "fp32"
        loader = DataLoader(
            _SceneRenderer(
                self.recipe,
                start,
                stop,
                model,
                precision,
                features.dtype if features is not None else np.float16,
            ),
            batch_size=None,
            num_workers=workers,
            prefetch_factor=4 if workers > 0 else None,
            collate_fn=_as_is,  # keep numpy rows numpy (the default would make tensors)
        )
        for index, views, scene_prompts, rows in loader:
            prompts[index] = [vars(p) for p in scene_prompts]
            first = index * k
            for view_index, view in enumerate(views):
                count = min(len(view.grasps), MAX_GRASPS)
                labels["ids"][first + view_index] = view.instance_ids
                labels["grasps"][first + view_index, :count] = view.grasps[:count]
                labels["counts"][first + view_index] = count
                labels["flipped"][first + view_index] = view.flipped
            if features is not None and rows is not None:
                features[first : first + k] = rows
        for array in labels.values():
            array.flush()  # type: ignore[attr-defined]
        prompt_dir = self.dir / "prompts"
        prompt_dir.mkdir(exist_ok=True)
        (prompt_dir / f"{chunk:05d}.json").write_text(
            json.dumps([prompts[i] for i in range(start, stop)])
        )
        done = [self.dir] + ([self.feature_dir] if model is not None else [])
        if features is not None:
            features.flush()  # type: ignore[attr-defined]
        for folder in done:
            self._done(folder, chunk).parent.mkdir(parents=True, exist_ok=True)
            self._done(folder, chunk).touch()
        return (stop - start) * k


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.data.pool", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--root", default="data/pools")
    parser.add_argument("--checkpoint", help="fill the frozen features of this model.pt")
    parser.add_argument("--scenes", type=int, default=1000)
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", default="seen")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args(argv)
    recipe = ViewRecipe(
        seed=args.seed, split=args.split, num_scenes=args.scenes, views_per_scene=args.views
    )
    model = None
    if args.checkpoint:
        from maskgrasp.model.registry import build_model

        checkpoint = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
        model = build_model(checkpoint["model_name"], checkpoint["config"])
        model.load_state_dict(checkpoint["state_dict"])
        model.eval()
    pool = ViewPool(args.root, recipe, feature_key(model, "float16") if model is not None else None)
    print(json.dumps({"dir": str(pool.dir), **pool.build(model, workers=args.workers)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
