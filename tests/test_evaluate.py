"""The evaluate CLI on tiny generated folders: JSON with n and success, Seen/Unseen/H, --model;
known-value tests of summarise (success, absent-target and proposal-recall figures) and of the
prompt kinds.

python -m pytest tests/test_evaluate.py -q
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maskgrasp import geometry
from maskgrasp.data.synth import generate_folder
from maskgrasp.evaluate import Record, first_good_rank, prompt_kind, summarise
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


def record(
    present: bool, success: bool, presence: float, rank: int | None, kind: str = "name"
) -> Record:
    return Record(
        sample_id="s",
        category="mug",
        prompt="the mug",
        present=present,
        success=success,
        success_top_k=success or rank is not None,
        top_score=0.0,
        presence=presence,
        kind=kind,
        proposals=64 if present else 0,
        first_good_rank=rank,
    )


def test_summarise_known_values() -> None:
    """Hand-counted figures: 4 present prompts (top-1 good on 1; some proposal good on 3, the
    first good ones at ranks 0, 3 and 70, the last of a model with 100 proposals), 2 absent."""
    rows = [
        record(True, True, 2.0, 0, "name"),
        record(True, False, 2.0, 3, "part"),
        record(True, False, -2.0, 70, "part"),
        record(True, False, 2.0, None, "colour"),
        record(False, False, 2.0, None),  # absent, but presence logit 2.0: a false grasp
        record(False, False, -2.0, None),
    ]
    rows[2].proposals = 100
    summary = summarise(rows, threshold=0.5, presence_temperature=1.0, top_k=5)
    assert summary["n"] == 4 and summary["n_absent"] == 2
    assert summary["success"] == pytest.approx(0.25)
    assert summary["success_top5"] == pytest.approx(0.75)
    assert summary["absent_false_grasp_rate"] == pytest.approx(0.5)
    # Said present (sigmoid(2) >= 0.5) and top-1 good: only the first prompt.
    assert summary["success_at_presence_threshold"] == pytest.approx(0.25)
    # Present prompts said present: logits 2, 2, -2, 2 -> 3 of 4.
    assert summary["present_answered_rate"] == pytest.approx(0.75)
    assert summary["proposals"] == 100
    assert summary["recall"] == pytest.approx(0.75)
    assert summary["recall_at_64"] == pytest.approx(0.5)
    assert summary["success_given_recalled"] == pytest.approx(1 / 3)
    assert summary["median_first_good_rank"] == 3.0
    # Presence logits 2, 2, -2, 2 (present) against 2, -2 (absent): each 2 beats -2 and ties 2
    # (1.5), the -2 ties -2 (0.5): 5 of 8 pairs.
    assert summary["presence_auroc"] == pytest.approx(5 / 8)
    part = summary["by_kind"]["part"]
    assert part["n"] == 2 and part["recall"] == 1.0 and part["recall_at_64"] == 0.5
    assert part["success_given_recalled"] == 0.0 and part["median_first_good_rank"] == 36.5
    assert summary["by_kind"]["colour"]["recall"] == 0.0
    assert summary["by_kind"]["colour"]["median_first_good_rank"] is None
    assert set(summary["by_kind"]) == {"name", "part", "colour"}


@pytest.mark.parametrize(
    ("prompt", "category", "kind"),
    [
        ("Grab the wrench at the top by its handle.", "wrench", "part"),
        ("Lift the green plate by its rim.", "plate", "part"),
        ("Hand me the carrot on the left.", "carrot", "position"),
        ("Get the small flashlight.", "flashlight", "size"),
        ("Can you pass me the grey fork?", "fork", "colour"),
        ("Give me the red fork.", "fork", "colour"),
        ("Get the apple.", "apple", "name"),
        ("Can you pass me the banana?", "banana", "name"),
    ],
)
def test_prompt_kind(prompt: str, category: str, kind: str) -> None:
    assert prompt_kind(prompt, category) == kind


def test_first_good_rank_counts_in_score_order() -> None:
    target = np.array([[50.0, 50.0, 20.0, 10.0, 0.0]])  # our convention, pixels
    far = [200.0, 200.0, 20.0, 10.0, 0.0]
    rects = np.array([far, target[0], far, target[0]])
    scores = np.array([0.9, 0.1, 0.8, 0.5])  # ranked: 0 (far), 2 (far), 3 (good), 1 (good)
    labels = geometry.to_grasp_anything(target)
    assert first_good_rank(rects, scores, labels) == 2
    assert first_good_rank(rects[[0, 2]], scores[[0, 2]], labels) is None
