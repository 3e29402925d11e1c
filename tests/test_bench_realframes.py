"""bench.realframes: the shipped real-frame set, the figures on known cases, the CLI.

The shipped set (data_real/) is checked for what it promises: every photo there, small, with
its source and licence in the README. The figures are checked on hand-made frames files whose
answers are known (a box covering the whole photo is always hit), and the CLI end to end on a
tiny exported model (conftest's tiny_model_dir).

python -m pytest -q tests/test_bench_realframes.py
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench import realframes
from bench.served import ServedModel

REPO = Path(__file__).resolve().parents[1]
REAL = REPO / "data_real"


def test_the_shipped_set_is_small_licensed_and_readable() -> None:
    frames = realframes.read_frames(REAL / "frames.json")
    readme = (REAL / "README.md").read_text()
    total = 0
    for image, labelled in frames.items():
        assert image.name in readme, f"{image.name} has no source and licence in the README"
        total += image.stat().st_size
        picture = cv2.imread(str(image))
        assert picture is not None, f"{image} does not decode"
        height, width = picture.shape[:2]
        for entry in labelled:
            if entry.box is not None:
                x0, y0, x1, y1 = entry.box
                assert 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height, (image, entry)
    assert total < 3_000_000
    prompts = [entry for labelled in frames.values() for entry in labelled]
    assert sum(entry.box is not None for entry in prompts) >= 10
    assert sum(entry.box is None for entry in prompts) >= 10


def _write_frames(folder: Path, frames: list[dict]) -> Path:
    path = folder / "frames.json"
    path.write_text(json.dumps({"format": 1, "frames": frames}))
    return path


def test_malformed_frames_are_refused(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "photo.png"), np.zeros((40, 60, 3), np.uint8))
    bad_box = _write_frames(
        tmp_path, [{"image": "photo.png", "present": [{"prompt": "a", "box": [5, 5, 2, 9]}]}]
    )
    with pytest.raises(realframes.FramesError, match="x0 < x1"):
        realframes.read_frames(bad_box)
    missing = _write_frames(tmp_path, [{"image": "nowhere.png", "absent": ["the cup"]}])
    with pytest.raises(realframes.FramesError, match="no such photo"):
        realframes.read_frames(missing)
    (tmp_path / "frames.json").write_text(json.dumps({"format": 2, "frames": []}))
    with pytest.raises(realframes.FramesError, match="format"):
        realframes.read_frames(tmp_path / "frames.json")


def test_box_share_and_inside() -> None:
    assert realframes.inside((10.0, 10.0), (0, 0, 20, 20))
    assert not realframes.inside((25.0, 10.0), (0, 0, 20, 20))
    assert realframes.box_share((0, 0, 30, 20), 60, 40) == pytest.approx(0.25)
    assert realframes.box_share((-10, -10, 100, 100), 60, 40) == pytest.approx(1.0)


def test_figures_on_a_known_case(tiny_model_dir: Path, tmp_path: Path) -> None:
    """Whole-photo boxes are always hit; a box beside the photo never is."""
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "table.png"), rng.integers(0, 255, (120, 160, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "shelf.jpg"), rng.integers(0, 255, (90, 90, 3), np.uint8))
    frames = _write_frames(
        tmp_path,
        [
            {
                "image": "table.png",
                "present": [
                    {"prompt": "Give me the cup.", "box": [0, 0, 160, 120]},
                    {"prompt": "Pick up the spoon.", "box": [0, 0, 160, 120]},
                ],
                "absent": ["Hand me the banana."],
            },
            {
                "image": "shelf.jpg",
                "present": [{"prompt": "Grab the box.", "box": [200, 200, 300, 300]}],
                "absent": ["Pick up the scissors.", "Give me the apple."],
            },
        ],
    )
    report = realframes.run(tiny_model_dir, frames)
    summary, prompts = report["summary"], report["prompts"]
    assert len(prompts) == 6 and summary["frames"] == 2
    assert summary["pointing"]["rate"] == pytest.approx(2 / 3)
    assert summary["pointing_by_chance"] == pytest.approx(2 / 3)
    threshold = report["presence_threshold"]
    assert threshold == ServedModel(tiny_model_dir).presence_threshold
    for prompt in prompts:
        assert prompt["found"] == (prompt["presence"] >= threshold)
    present = [p for p in prompts if p["present"]]
    absent = [p for p in prompts if not p["present"]]
    assert summary["found_when_present"]["rate"] == pytest.approx(
        np.mean([p["found"] for p in present])
    )
    assert summary["not_found_when_absent"]["rate"] == pytest.approx(
        np.mean([not p["found"] for p in absent])
    )
    assert summary["served_right"]["rate"] == pytest.approx(
        np.mean([p["found"] and p["pointing"] for p in present])
    )


def test_cli_on_the_shipped_set(tiny_model_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "realframes.json"
    page = tmp_path / "results.md"
    completed = subprocess.run(
        [sys.executable, "-m", "bench.realframes", "--model", str(tiny_model_dir)]
        + ["--json", str(out), "--markdown", str(page)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert "pointing" in completed.stdout
    report = json.loads(out.read_text())
    expected = realframes.read_frames(REAL / "frames.json")
    assert len(report["prompts"]) == sum(len(labelled) for labelled in expected.values())
    assert report["summary"]["frames"] == len(expected)
    for prompt in report["prompts"]:
        assert (prompt["pointing"] is None) == (not prompt["present"])
    text = page.read_text()
    assert "## Real frames" in text and "| coffee.png |" in text
    bad = subprocess.run(
        [sys.executable, "-m", "bench.realframes", "--model", str(tiny_model_dir)]
        + ["--frames", str(tmp_path / "missing.json")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "error:" in bad.stderr
