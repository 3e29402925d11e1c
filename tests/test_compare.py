"""Tests of the comparison benchmark (bench/compare.py) and its figure (bench/figure.py).

On real parts: two tiny generated test folders (maskgrasp.data.synth), random-init checkpoints of
GG-CNN + text and a small MaskGrasp saved like the trainer saves them, the real text encoder,
and ``python -m bench.compare --quick`` run as a subprocess. Run:
``python -m pytest -q tests/test_compare.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from bench.compare_report import PAPER_TABLE_1
from maskgrasp.card import sha256_of
from maskgrasp.model.registry import build_model, config_dict

REPO_ROOT = Path(__file__).resolve().parents[1]
SMALL_MASKGRASP = {
    "input_size": 128,
    "pretrained_backbone": False,
    "num_proposals": 16,
    "proposal_channels": 32,
    "segmentation_channels": 16,
    "model_dim": 32,
    "num_heads": 2,
}


def save_checkpoint(name: str, config: dict, path: Path) -> None:
    torch.manual_seed(0)
    model = build_model(name, config).eval()
    recipe = {"train": {"steps": 3, "batch_size": 2}, "data": {"seed": 0}}
    torch.save(
        {
            "model_name": name,
            "config": config_dict(model),
            "state_dict": model.state_dict(),
            "step": 3,
            "recipe": recipe,
            "text_encoder": {},
        },
        path,
    )


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("compare")
    for split, seed in (("seen", 11), ("unseen", 12)):
        subprocess.run(
            [sys.executable, "-m", "maskgrasp.data.synth", "--out", str(root / split)]
            + ["--scenes", "3", "--seed", str(seed), "--split", split],
            check=True,
            cwd=REPO_ROOT,
            capture_output=True,
        )
    save_checkpoint("ggcnn_text", {"input_size": 128}, root / "ggcnn.pt")
    save_checkpoint("maskgrasp", SMALL_MASKGRASP, root / "maskgrasp.pt")
    (root / "compare.toml").write_text(
        f"""
[data]
seen = "{root / "seen"}"
unseen = "{root / "unseen"}"

[[model]]
name = "ggcnn_text"
label = "GG-CNN + text"
group = "baseline"
checkpoint = "ggcnn.pt"
paper_row = "GG-CNN + CLIP"

