"""A short real training run lifts the success rate on its scenes; runs resume where they stopped.

python -m pytest tests/test_train.py -q      (~1-3 minutes on 2 cores)
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from maskgrasp.data.synth import generate_folder
from maskgrasp.evaluate import evaluate
from maskgrasp.model.registry import build_model, config_dict
from maskgrasp.train import load_recipe, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"


@pytest.fixture(scope="module")
def smoke_scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 32 scenes the smoke recipe trains on (seed 0, seen), written to disk."""
    folder = tmp_path_factory.mktemp("smoke_scenes")
    generate_folder(folder, scenes=32, seed=0, split="seen", workers=1)
    return folder


def tiny_run(tmp_path: Path, *settings: str) -> list[str]:
    """Overrides for a run of a few steps on 4 scenes in tmp_path/run, saving every step."""
    return [
        f"run.out_dir={tmp_path / 'run'}",
        "train.checkpoint_every=1",
        "data.num_scenes=4",
        "data.pool_scenes=4",
        f"data.pool_dir={tmp_path / 'pools'}",
        "train.batch_size=2",
        "segmentation.batch_size=2",
        *settings,
    ]


def test_smoke_training_lifts_success(tmp_path: Path, smoke_scenes: Path) -> None:
    recipe = load_recipe(SMOKE, [f"run.out_dir={tmp_path / 'run'}", f"data.pool_dir={tmp_path}"])
    torch.manual_seed(0)
    untrained = build_model(recipe["model"]["name"], recipe["model"]["config"])
    before_path = tmp_path / "untrained.pt"
    torch.save(
        {
            "model_name": "maskgrasp",
            "config": config_dict(untrained),
            "state_dict": untrained.state_dict(),
            "step": 0,
            "text_encoder": {"name": "all-MiniLM-L6-v2", "max_tokens": 32},
        },
        before_path,
    )
    before = evaluate(smoke_scenes, checkpoint=str(before_path), split="seen")

    final = train(recipe)
    after = evaluate(smoke_scenes, checkpoint=str(final), split="seen")
    assert before["n"] == after["n"] > 100
    assert after["success"] >= 0.15, after
    assert after["success"] >= before["success"] + 0.10, (before["success"], after["success"])
    assert after["seen"]["success_top5"] >= after["success"]

    checkpoint = torch.load(final, map_location="cpu", weights_only=False)
    assert final.stat().st_size < 16 * 2**20
    assert checkpoint["step"] == recipe["train"]["steps"]
    assert checkpoint["config"]["input_size"] == 128
    assert checkpoint["text_encoder"]["dim"] == 384
    assert not any(key.startswith("text") and "encoder" in key for key in checkpoint["state_dict"])
    log = [
        json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    # The grasp stage took the fast path: its view pool was built first ("pool" record).
    assert {row["stage"] for row in log} == {"segmentation", "pool", "grasp"}
    assert all(torch.isfinite(torch.tensor(row["loss"])) for row in log if row["stage"] != "pool")


def test_training_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    out = tmp_path / "run"
    small = tiny_run(tmp_path, "segmentation.steps=2", "train.log_every=1")
    train(load_recipe(SMOKE, [*small, "train.steps=2"]))
    first = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    assert (first["stage"], first["step"]) == ("grasp", 2)
    assert {"optimizer", "rng", "recipe", "config"} <= set(first)
    train(load_recipe(SMOKE, [*small, "train.steps=4"]))
    resumed = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    assert (resumed["stage"], resumed["step"]) == ("grasp", 4)
    steps = [
        json.loads(line)["step"]
        for line in (out / "metrics.jsonl").read_text().splitlines()
        if json.loads(line)["stage"] == "grasp"
    ]
    assert steps == [1, 2, 3, 4]  # no grasp step was run twice


def test_a_run_starts_its_grasp_stage_from_another_runs_extractor(tmp_path: Path) -> None:
    small = [
        "segmentation.steps=2",
        "train.steps=1",
        "data.num_scenes=4",
        "data.pool_scenes=4",
        f"data.pool_dir={tmp_path / 'pools'}",
        "train.batch_size=2",
        "segmentation.batch_size=2",
    ]
    train(load_recipe(SMOKE, [*small, f"run.out_dir={tmp_path / 'source'}"]))
    source = tmp_path / "source" / "segmentation_last.pt"
    extractor = torch.load(source, map_location="cpu", weights_only=False)["state_dict"]
    narrower = [
        *small,
        f"run.out_dir={tmp_path / 'narrow'}",
        f"train.extractor_from={source}",
        "model.config.stride4_channels=16",  # other grasp-stage parts than the source's
    ]
    final = torch.load(train(load_recipe(SMOKE, narrower)), map_location="cpu", weights_only=False)
    copied = [k for k in final["state_dict"] if k.startswith(("backbone.", "segmentation_head."))]
    assert copied
    for key in copied:  # frozen in the grasp stage, so still the source's
        torch.testing.assert_close(final["state_dict"][key], extractor[key], rtol=0, atol=0)
    records = (tmp_path / "narrow" / "metrics.jsonl").read_text().splitlines()
    assert all(json.loads(line)["stage"] != "segmentation" for line in records)


def test_the_weight_average_becomes_the_final_weights_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    small = tiny_run(tmp_path, "segmentation.steps=1", "train.ema_decay=0.5")
    train(load_recipe(SMOKE, [*small, "train.steps=2"]))
    train(load_recipe(SMOKE, [*small, "train.steps=3"]))  # resumes with the saved average
    last = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    final = torch.load(out / "model.pt", map_location="cpu", weights_only=False)
    average = last["weight_average"]
    assert average["updates"] == 3
    assert any(key.startswith("proposal") for key in average["weights"])
    assert not any(key.startswith("backbone.features.0.0.weight") for key in average["weights"])
    differs = 0
    for key, raw in last["state_dict"].items():
        if key in average["weights"]:
            torch.testing.assert_close(final["state_dict"][key], average["weights"][key])
            differs += int(not torch.equal(raw, final["state_dict"][key]))
        else:  # frozen, or an integer buffer: the last step's
            torch.testing.assert_close(final["state_dict"][key], raw, rtol=0, atol=0)
    assert differs > 0  # the trained tensors: the average lags the last step's weights
    train(load_recipe(SMOKE, [*small, "train.steps=3"]))  # finished: writes the same average
    again = torch.load(out / "model.pt", map_location="cpu", weights_only=False)
    for key, value in final["state_dict"].items():
        torch.testing.assert_close(again["state_dict"][key], value, rtol=0, atol=0)
