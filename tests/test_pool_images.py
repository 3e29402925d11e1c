"""Models without the fast path train on the same views and prompts as the fast path shows.

- at a given step (past the first epoch, for one rank and for a rank of two), the batch of
  views rendered on the fly (`data.views = "pool"`, maskgrasp.data.pool_images) shows the same
  scenes, views, prompts and labels as the fast path's batch read from a built pool of the same
  recipe and seed, and its images are the pool's views (the cached features are theirs);
- a baseline recipe (configs/baseline_ggcnn_text.toml as it ships) and a MaskGrasp recipe with
  `data.fast_path = false` train two steps on it, without building a pool or feature cache.

    python -m pytest -q tests/test_pool_images.py      (~1 minute on 2 cores)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maskgrasp.data.pool import ViewPool, feature_key, frozen_rows
from maskgrasp.data.pool_images import RenderedViews
from maskgrasp.data.views import render_views
from maskgrasp.fastpath import make_pool_loader, rendered_views, view_recipe
from maskgrasp.model.registry import build_model
from maskgrasp.train import load_recipe, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"
BASELINE = REPO / "configs" / "baseline_ggcnn_text.toml"
SMALL = {"input_size": 128, "num_proposals": 32, "proposal_channels": 48}
LABEL_KEYS = ("gt_present", "gt_instance_ids", "gt_grasps", "gt_grasps_valid", "gt_all_grasps")


def _pool_recipe(tmp_path: Path, *extra: str) -> dict:
    """The smoke recipe on a 4-scene x 2-view pool of the comparison's generator, augmented
    and camera-simulated (mirrored views swap their prompts' left and right)."""
    return load_recipe(
        SMOKE,
        [
            f"run.out_dir={tmp_path / 'run'}",
            f"data.pool_dir={tmp_path / 'pools'}",
            'data.generator="maskgrasp-synth-2.0.0"',
            "data.augment=true",
            "data.camera=true",
            "data.cache_items=false",
            "data.pool_scenes=4",
            "data.views_per_scene=2",
            "data.workers=1",  # rendered in a DataLoader worker, as in training
            'data.views="pool"',
            *extra,
        ],
    )


def test_rendered_batches_are_the_fast_paths_batches(tmp_path: Path) -> None:
    recipe = _pool_recipe(tmp_path)
    torch.manual_seed(0)
    model = build_model("maskgrasp", SMALL)
    model.set_stage("grasp")
    model.eval()
    views = view_recipe(recipe, 128)
    pool = ViewPool(recipe["data"]["pool_dir"], views, feature_key(model, "float32"))
    pool.build(model, workers=0, dtype="float32", log=lambda _: None)
    rendered = rendered_views(recipe, 128)
    assert isinstance(rendered, RenderedViews) and rendered.recipe == views
    k = views.views_per_scene
    # Step 3 of batch 3 reads items 9-11 of 8 views: epoch 1, the epoch-encoded indices.
    for rank, world in ((0, 1), (1, 2)):
        fast = next(make_pool_loader(pool, recipe, 3, 3, rank, world))
        batch = next(make_pool_loader(rendered, recipe, 3, 3, rank, world))
        assert "frozen" not in batch and batch["image"].shape == (3, 3, 128, 128)
        for key in ("sample_id", "prompt", "category"):
            assert batch[key] == fast[key], key
        for key in (*LABEL_KEYS, "gt_all_grasps_valid"):
            assert torch.equal(batch[key], fast[key]), key
        assert batch["gt_present"].any()
        for row, sample in enumerate(batch["sample_id"]):
            scene, view = divmod(int(sample.removeprefix("v")), k)
            image = render_views(views, scene)[0][view].image
            np.testing.assert_array_equal(batch["image"][row].numpy(), image)
            # ... and it is the image the pool cached its frozen features of.
            cached = fast["frozen"][row].numpy()
            recomputed = frozen_rows(model, image[None], "fp32")[0]
            assert np.abs(recomputed - cached).max() <= 1e-4 * np.abs(cached).max()
    # The default "" keeps the on-the-fly stream; anything else is a mistake.
    assert rendered_views(_pool_recipe(tmp_path, 'data.views=""'), 128) is None
    with pytest.raises(ValueError, match="data.views"):
        rendered_views(_pool_recipe(tmp_path, 'data.views="stream"'), 128)


def _grasp_records(run: Path) -> list[dict]:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def test_a_baseline_trains_on_the_pools_views_without_a_cache(tmp_path: Path) -> None:
    recipe = load_recipe(
        BASELINE,
        [
            f"run.out_dir={tmp_path / 'run'}",
            f"data.pool_dir={tmp_path / 'pools'}",
            "data.pool_scenes=4",
            "model.config.input_size=128",
            "train.steps=2",
            "train.batch_size=2",
            "train.log_every=1",
        ],
    )
    assert recipe["data"]["views"] == "pool"  # the comparison's recipe points at the pool
    train(recipe)
    records = _grasp_records(tmp_path / "run")
    assert [r["stage"] for r in records] == ["grasp", "grasp"]
    assert [r["views_seen"] for r in records] == [2, 4]
    assert all(np.isfinite(r["loss"]) for r in records)
    assert not (tmp_path / "pools").exists()  # nothing built: no pool, no feature cache


def test_maskgrasp_off_the_fast_path_trains_on_the_pools_views(tmp_path: Path) -> None:
    recipe = _pool_recipe(
        tmp_path,
        "data.fast_path=false",
        "segmentation.steps=1",
        "segmentation.batch_size=2",
        "train.steps=2",
        "train.batch_size=2",
        "train.log_every=1",
    )
    train(recipe)
    records = _grasp_records(tmp_path / "run")
    assert [r["stage"] for r in records] == ["segmentation", "grasp", "grasp"]
    assert [r["views_seen"] for r in records[1:]] == [2, 4]
    assert all(np.isfinite(r["loss"]) for r in records)
    assert not (tmp_path / "pools").exists()


COMPARISON = (
    "maskgrasp",
    "maskgrasp_no_cor",
    "maskgrasp_no_seg",
    "baseline_grconvnet_text",
    "baseline_ggcnn_text",
    "baseline_clip_fusion",
)


def test_every_comparison_recipe_has_one_budget_and_one_pool() -> None:
    recipes = {name: load_recipe(REPO / "configs" / f"{name}.toml") for name in COMPARISON}
    keys = {
        name: view_recipe(r, int(r["model"]["config"]["input_size"])).key()
        for name, r in recipes.items()
    }
    assert len(set(keys.values())) == 1, keys
    for name, r in recipes.items():
        assert (r["train"]["steps"], r["train"]["batch_size"]) == (1200, 16), name
        assert r["data"]["views"] == "pool", name
        assert (r["data"]["pool_scenes"], r["data"]["views_per_scene"]) == (10000, 2), name
        assert r["data"]["generator"] == "maskgrasp-synth-2.0.0", name
        assert r["data"]["unknown_nouns"] == recipes["maskgrasp"]["data"]["unknown_nouns"], name
    for name in COMPARISON[1:3]:  # the ablations: the main run's segmentation extractor
        assert recipes[name]["train"]["extractor_from"] == "runs/maskgrasp/segmentation_last.pt"


# Experiments beside the comparison: configs/maskgrasp.toml plus the one setting each tests.
EXPERIMENTS = {
    "maskgrasp_novel": {("data", "novel_names")},
    "maskgrasp_centre": {("loss", "listwise_centre_focus")},
    "maskgrasp_names": {("loss", "name_contrast_weight"), ("loss", "name_contrast_prompts")},
}
# What every experiment changes besides: its name and folder, the shared extractor in place of
# its own segmentation stage, and data.unknown_nouns pinned at 0, the setting it was measured at.
EXPERIMENT_FRAME = {
    ("run", "name"),
    ("run", "out_dir"),
    ("data", "unknown_nouns"),
    ("segmentation", "steps"),
    ("train", "extractor_from"),
}


def test_each_experiment_recipe_changes_only_its_own_setting() -> None:
    base = load_recipe(REPO / "configs" / "maskgrasp.toml")
    for name, setting in EXPERIMENTS.items():
        recipe = load_recipe(REPO / "configs" / f"{name}.toml")
        changed = {
            (section, key)
            for section in set(recipe) | set(base)
            for key in set(recipe.get(section, {})) | set(base.get(section, {}))
            if recipe.get(section, {}).get(key) != base.get(section, {}).get(key)
        }
        assert changed == setting | EXPERIMENT_FRAME, name
        assert recipe["train"]["extractor_from"] == "runs/maskgrasp/segmentation_last.pt"
        assert recipe["data"]["unknown_nouns"] == 0.0, name


def test_the_shipped_long_recipe_reads_the_comparisons_pool_wherever_it_trains() -> None:
    # views = "pool" keeps data.unknown_nouns in force where the fast path is off (CUDA).
    long, short = (
        load_recipe(REPO / "configs" / f"{n}.toml") for n in ("maskgrasp_long", "maskgrasp")
    )
    assert long["data"]["views"] == "pool"
    assert float(long["data"]["unknown_nouns"]) > 0
    size = int(long["model"]["config"]["input_size"])
    assert view_recipe(long, size).key() == view_recipe(short, size).key()
