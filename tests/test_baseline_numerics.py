"""The dense baselines' bf16 trunk (`train.precision = "bf16"`, DenseMapModel.trunk_dtype).

- the trunk's convolutions run in bf16 while the map heads and the presence head stay fp32,
  and with `trunk_dtype` None (inference, export) the forward is plain fp32, bit for bit;
- the trainer sets it from the recipe (maskgrasp.fastpath.numerics) and clears it afterwards;
- GR-ConvNet + text's recipe as it ships (channels-last, a bf16 trunk where the CPU has native
  bf16) ends a short run on the comparison's generator in bf16 no worse than in fp32 (within 5%
  of its loss).

    python -m pytest -q tests/test_baseline_numerics.py
    (9 minutes on an AVX2-only CPU, which emulates bf16)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maskgrasp.fastpath import numerics
from maskgrasp.model.registry import build_model
from maskgrasp.train import load_recipe, train

REPO = Path(__file__).resolve().parents[1]
GRCONVNET = REPO / "configs" / "baseline_grconvnet_text.toml"
TEXT_DIM = 384


def _inputs() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    image = torch.randn(2, 3, 64, 64, generator=generator)
    return image, torch.randn(2, 5, TEXT_DIM, generator=generator), torch.ones(2, 5)


def test_the_trunk_runs_in_bf16_and_the_heads_in_fp32() -> None:
    torch.manual_seed(0)
    model = build_model("grconvnet_text", {"input_size": 64}).eval()
    seen: dict[str, torch.dtype] = {}
    model.residual_blocks.register_forward_hook(
        lambda _module, _inputs, output: seen.__setitem__("trunk", output.dtype)
    )
    image, tokens, mask = _inputs()
    with torch.inference_mode():
        plain = model(image, tokens, mask)
        assert seen["trunk"] == torch.float32
        model.trunk_dtype = torch.bfloat16
        mixed = model(image, tokens, mask)
        assert seen["trunk"] == torch.bfloat16
        model.trunk_dtype = None
        again = model(image, tokens, mask)
    for name in ("quality_map", "cos_map", "sin_map", "width_map", "pred_presence"):
        assert mixed[name].dtype == torch.float32, name
        torch.testing.assert_close(again[name], plain[name], rtol=0, atol=0)
        # bf16 keeps ~3 significant digits: close to fp32, not equal to it.
        assert not torch.equal(mixed[name], plain[name]), name
        torch.testing.assert_close(mixed[name], plain[name], rtol=0.1, atol=0.05)


def test_the_trainers_numerics_set_and_clear_a_baselines_trunk_dtype() -> None:
    model = build_model("ggcnn_text", {"input_size": 64})
    with numerics(model, "bf16", torch.device("cpu")):
        assert model.trunk_dtype == torch.bfloat16
    assert model.trunk_dtype is None
    with numerics(model, "fp32", torch.device("cpu")):
        assert model.trunk_dtype is None
    with pytest.raises(ValueError), numerics(model, "fp16", torch.device("cpu")):
        pass


@pytest.mark.slow
def test_grconvnets_bf16_recipe_ends_a_short_run_no_worse_than_fp32(tmp_path: Path) -> None:
    def final_loss(precision: str) -> float:
        recipe = load_recipe(
            GRCONVNET,
            [
                f"run.out_dir={tmp_path / precision}",
                f"data.pool_dir={tmp_path / 'pools'}",
                "data.pool_scenes=400",
                # Small enough for a CPU that emulates bf16 (AVX2 only: a 48² step of batch 8
                # takes ~5 s in bf16 there against 0.4 s in fp32; 64² took 8 s).
                "model.config.input_size=48",
                "train.steps=80",
                "train.batch_size=8",
                "train.warmup_steps=10",
                "train.log_every=20",
                f'train.precision="{precision}"',
            ],
        )
        assert recipe["train"]["channels_last"]  # as it ships
        train(recipe)
        lines = (tmp_path / precision / "metrics.jsonl").read_text().splitlines()
        losses = [json.loads(line)["loss"] for line in lines if '"grasp"' in line]
        assert losses[-1] < 0.8 * losses[0], losses  # both learn
        return float(np.mean(losses[-2:]))  # the last 40 steps

    # As it ships: bf16 where the CPU computes it natively (maskgrasp.fastpath.resolve_precision).
    assert load_recipe(GRCONVNET)["train"]["precision"] == "auto"
    fp32, bf16 = final_loss("fp32"), final_loss("bf16")
    assert bf16 <= 1.05 * fp32, (fp32, bf16)
