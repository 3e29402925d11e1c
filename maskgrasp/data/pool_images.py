"""The view pool's samples as images, rendered on the fly: the same data without a feature cache.

Models that train their whole network (the baselines, `compute_losses`; a MaskGrasp recipe with
`data.fast_path = false`) cannot read cached frozen features, yet a comparison must show every
model the same data: the same scenes, views and prompts at every step. `RenderedViews` stands in
for a built `ViewPool` of one view recipe: nothing is stored, and each (scene, view) that is read
is rendered with `render_views` (deterministic in recipe, scene and view, so the pixels and
labels are those the pool stores). `PoolDataset` over it draws exactly what it draws over the
pool (one implementation of the epoch-encoded index and the prompt choice); a view's "features"
are its image, which `collate_pool_images` hands on as the batch's "image", beside the pool's
label keys (gt_instance_ids, gt_grasps, gt_all_grasps, gt_present, ...).

The trainer uses it when `data.views = "pool"` and the fast path is off (maskgrasp.fastpath
`rendered_views`); rendering happens in the `data.workers` DataLoader processes:

    python -m maskgrasp.train --config configs/baseline_grconvnet_text.toml   # data.views = "pool"
    python -m maskgrasp.data.pool_images   # draws a few samples and prints what they show
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NoReturn, cast

import numpy as np

from maskgrasp.data.pool import MAX_GRASPS, PoolDataset, ViewPool, collate_pool
from maskgrasp.data.views import ScenePrompt, View, ViewRecipe, render_views

# What each of the pool's per-view arrays holds, read off a rendered View. Grasps are cut to
# the pool's MAX_GRASPS, as the pool stores them, so both give the same targets.
_FIELDS: dict[str, Callable[[View], Any]] = {
    "ids": lambda view: view.instance_ids,
    "grasps": lambda view: view.grasps[:MAX_GRASPS],
    "counts": lambda view: np.int16(min(len(view.grasps), MAX_GRASPS)),
    "flipped": lambda view: np.bool_(view.flipped),
    "image": lambda view: view.image,  # in the place of the cached features
}


class _ViewField:
    """One of the pool's [V, ...] arrays, read as views are asked for: field[view, rest...]."""

    def __init__(self, views: RenderedViews, name: str):
        self.views, self.read = views, _FIELDS[name]

    def __getitem__(self, key: Any) -> Any:
        index, *rest = key if isinstance(key, tuple) else (key,)
        value = self.read(self.views.view(int(index)))
        return value[tuple(rest)] if rest else value


class _ScenePromptList:
    """Every scene's prompts, as ViewPool.prompts() lists them, each rendered when asked for."""

    def __init__(self, views: RenderedViews):
        self.views = views

    def __len__(self) -> int:
        return self.views.recipe.num_scenes

    def __getitem__(self, scene: int) -> list[ScenePrompt]:
        return self.views.scene(scene)[1]


class RenderedViews(ViewPool):
    """A ViewPool of `recipe` that stores nothing: what PoolDataset reads of a pool (the
    recipe, every scene's prompts, each view's labels, a view's row of "features", here its
    normalised image [3,S,S]) is rendered when it is read. No feature cache, no files."""

    def __init__(self, recipe: ViewRecipe):
        super().__init__("", recipe)
        # The last scene rendered (a sample reads its prompts, then its view's labels and image:
        # one render_views call each). Per DataLoader worker, since each holds its own copy.
        self._last: tuple[int, list[View], list[ScenePrompt]] | None = None

    def scene(self, index: int) -> tuple[list[View], list[ScenePrompt]]:
        if self._last is None or self._last[0] != index:
            views, prompts = render_views(self.recipe, index)
            self._last = (index, views, prompts)
        return self._last[1], self._last[2]

    def view(self, index: int) -> View:
        scene, view = divmod(index, self.recipe.views_per_scene)
        return self.scene(scene)[0][view]

    # ViewPool's readers, rendered instead of memory-mapped (the casts: indexed alike).
    def labels(self, write: bool = False) -> dict[str, np.ndarray]:
        fields = {name: _ViewField(self, name) for name in ("ids", "grasps", "counts", "flipped")}
        return cast(dict[str, np.ndarray], fields)

    def features(self, write: bool = False, meta: dict[str, Any] | None = None) -> np.ndarray:
        return cast(np.ndarray, _ViewField(self, "image"))

    def feature_meta(self) -> dict[str, Any]:
        return {}

    def prompts(self) -> list[list[ScenePrompt]]:
        return cast(list[list[ScenePrompt]], _ScenePromptList(self))

    def complete(self) -> bool:
        return True  # nothing to build

    def build(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("RenderedViews renders views when they are read; there is nothing to build")


def collate_pool_images(items: list[dict[str, Any]]) -> dict[str, Any]:
    """collate_pool, with the views' images as the batch's "image" (the on-the-fly input)."""
    batch = collate_pool(items)
    batch["image"] = batch.pop("frozen")  # [B,3,S,S] float32, ImageNet-normalised
    return batch


if __name__ == "__main__":
    dataset = PoolDataset(RenderedViews(ViewRecipe(num_scenes=4)), seed=0)
    batch = collate_pool_images([dataset[i] for i in (0, 3, 9)])  # item 9: epoch 1, view 1
    for sample, prompt, grasps in zip(
        batch["sample_id"], batch["prompt"], batch["gt_grasps_valid"].sum(1), strict=True
    ):
        print(sample, repr(prompt), int(grasps), "target grasps")
    print("image", tuple(batch["image"].shape), "ids", tuple(batch["gt_instance_ids"].shape))