[[model]]
name = "maskgrasp"
label = "MaskGrasp (ours)"
group = "main"
checkpoint = "maskgrasp.pt"
paper_row = "MaskGrasp + BERT"
shuffle_prompts = true
"""
    )
    return root


def test_quick_comparison_writes_results_and_markdown(workspace: Path) -> None:
    results_dir, markdown = workspace / "results", workspace / "results.md"
    readme = workspace / "README.md"
    readme.write_text(
        "# intro\n<!-- bench.compare: table 1 -->\nstale table\n<!-- /bench.compare -->\nafter\n"
    )
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.compare",
            "--quick",
            "--manifest",
            str(workspace / "compare.toml"),
        ]
        + ["--results-dir", str(results_dir), "--markdown", str(markdown)]
        + ["--readme", str(readme), "--cache-dir", str(workspace / "quick_cache")],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    results = json.loads((results_dir / "compare.json").read_text())
    names = [row["name"] for row in results["models"]]
    assert names == [
        "ggcnn_text",
        "maskgrasp",
        "maskgrasp_shuffled_prompts",
        "random_anywhere",
        "random_on_target",
    ]
    for name in names:
        assert (results_dir / f"{name}.json").is_file()
    assert results["machine"]["threads"] == 2 and results["quick"] is True

    by_name = {row["name"]: row for row in results["models"]}
    for name in ("ggcnn_text", "maskgrasp"):
        row = by_name[name]
        assert row["params"]["total"] == sum(
            p.numel() for p in build_model(name, row_config(workspace, name)).parameters()
        )
        assert row["gflops"] > 0
        assert row["latency_ms"]["eager"] > 0 and row["latency_ms"]["onnxruntime"] > 0
        assert row["onnx_source"] == "exported on the fly by bench.compare"
        assert row["training"]["steps"] == 3 and row["training"]["batch_size"] == 2
    for row in results["models"]:
        accuracy = row["accuracy"]
        for split in ("seen", "unseen"):
            summary = accuracy[split]
            assert 0 < summary["n"] <= 8
            low, high = summary["success_ci95"]
            assert 0.0 <= low <= summary["success"] <= high <= 1.0
            # Proposal recall bounds top-1 from above; recall@64 is recall@M when M <= 64.
            assert summary["success"] <= summary["recall"] <= 1.0
            if summary["proposals"] <= 64:
                assert summary["recall_at_64"] == summary["recall"]
        assert 0.0 <= accuracy["H"] <= 1.0 and len(accuracy["H_ci95"]) == 2
        assert accuracy["absent"]["n_absent"] > 0
    # The oracle knows where the object is and whether it is there.
    oracle = by_name["random_on_target"]["accuracy"]["absent"]
    assert oracle["false_grasp_rate"] == 0.0

    rewritten = readme.read_text()
    assert "stale table" not in rewritten
    assert rewritten.startswith("# intro\n") and rewritten.endswith(
        "<!-- /bench.compare -->\nafter\n"
    )
    assert "| Model | Seen | Unseen | H |" in rewritten and "GG-CNN" in rewritten

    text = markdown.read_text()
    assert "QUICK RUN" in text
    for heading in (
        "## Table 1 on our benchmark",
        "## Ablations on our benchmark",
        "## Absent targets",
        "## Proposal recall",
    ):
        assert heading in text
    assert "| Recall@M S / U |" in text and "median first-good rank" in text
    maskgrasp_seen = by_name["maskgrasp"]["accuracy"]["seen"]
    assert f"{maskgrasp_seen['recall']:.3f} @{maskgrasp_seen['proposals']}" in text
    for row_name, *_ in PAPER_TABLE_1:
        assert row_name in text
    assert "0.479 ⚠" in text  # MaskGrasp + CLIP: printed H 0.45, 2SU/(S+U) = 0.479
    assert "oracle object" in text and "shuffled prompts" in text
    assert "[" in text.split("## Table 1 on our benchmark")[1].split("\n")[4]  # intervals shown


def test_scores_are_kept_and_reused_only_while_their_inputs_are_unchanged(
    workspace: Path,
) -> None:
    """`--score-only` scores into the cache; the full run takes a cached score (here marked, to
    tell it from a fresh one) while the checkpoint is the same; a changed one is rescored."""
    from bench import compare

    manifest, cache = workspace / "compare.toml", workspace / "cache"
    results_dir, markdown = workspace / "cached_results", workspace / "cached.md"
    with pytest.raises(ValueError, match="no rows named"):
        compare.run(manifest, True, results_dir, markdown, None, cache, {"gr_convnet"})
    compare.run(manifest, True, results_dir, markdown, None, cache, {"ggcnn_text", "sanity"})
    assert sorted(path.name for path in cache.iterdir()) == [
        "ggcnn_text.json",
        "random_anywhere.json",
        "random_on_target.json",
    ]
    assert not results_dir.exists()  # scores only: no table, no results
    entry = json.loads((cache / "ggcnn_text.json").read_text())
    assert entry["accuracy"]["seen"]["n"] > 0
    entry["accuracy"]["marked"] = True
    (cache / "ggcnn_text.json").write_text(json.dumps(entry))

    def ggcnn_accuracy() -> dict:
        results = compare.run(manifest, True, results_dir, markdown, None, cache, None)
        [row] = [row for row in results["models"] if row["name"] == "ggcnn_text"]
        return row["accuracy"]

    assert ggcnn_accuracy().get("marked") is True  # reused: same checkpoint, sets, limit
    original = (workspace / "ggcnn.pt").read_bytes()
    try:
        torch.manual_seed(1)
        changed = build_model("ggcnn_text", {"input_size": 128}).eval()
        saved = torch.load(workspace / "ggcnn.pt", map_location="cpu", weights_only=False)
        torch.save({**saved, "state_dict": changed.state_dict()}, workspace / "ggcnn.pt")
        # A new checkpoint is scored afresh (the full run reads the cache as --score-only does).
        compare.run(manifest, True, results_dir, markdown, None, cache, {"ggcnn_text"})
        assert "marked" not in json.loads((cache / "ggcnn_text.json").read_text())["accuracy"]
    finally:
        (workspace / "ggcnn.pt").write_bytes(original)


def row_config(workspace: Path, name: str) -> dict:
    path = workspace / ("ggcnn.pt" if name == "ggcnn_text" else "maskgrasp.pt")
    return torch.load(path, map_location="cpu", weights_only=False)["config"]


def test_figure_draws_each_models_top_grasp(workspace: Path) -> None:
    output = workspace / "comparison.png"
    completed = subprocess.run(
        [sys.executable, "-m", "bench.figure", "--manifest", str(workspace / "compare.toml")]
        + ["--out", str(output), "--scenes", "2"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    from PIL import Image

    with Image.open(output) as picture:
        width, height = picture.size
        colours = len(set(picture.convert("RGB").getdata()))
    # Two rows of panels (ground truth + two models), not a blank canvas.
    assert width > 600 and height > 300
    assert colours > 1000


def test_a_missing_checkpoint_stops_the_run_before_any_scoring(workspace: Path) -> None:
    manifest = workspace / "missing.toml"
    manifest.write_text(
        (workspace / "compare.toml").read_text().replace('"ggcnn.pt"', '"not_here.pt"')
    )
    command = [sys.executable, "-m", "bench.compare", "--quick", "--manifest", str(manifest)]
    completed = subprocess.run(
        command
        + ["--results-dir", str(workspace / "missing_results")]
        + ["--markdown", str(workspace / "missing.md")],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode != 0
    assert "no checkpoint for ggcnn_text (not_here.pt)" in completed.stderr
    assert "[compare] maskgrasp" not in completed.stderr  # nothing was scored first
    assert not (workspace / "missing_results").exists()


def test_a_row_whose_checkpoint_is_gone_is_carried_from_its_record(
    workspace: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full run takes a row with no checkpoint on disk from the record an earlier run wrote
    (results/<name>.json), marked with when it was measured, and times its architecture here
    when its recipe still builds it; a record scored with other test sets, code or limit is
    refused, and so is a row without any record."""
    from bench import compare, compare_manifest, compare_records
    from bench.compare_records import StaleRecord

    results_dir, markdown = workspace / "recorded_results", workspace / "recorded.md"
    cache = workspace / "recorded_cache"
    first = compare.run(workspace / "compare.toml", True, results_dir, markdown, None, cache)
    recorded = {row["name"]: row for row in first["models"]}
    assert recorded["maskgrasp"]["measured"]["checkpoint_sha256"] == sha256_of(
        workspace / "maskgrasp.pt"
    )

    # The row's checkpoint is gone; the recipe that wrote it is still in the recipes folder.
    run_dir, recipes = workspace / "gone_run", workspace / "recipes"
    recipes.mkdir()
    model_config = "\n".join(
        f"{key} = {json.dumps(value)}" for key, value in SMALL_MASKGRASP.items()
    )
    (recipes / "small.toml").write_text(
        f'[run]\nout_dir = "{run_dir}"\n\n[model]\nname = "maskgrasp"\n\n'
        f"[model.config]\n{model_config}\n"
    )
    gone = workspace / "gone.toml"
    gone.write_text(
        (workspace / "compare.toml")
        .read_text()
        .replace('"maskgrasp.pt"', f'"{run_dir / "model.pt"}"')
    )
    with monkeypatch.context() as patch:
        patch.setattr(compare_manifest, "RECIPES", recipes)
        second = compare.run(gone, True, results_dir, markdown, None, cache)
    rows = {row["name"]: row for row in second["models"]}
    for name in ("maskgrasp", "maskgrasp_shuffled_prompts"):
        assert rows[name]["carried"] is True
        assert rows[name]["accuracy"] == recorded[name]["accuracy"]
        assert rows[name]["measured"] == recorded[name]["measured"]
    assert rows["maskgrasp"]["timed_here"] is True
    assert rows["maskgrasp"]["params"] == recorded["maskgrasp"]["params"]
    # The record stays the measurement it was, latencies too; compare.json says it was carried.
    record_now = json.loads((results_dir / "maskgrasp.json").read_text())
    assert record_now == json.loads(json.dumps(recorded["maskgrasp"]))
    assert "carried" not in rows["ggcnn_text"]  # its checkpoint is here: measured again
    assert rows["ggcnn_text"]["measured"]["date"] >= recorded["ggcnn_text"]["measured"]["date"]
    text = markdown.read_text()
    assert "MaskGrasp (ours) †" in text and "GG-CNN + text †" not in text
    measured = recorded["maskgrasp"]["measured"]
    run = f"{measured['date']} at {measured['commit']} on {measured['machine']}"
    assert f"Measured {run}: MaskGrasp (ours), MaskGrasp (ours), shuffled prompts;" in text
    assert "latencies are this run's, each architecture timed with fresh weights." in text
    assert measured["machine"] == compare_records.machine() and "(" in measured["machine"]

    # Without its recipe the default architecture is not the recorded one: not timed here.
    third = compare.run(gone, True, results_dir, markdown, None, cache)
    assert "timed_here" not in {row["name"]: row for row in third["models"]}["maskgrasp"]
    assert "except for MaskGrasp (ours), whose recipe no longer builds" in markdown.read_text()

    record = results_dir / "maskgrasp.json"
    stale = json.loads(record.read_text())
    stale["measured"]["scoring"] = "another test set"
    record.write_text(json.dumps(stale))
    with pytest.raises(StaleRecord, match="retrain it"):
        compare.run(gone, True, results_dir, markdown, None, cache)
    record.unlink()
    with pytest.raises(FileNotFoundError, match="no checkpoint for maskgrasp"):
        compare.run(gone, True, results_dir, markdown, None, cache)
