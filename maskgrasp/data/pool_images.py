"""The view pool's samples as images, rendered on the fly: the same data without a feature cache.

Models that train their whole network (the baselines, `compute_losses`; a MaskGrasp recipe with
`data.fast_path = false`) cannot read cached frozen features, yet a comparison must show every
model the same data: the same scenes, views and prompts at every step. `RenderedViews` stands in
for a built `ViewPool` of one view recipe: nothing is stored, and each (scene, view) that is read
is rendered with `render_views` (deterministic in recipe, scene and view, so the pixels and
labels are those the pool stores). `PoolDataset` over it draws exactly what it draws over the
pool (one implementation of the epoch-encoded index and the prompt choice): both provide the
readers of `maskgrasp.data.pool.ViewSource`. A view's "features" are its image, which
`collate_pool_images` hands on as the batch's "image", beside the pool's label keys
(gt_instance_ids, gt_grasps, gt_all_grasps, gt_present, ...).

The trainer uses it when `data.views = "pool"` and the fast path is off (maskgrasp.fastpath
`rendered_views`); rendering happens in the `data.workers` DataLoader processes:

    python -m maskgrasp.train --config configs/baseline_grconvnet_text.toml   # data.views = "pool"
    python -m maskgrasp.data.pool_images   # draws a few samples and prints what they show
"""

from __future__ import annotations

from typing import Any

import numpy as np

from maskgrasp.data.pool import MAX_GRASPS, ViewRead
from maskgrasp.data.pool_batches import PoolDataset, collate_pool
from maskgrasp.data.views import ScenePrompt, View, ViewRecipe, render_views


class RenderedViews:
    """The view pool of `recipe` without storage (a ViewSource for PoolDataset): each scene's
    prompts and each view's labels and normalised image [3,S,S] (in the place of the cached
    features) are rendered when read. Grasps are cut to MAX_GRASPS, as the pool stores them."""

    def __init__(self, recipe: ViewRecipe):
        self.recipe = recipe
        # The last scene rendered (a sample reads its prompts, then its view: one render_views
        # call). Per DataLoader worker, since each holds its own copy.
        self._last: tuple[int, list[View], list[ScenePrompt]] | None = None

    def _scene(self, index: int) -> tuple[list[View], list[ScenePrompt]]:
        if self._last is None or self._last[0] != index:
            views, prompts = render_views(self.recipe, index)
            self._last = (index, views, prompts)
        return self._last[1], self._last[2]

    def feature_meta(self) -> dict[str, Any]:
        return {}

    def prompts_carry_colours(self) -> bool:
        return True  # rendered by today's scene_prompts

    def scene_prompts(self, scene: int) -> list[ScenePrompt]:
        return self._scene(scene)[1]

    def read_view(self, view: int, meta: dict[str, Any]) -> ViewRead:
        scene, index = divmod(view, self.recipe.views_per_scene)
        rendered = self._scene(scene)[0][index]
        return ViewRead(
            instance_ids=np.array(rendered.instance_ids),
            grasps=np.asarray(rendered.grasps[:MAX_GRASPS]),
            flipped=bool(rendered.flipped),
            features=np.array(rendered.image),
        )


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
