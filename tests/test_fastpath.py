"""The training fast path learns what the on-the-fly path learns, from a pool built once.

- identical inputs: the cached frozen features (stored in float32) give the same losses as
  running the whole model on the view's image (relative difference <= 1e-4), and the same
  gradients to rounding (<= 1e-3 of each gradient's norm);
- the pool is keyed by what invalidates it and resumes a half-built build chunk by chunk;
- a run on the fast path resumes mid-stage without repeating a step, and logs its coverage;
- "auto" precision (the shipped recipes') is bf16 only where the CPU computes bf16 natively, and
  the checkpoint records what it chose; a bf16 trunk ends a 200-step run within 5% of fp32's
  loss.

    python -m pytest -q tests/test_fastpath.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from maskgrasp.data import pool as pool_module
from maskgrasp.data.novel_names import UnknownNouns
from maskgrasp.data.pool import ViewPool, feature_key
from maskgrasp.data.pool_batches import PoolDataset, collate_pool, ids_to_masks, split_frozen
from maskgrasp.data.scene import GENERATOR_V1
from maskgrasp.data.views import ViewRecipe, render_views
from maskgrasp.fastpath import CachedForward, native_bf16, resolve_precision
from maskgrasp.losses import maskgrasp_losses
from maskgrasp.model.registry import build_model
from maskgrasp.text import TextEncoder
from maskgrasp.train import load_recipe, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"
LONG = REPO / "configs" / "maskgrasp_long.toml"
SMALL = {"input_size": 128, "num_proposals": 32, "proposal_channels": 48}


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    built = build_model("maskgrasp", SMALL)
    built.set_stage("grasp")
    return built


@pytest.fixture(scope="module")
def text() -> TextEncoder:
    return TextEncoder(max_tokens=32)


def _built_pool(root: Path, model: torch.nn.Module, recipe: ViewRecipe, dtype: str) -> ViewPool:
    pool = ViewPool(root, recipe, feature_key(model, dtype))
    model.eval()
    pool.build(model, workers=0, dtype=dtype, log=lambda _: None)
    model.train()
    return pool


def test_cached_features_give_the_same_losses_and_gradients(
    tmp_path: Path, model: torch.nn.Module, text: TextEncoder
) -> None:
    # Generator 1.1.0: its scenes give an untrained model's proposals some matches, so the
    # comparison covers the matched-proposal terms too.
    recipe = ViewRecipe(num_scenes=4, views_per_scene=2, input_size=128, generator=GENERATOR_V1)
    pool = _built_pool(tmp_path, model, recipe, "float32")
    dataset = PoolDataset(pool, seed=0)
    items = [dataset[i] for i in range(len(dataset))]
    cached = collate_pool(items)
    # The same views rendered again, as the on-the-fly path would feed them: image and masks.
    images = [view.image for scene in range(4) for view in render_views(recipe, scene)[0]]
    masks, valid = ids_to_masks(cached["gt_instance_ids"])
    on_the_fly = {**cached, "image": torch.from_numpy(np.stack(images))}
    on_the_fly.pop("gt_instance_ids")
    on_the_fly.update(gt_instance_masks=masks, gt_instance_masks_valid=valid)
    tokens, mask = text.encode(cached["prompt"])
    shapes = pool.feature_meta()["shapes"]

    def losses_and_gradients(run: object) -> tuple[dict[str, float], list[torch.Tensor]]:
        model.zero_grad(set_to_none=True)
        losses = run()  # type: ignore[operator]
        losses["loss"].backward()
        grads = [p.grad.clone() for p in model.parameters() if p.grad is not None]
        return {k: float(v.detach()) for k, v in losses.items()}, grads

    # The cache holds what the frozen modules compute for these images.
    whole_batch = model.frozen_features(on_the_fly["image"])
    cached_frozen = split_frozen(cached["frozen"], pool.feature_meta()["shapes"])
    for got, wanted in zip(
        [*cached_frozen.taps, cached_frozen.segmentation],
        [*whole_batch.taps, whole_batch.segmentation],
        strict=True,
    ):
        assert (got - wanted).abs().max() <= 1e-4 * wanted.abs().max()
    reference, reference_grads = losses_and_gradients(
        lambda: maskgrasp_losses(model(on_the_fly["image"], tokens, mask), on_the_fly, 4, 16.0)
    )
    fast = CachedForward(model, shapes, channels_last=False)
    result, grads = losses_and_gradients(
        lambda: maskgrasp_losses(fast(cached["frozen"], tokens, mask), cached, 4, 16.0)
    )
    assert reference["positive_fraction"] > 0  # the comparison covers the matched-proposal terms
    for key, value in reference.items():
        assert abs(result[key] - value) <= 1e-4 * max(abs(value), 1e-3), (key, value, result[key])
    assert len(grads) == len(reference_grads) > 10
    # The cached features differ from this whole-batch forward in their last bits (another batch,
    # so other convolution kernels), which the backward amplifies: up to 1.8e-4 of a gradient's
    # norm on an AVX2-only CPU, under 1e-4 with AMX. A wrong or misplaced feature gives O(1).
    for got, wanted in zip(grads, reference_grads, strict=True):
        assert (got - wanted).norm() <= 1e-3 * max(float(wanted.norm()), 1e-6)


def test_the_pool_is_keyed_by_what_invalidates_it_and_resumes(
    tmp_path: Path, model: torch.nn.Module, monkeypatch: pytest.MonkeyPatch
) -> None:
    recipe = ViewRecipe(num_scenes=5, views_per_scene=2, input_size=128)
    assert ViewRecipe(num_scenes=5, input_size=128, generator="other").key() != recipe.key()
    assert ViewRecipe(num_scenes=5, input_size=160).key() != recipe.key()
    assert ViewRecipe.from_dict(json.loads(json.dumps(recipe.to_dict()))).key() == recipe.key()
    assert feature_key(model, "float16") != feature_key(model, "float32")
    other = build_model("maskgrasp", SMALL)
    assert feature_key(other, "float16") != feature_key(model, "float16")  # another seg. head

    monkeypatch.setattr(pool_module, "CHUNK_SCENES", 2)
    pool = _built_pool(tmp_path, model, recipe, "float16")
    assert pool.complete() and len(list(pool.chunks())) == 3
    first = np.array(pool.features())
    (pool.feature_dir / "done" / "00001").unlink()
    again = ViewPool(tmp_path, recipe, pool.feature_key)
    assert not again.complete()
    stats = again.build(model.eval(), workers=0, log=lambda _: None)
    model.train()
    assert stats["views"] == 4  # only the missing chunk (2 scenes x 2 views) was redone
    np.testing.assert_array_equal(np.array(again.features()), first)
    assert np.abs(first).sum(1).min() > 0  # every row was written


def _fast_recipe(tmp_path: Path, *extra: str) -> dict:
    return load_recipe(
        SMOKE,
        [
            f"run.out_dir={tmp_path / 'run'}",
            f"data.pool_dir={tmp_path / 'pools'}",
            "segmentation.steps=2",
            "segmentation.batch_size=2",
            "train.batch_size=2",
            "data.pool_scenes=6",
            *extra,
        ],
    )


def test_unknown_nouns_refuse_a_pool_whose_prompts_lack_colours(
    tmp_path: Path, model: torch.nn.Module
) -> None:
    recipe = ViewRecipe(num_scenes=2, views_per_scene=2, input_size=128)
    pool = _built_pool(tmp_path, model, recipe, "float16")
    assert pool.prompts_carry_colours()
    PoolDataset(pool, seed=0, unknown=UnknownNouns(0.5))  # accepted
    # As a pool built before the prompts carried their target's colour stores them:
    for chunk in (pool.dir / "prompts").glob("*.json"):
        stored = json.loads(chunk.read_text())
        legacy = [[{k: v for k, v in p.items() if k != "unique_colour"} for p in s] for s in stored]
        chunk.write_text(json.dumps(legacy))
    older = ViewPool(tmp_path, recipe, pool.feature_key)
    assert not older.prompts_carry_colours()
    assert PoolDataset(older, seed=0)[0]["prompt"]  # it still trains without the option
    with pytest.raises(ValueError, match="unknown_nouns"):
        PoolDataset(older, seed=0, unknown=UnknownNouns(0.5))


def test_a_fast_path_run_resumes_and_logs_its_coverage(tmp_path: Path) -> None:
    small = ["train.log_every=1", "train.checkpoint_every=1"]
    train(_fast_recipe(tmp_path, *small, "train.steps=2"))
    train(_fast_recipe(tmp_path, *small, "train.steps=4"))
    records = [
        json.loads(line) for line in (tmp_path / "run/metrics.jsonl").read_text().splitlines()
    ]
    grasp = [r for r in records if r["stage"] == "grasp"]
    assert [r["step"] for r in grasp] == [1, 2, 3, 4]  # no grasp step was run twice
    assert [r["views_seen"] for r in grasp] == [2, 4, 6, 6]
    assert grasp[-1]["scenes_seen"] == 6
    pools = [r for r in records if r["stage"] == "pool"]
    assert pools[0]["views_built"] == 6 and pools[1]["views_built"] == 0  # built once


@pytest.mark.slow
def test_a_bf16_trunk_ends_a_short_run_at_most_five_percent_above_fp32(tmp_path: Path) -> None:
    """The shipped long recipe's model, train.precision = "bf16" against fp32, each view seen
    about twice. What would matter is bf16 training worse; it has ended both above and below
    fp32 (with the recipe's unknown nouns 2.0% below: 6.447 against 6.579). Many passes over a
    few views (64 scenes, 25 epochs) are another regime: there bf16 ended 4.5-7% above fp32 in
    training loss (docs/training.md); the long recipe passes ~19 times over 20,000 views, whose
    held-out figures are what judges it."""

    def final_loss(precision: str) -> float:
        recipe = load_recipe(
            LONG,
            [
                f"run.out_dir={tmp_path / precision}",
                f"data.pool_dir={tmp_path / 'pools'}",  # one pool for both runs
                "data.pool_scenes=400",
                "segmentation.steps=2",
                "segmentation.batch_size=2",
                "train.steps=200",
                "train.batch_size=8",
                "train.log_every=20",
                f'train.precision="{precision}"',
            ],
        )
        train(recipe)
        lines = (tmp_path / precision / "metrics.jsonl").read_text().splitlines()
        losses = [json.loads(line)["loss"] for line in lines if '"grasp"' in line]
        return float(np.mean(losses[-3:]))  # the last 60 steps

    # Where it ran: 2.0% below fp32 with AMX, 2.5% above on an AVX2-only CPU (bf16 emulated;
    # "auto" trains in fp32 there). Autocasting the whole forward ended 7-10% above.
    fp32, bf16 = final_loss("fp32"), final_loss("bf16")
    assert bf16 <= 1.05 * fp32, (fp32, bf16)


def test_auto_precision_is_bf16_only_where_the_device_computes_it_natively(
    tmp_path: Path,
) -> None:
    cpu = torch.device("cpu")
    chosen = "bf16" if native_bf16(cpu) else "fp32"
    assert resolve_precision("auto", cpu, "train.precision") == chosen
    assert resolve_precision("fp32", cpu, "train.precision") == "fp32"
    with pytest.raises(ValueError, match="train.precision must be fp32, bf16 or auto"):
        resolve_precision("fp16", cpu, "train.precision")
    if chosen == "fp32":  # an explicit bf16 is kept, with a warning that it is emulated here
        with pytest.warns(UserWarning, match="without native bf16"):
            assert resolve_precision("bf16", cpu, "train.precision") == "bf16"

    settings = ['train.precision="auto"', 'data.text_precision="auto"', "train.steps=2"]
    checkpoint = torch.load(train(_fast_recipe(tmp_path, *settings)), weights_only=False)
    assert checkpoint["recipe"]["train"]["precision"] == "auto"  # the recipe as written
    assert checkpoint["numerics"] == {"train.precision": chosen, "data.text_precision": chosen}
    # The pool's prompt embeddings are cached under the precision they were computed in.
    assert [path.name.rsplit("_", 1)[1] for path in tmp_path.glob("pools/*/text_*.pt")] == [
        f"{chosen}.pt"
    ]


def test_a_fast_path_run_trains_with_the_name_contrast_term(tmp_path: Path) -> None:
    # batch 2: each row is contrasted with the other row's prompt (maskgrasp.losses_names).
    contrast = ["loss.name_contrast_weight=0.5", "loss.name_contrast_prompts=1"]
    train(_fast_recipe(tmp_path, "train.log_every=1", "train.steps=2", *contrast))
    records = [
        json.loads(line) for line in (tmp_path / "run/metrics.jsonl").read_text().splitlines()
    ]
    grasp = [r for r in records if r["stage"] == "grasp"]
    assert [r["step"] for r in grasp] == [1, 2]
    assert all(math.isfinite(r["name_contrast"]) and r["name_contrast"] >= 0 for r in grasp)
