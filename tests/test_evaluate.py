"""The evaluate CLI on tiny generated folders: JSON with n and success, Seen/Unseen/H, --model.

python -m pytest tests/test_evaluate.py -q
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from maskgrasp.data.synth import generate_folder
from maskgrasp.model.registry import build_model, config_dict

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_benchmark(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("benchmark")
    for split in ("seen", "unseen"):
        generate_folder(root / split, scenes=4, seed=5, split=split, workers=1)
    return root


def present_prompts(folder: Path) -> int:
    counts = json.loads((folder / "benchmark.json").read_text())["counts"]
    return int(counts["prompts"] - counts["absent"])


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "maskgrasp.evaluate", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )


def test_evaluate_checkpoint_writes_json(tmp_path: Path, tiny_benchmark: Path) -> None:
    torch.manual_seed(0)
    config = {
        "input_size": 96,
        "num_proposals": 16,
        "proposal_channels": 16,
        "segmentation_channels": 16,
        "model_dim": 32,
        "pretrained_backbone": False,
    }
    model = build_model("maskgrasp", config)
    checkpoint = tmp_path / "model.pt"
    torch.save(
        {
            "model_name": "maskgrasp",
            "config": config_dict(model),
            "state_dict": model.state_dict(),
            "step": 0,
            "text_encoder": {"name": "all-MiniLM-L6-v2", "max_tokens": 32},
        },
        checkpoint,
    )
    out = tmp_path / "report.json"
    result = run_cli(
        "--data",
        str(tiny_benchmark),
        "--checkpoint",
        str(checkpoint),
        "--json",
        str(out),
        "--top-k",
        "3",
    )
    report = json.loads(out.read_text())
    seen, unseen = (
        present_prompts(tiny_benchmark / "seen"),
        present_prompts(tiny_benchmark / "unseen"),
    )
    assert report["seen"]["n"] == seen and report["unseen"]["n"] == unseen
    assert report["n"] == seen + unseen
    assert 0.0 <= report["success"] <= 1.0
    assert 0.0 <= report["H"] <= 1.0 and len(report["H_ci95"]) == 2
    low, high = report["seen"]["success_ci95"]
    assert low <= report["seen"]["success"] <= high
    assert report["seen"]["success_top3"] >= report["seen"]["success"]
    assert "H = 2SU/(S+U)" in result.stdout and "seen" in result.stdout

    only_seen = tmp_path / "seen.json"
    run_cli(
        "--data",
        str(tiny_benchmark),
        "--checkpoint",
        str(checkpoint),
        "--split",
        "seen",
        "--json",
        str(only_seen),
    )
    report = json.loads(only_seen.read_text())
    assert report["n"] == seen and "H" not in report and "unseen" not in report


def test_evaluate_exported_model(
    tmp_path: Path, tiny_benchmark: Path, tiny_model_dir: Path
) -> None:
    out = tmp_path / "exported.json"
    run_cli(
        "--data", str(tiny_benchmark / "seen"), "--model", str(tiny_model_dir), "--json", str(out)
    )
    report = json.loads(out.read_text())
    assert report["n"] == present_prompts(tiny_benchmark / "seen")
    assert 0.0 <= report["success"] <= 1.0
    assert report["calibration"]["presence_threshold"] > 0
