"""bench.sampling: the camera-frame transform, its inverse, the agreement figure, the CLI.

End to end on a tiny exported model (conftest's tiny_model_dir) and tiny generated test folders;
the figures on known cases: an identity frame gives agreement 1.0, a pair of rectangles outside
the official tolerance gives 0.

python -m pytest -q tests/test_bench_sampling.py
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import results_sections, sampling
from bench.sampling import CAMERA_FRAME, IDENTITY, PromptOutcome
from maskgrasp.data.synth import generate_folder

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_benchmark(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sampling_benchmark")
    for split in ("seen", "unseen"):
        generate_folder(root / split, scenes=3, seed=7, split=split, workers=1)
    return root


def test_camera_frame_is_640x480_with_the_border_colour() -> None:
    image = np.zeros((416, 416, 3), np.uint8)
    image[:, :] = (10, 200, 30)
    image[100:300, 100:300] = (250, 250, 250)  # an object inside the border ring
    frame = sampling.camera_frame(image, CAMERA_FRAME)
    assert frame.shape == (480, 640, 3)
    assert sampling.border_colour(image) == (10, 200, 30)
    assert (frame[:, :80] == (10, 200, 30)).all() and (frame[:, 560:] == (10, 200, 30)).all()
    with pytest.raises(ValueError, match="square"):
        sampling.camera_frame(np.zeros((416, 300, 3), np.uint8), CAMERA_FRAME)


def test_frame_to_source_maps_a_pixel_back_where_it_was() -> None:
    """A bright 2x2 patch, found in the frame and mapped back, lands where it was drawn."""
    image = np.full((416, 416, 3), 40, np.uint8)
    image[300:302, 120:122] = 255  # covers x in [120, 122), y in [300, 302): centre (121, 301)
    frame = sampling.camera_frame(image, CAMERA_FRAME).astype(np.float64).sum(axis=2)
    ys, xs = np.nonzero(frame > frame.max() * 0.5)
    centre = np.array([[xs.mean() + 0.5, ys.mean() + 0.5, 10.0, 5.0, 0.3]])  # pixel centres
    mapped = sampling.frame_to_source(centre, CAMERA_FRAME, 416)[0]
    assert abs(mapped[0] - 121.0) < 0.6 and abs(mapped[1] - 301.0) < 0.6
    assert mapped[2] == pytest.approx(10.0 * 416 / 480) and mapped[4] == pytest.approx(0.3)


def test_same_grasp_uses_the_official_tolerance() -> None:
    grasp = np.array([200.0, 200.0, 60.0, 20.0, 0.0])
    assert sampling.same_grasp(grasp, grasp.copy())
    turned = grasp.copy()
    turned[4] = np.deg2rad(29.0)  # within 30°, IoU still above 0.25
    assert sampling.same_grasp(turned, grasp)
    turned[4] = np.deg2rad(40.0)  # outside the angle tolerance
    assert not sampling.same_grasp(turned, grasp)
    shifted = grasp.copy()
    shifted[0] += 45.0  # same angle, overlap 15/105 of the union: IoU 0.14
    assert not sampling.same_grasp(shifted, grasp)
    assert not sampling.same_grasp(None, grasp)


def _outcome(present: bool, agree: bool, found: tuple[bool, bool]) -> PromptOutcome:
    return PromptOutcome(
        split="seen",
        sample_id="s",
        prompt="p",
        present=present,
        agree=agree,
        agree_png_frame=agree,
        agree_jpeg_png=True,
        success_reference=agree,
        success_frame=False,
        success_png_frame=False,
        found_reference=found[0],
        found_frame=found[1],
        found_png_frame=found[1],
    )


def test_summary_counts_present_prompts_only_for_agreement() -> None:
    outcomes = [
        _outcome(True, True, (True, True)),
        _outcome(True, True, (True, False)),
        _outcome(True, False, (False, False)),
        _outcome(False, False, (False, True)),  # absent: only in the presence agreement
    ]
    summary = sampling.summarise(outcomes)
    assert summary["n_present"] == 3 and summary["n_prompts"] == 4
    assert summary["agree"]["rate"] == pytest.approx(2 / 3)
    assert summary["success_frame"]["rate"] == 0.0
    assert summary["agree_jpeg_png"]["rate"] == 1.0
    assert summary["presence_agree"]["rate"] == pytest.approx(2 / 4)


@pytest.mark.parametrize("votes", [1, 3])
def test_identity_frame_agrees_everywhere(
    tiny_model_dir: Path, tiny_benchmark: Path, votes: int
) -> None:
    """The same picture sent twice gets the same answer, with or without the shift vote."""
    report = sampling.run(tiny_model_dir, tiny_benchmark, limit=8, spec=IDENTITY, votes=votes)
    assert report["votes"] == votes
    report.update(generated_by="python -m bench.sampling", date="today")
    assert ("`votes = 3`" in sampling.render_section(report)) == (votes == 3)
    for split in ("seen", "unseen", "all"):
        summary = report["splits"][split]
        assert summary["n_present"] > 0
        assert summary["agree"]["rate"] == 1.0
        assert summary["agree_png_frame"]["rate"] == 1.0
        assert summary["agree_jpeg_png"]["rate"] == 1.0
        assert summary["presence_agree"]["rate"] == 1.0
        assert summary["success_frame"] == summary["success_reference"]


def test_sections_are_replaced_in_place_and_kept(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    page.write_text("# Results\n\nTable 1.\n")
    results_sections.write_section(page, "sampling", "## Sampling\n\nold")
    results_sections.write_section(page, "realframes", "## Real frames\n\nfigures")
    results_sections.write_section(page, "sampling", "## Sampling\n\nnew")
    text = page.read_text()
    assert text.startswith("# Results\n\nTable 1.\n") and "old" not in text
    assert text.index("new") < text.index("figures")
    kept = results_sections.kept_sections(page)
    assert "Table 1" not in kept and "new" in kept and "figures" in kept
    page.write_text("# Rewritten by bench.compare\n" + kept)  # what bench.compare does
    assert results_sections.kept_sections(page) == kept


def test_cli_writes_the_report(tiny_model_dir: Path, tiny_benchmark: Path, tmp_path: Path) -> None:
    out = tmp_path / "sampling.json"
    page = tmp_path / "results.md"
    page.write_text("# Results\n\nother sections\n")
    completed = subprocess.run(
        [sys.executable, "-m", "bench.sampling", "--model", str(tiny_model_dir)]
        + ["--data", str(tiny_benchmark), "--limit", "6", "--json", str(out)]
        + ["--markdown", str(page)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert "agreement (frame as sent)" in completed.stdout
    report = json.loads(out.read_text())
    assert report["frame"] == {"resized": 480, "width": 640, "height": 480, "jpeg_quality": 85}
    assert report["limit_per_split"] == 6 and "--limit 6" in report["generated_by"]
    seen, unseen, pooled = (report["splits"][name] for name in ("seen", "unseen", "all"))
    assert seen["n_prompts"] == 6 and unseen["n_prompts"] == 6 and pooled["n_prompts"] == 12
    assert pooled["n_present"] == seen["n_present"] + unseen["n_present"] > 0
    for summary in (seen, unseen, pooled):
        names = ("agree", "agree_png_frame", "agree_jpeg_png", "success_reference", "success_frame")
        for name in names:
            rate, (low, high) = summary[name]["rate"], summary[name]["ci95"]
            assert 0.0 <= low <= rate <= high <= 1.0
    assert 0.0 <= report["H_reference"] <= 1.0
    text = page.read_text()
    assert text.startswith("# Results\n\nother sections\n")
    assert "## Sampling robustness" in text and "--limit 6" in text
    assert f"| all | {pooled['n_present']} |" in text
