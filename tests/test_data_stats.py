"""Benchmark-v1 statistics: thresholds on generated samples, and the stats CLI on a folder.

Run: pytest tests/test_data_stats.py
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from maskgrasp.data.scene import generate_scene
from maskgrasp.data.stats import facts_from_scenes, failed_thresholds, summarise
from maskgrasp.data.synth import generate_folder

REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_generated_sample_meets_benchmark_v1_thresholds(split: str) -> None:
    stats = summarise(
        *facts_from_scenes(generate_scene(1001, split, i, version="1.1.0") for i in range(80)),
        draws=4,
    )
    assert failed_thresholds(stats) == []
    assert stats["fraction_scenes_3plus_objects"] >= 0.6
    assert stats["fraction_attribute_or_position_prompts"] >= 0.25
    assert stats["oracle_object_random_grasp_success"] <= 0.3
    # A random grasp anywhere must do far worse than one on the right object.
    assert stats["random_grasp_anywhere_success"] < stats["oracle_object_random_grasp_success"]
    assert 0.1 < stats["fraction_absent_prompts"] < 0.3
    assert stats["fraction_part_prompts"] > 0.1


def test_stats_cli_reads_a_folder(tmp_path: Path) -> None:
    generate_folder(tmp_path / "bench", scenes=8, seed=3001, split="seen", workers=1)
    result = subprocess.run(
        [sys.executable, "-m", "maskgrasp.data.stats", str(tmp_path / "bench"), "--json", "--draws", "2"],
        capture_output=True, text=True, cwd=REPOSITORY, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    stats = json.loads(result.stdout)
    memory = summarise(
        *facts_from_scenes(generate_scene(3001, "seen", i, version="1.1.0") for i in range(8)),
        draws=2,
    )
    for key in ("scenes", "objects", "prompts", "fraction_scenes_3plus_objects",
                "fraction_attribute_or_position_prompts", "fraction_part_prompts",
                "fraction_absent_prompts"):  # fmt: skip
        assert stats[key] == pytest.approx(memory[key]), key
    assert stats["scenes"] == 8 and stats["generator_version"]
    assert 0 <= stats["oracle_object_random_grasp_success"] <= 1
