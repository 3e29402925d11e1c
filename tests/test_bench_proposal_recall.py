"""bench.proposal_recall end to end at a tiny size: real scenes, backbone, training and metric.

python -m pytest tests/test_bench_proposal_recall.py -q
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from bench.proposal_recall import main
from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.maskgrasp import MaskGrasp

SMALL = {"input_size": 64, "proposal_channels": 16, "num_proposals": 16}


def test_checkpoint_and_trained_head_are_measured_under_both_rules(tmp_path: Path) -> None:
    config = MaskGraspConfig(
        **SMALL, segmentation_channels=16, model_dim=32, text_dim=24, pretrained_backbone=False
    )  # type: ignore[arg-type]
    checkpoint = tmp_path / "model.pt"
    state = MaskGrasp(config).state_dict()
    torch.save(
        {"model_name": "maskgrasp", "config": config.to_dict(), "state_dict": state}, checkpoint
    )
    report_path = tmp_path / "recall.json"
    arguments = [
        "--checkpoint",
        f"tiny={checkpoint}",
        "--train",
        f"alone={json.dumps(SMALL)}",
        "--steps",
        "3",
        "--batch",
        "2",
        "--train-views",
        "4",
        "--val-prompts",
        "3",
        "--size",
        "64",
        "--cache",
        str(tmp_path / "cache"),
        "--save",
        str(tmp_path / "heads"),
        "--json",
        str(report_path),
    ]
    assert main(arguments) == 0
    report = json.loads(report_path.read_text())
    assert report["generators"] == ["1.1.0"]
    for name in ("tiny", "alone"):
        for rule in (1, 2):
            for split in ("seen", "unseen"):
                figures = report[name][f"generator_1.1.0_version_{rule}"][split]
                assert figures["prompts"] >= 3
                for m in (64, 128):
                    assert 0.0 <= figures[f"recall@{m}"] <= 1.0
    assert report["alone"]["steps"] == 3 and report["alone"]["train_views"] == 4
    assert (tmp_path / "heads" / "alone.pt").is_file()
    # The cached views are reused: a second run renders nothing new and agrees.
    cached = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert cached == ["seen_1.1.0.pt", "train_1.1.0.pt", "unseen_1.1.0.pt"]
    assert main(arguments) == 0
    again = json.loads(report_path.read_text())
    assert again["tiny"] == report["tiny"]
