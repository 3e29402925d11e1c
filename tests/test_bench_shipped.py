"""bench.shipped: the served model on a benchmark's test sets, as a docs/results.md section.

End to end on a tiny exported model (conftest's tiny_model_dir) and tiny generated test folders
in both layouts (seen/ + unseen/, and v1's test_seen/ + test_unseen/).

python -m pytest -q tests/test_bench_shipped.py
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import shipped
from maskgrasp.data.synth import generate_folder


@pytest.mark.parametrize("layout", ["seen", "test_seen"])
def test_writes_every_figure_of_both_splits_into_its_section(
    tiny_model_dir: Path, tmp_path: Path, layout: str
) -> None:
    data = tmp_path / "bench"
    for split in ("seen", "unseen"):
        name = split if layout == "seen" else f"test_{split}"
        generate_folder(data / name, scenes=2, seed=5, split=split, workers=1)
    results = tmp_path / "results.md"
    results.write_text("# Results\n\nkept text\n")
    out = tmp_path / "shipped.json"
    argv = ["--model", str(tiny_model_dir), "--data", str(data), "--name", "vtest"]
    assert shipped.main([*argv, "--json", str(out), "--markdown", str(results)]) == 0
    report = json.loads(out.read_text())
    for split in ("seen", "unseen", "all"):
        figures = report[split]
        assert figures["n"] > 0 and 0.0 <= figures["success"] <= 1.0
        assert 0.0 <= figures["present_answered_rate"] <= 1.0
        assert figures["recall"] is not None
    assert report["test_sets"]["seen"].startswith("maskgrasp-synth-")
    text = results.read_text()
    assert text.startswith("# Results\n\nkept text\n")
    assert "<!-- section: shipped-vtest -->" in text and "full test sets" in text
    assert f"| seen | {report['seen']['n']} |" in text
    assert "| unseen | any |" in text
