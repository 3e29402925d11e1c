"""Pipeline tests: GraspPipeline against PyTorch, letterbox mapping, multi-prompt and multi-frame
batching, model-folder faults, the card, providers, and that it runs where torch cannot be
imported (and the runtime CLI on it).

    python -m pytest -q tests/test_runtime.py
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import REPO_ROOT, build_tiny_grasp_model

from export.pipeline import load_text_transformer
from maskgrasp import geometry
from maskgrasp.card import ModelCard, ModelFolderError
from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions
from maskgrasp.sessions import SessionSettings, resolve_providers

# Makes `import torch` (and anything that would pull it) fail inside the child process.
BLOCK_TORCH = (
    "import sys, importlib.abc\n"
    "class _NoTorch(importlib.abc.MetaPathFinder):\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name == 'torch' or name.startswith('torch.'):\n"
    "            raise ImportError('torch is blocked in this process')\n"
    "sys.meta_path.insert(0, _NoTorch())\n"
)


def scene_image(width: int = 160, height: int = 96, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    pixels[20:60, 30:90] = (200, 30, 30)
    return pixels


def open_pipeline(folder: Path, **options: object) -> GraspPipeline:
    return GraspPipeline(folder, SessionSettings(intra_op_threads=1), **options)  # type: ignore[arg-type]


def network_outputs(
    pipeline: GraspPipeline, images: list[np.ndarray], prompts: list[str]
) -> tuple[dict[str, np.ndarray], list]:
    frames = [pipeline.prepare(image) for image in images]
    stacked = np.stack([frame.model_input for frame in frames])
    counts = [len(prompts)] * len(frames)
    outputs = pipeline.grasp_network(stacked, counts, pipeline.encode_text(prompts) * len(frames))
    return outputs, frames


def test_runtime_matches_pytorch_end_to_end(
    tiny_model_dir: Path, tiny_text_encoder_dir: Path
) -> None:
    pipeline = open_pipeline(tiny_model_dir)
    model = build_tiny_grasp_model()
    transformer, _, _ = load_text_transformer(tiny_text_encoder_dir)
    frame = pipeline.prepare(scene_image())
    model_input, letterbox = frame.model_input[None], frame.letterbox
    assert model_input.shape == (1, 3, 64, 64) and model_input.dtype == np.float32
    prompts = ["the red block", "pick up the thing on the left by its edge"]
    tokens, mask = pipeline.pad_text(pipeline.encode_text(prompts))
    outputs = pipeline.grasp_network(model_input, [2], pipeline.encode_text(prompts))
    ids = pipeline.tokenize(prompts)
    with torch.inference_mode():
        hidden = transformer(**{k: torch.from_numpy(v) for k, v in ids.items()}).last_hidden_state
        torch_tokens = hidden * torch.from_numpy(mask)[..., None]
        image = torch.from_numpy(model_input).repeat(2, 1, 1, 1)
        expected = model.decode(model.encode_image(image), torch_tokens, torch.from_numpy(mask))
    assert np.abs(tokens - torch_tokens.numpy()).max() <= 1e-4
    assert np.abs(outputs["scores"] - expected["pred_scores"].numpy()).max() <= 1e-4
    assert np.abs(outputs["rects"] - expected["pred_rects"].numpy()).max() <= 1e-4
    assert letterbox.scale == pytest.approx(64 / 160)


@pytest.mark.parametrize("size", [(160, 96), (96, 160), (64, 64)])
def test_runtime_input_is_the_training_input(tiny_model_dir: Path, size: tuple[int, int]) -> None:
    # The service must resample exactly as training did: a Pillow resize here once changed
    # the trained model's top-1 grasp on ~45% of test prompts.
    from maskgrasp.data.items import RawSample, make_item

    pipeline = open_pipeline(tiny_model_dir)
    pixels = scene_image(*size)
    raw = RawSample(
        image=pixels,
        prompt="the red block",
        present=True,
        target_grasps=np.zeros((0, 5), np.float32),
        all_grasps=np.zeros((0, 5), np.float32),
        instance_masks=[],
        target_mask=np.zeros(pixels.shape[:2], bool),
        sample_id="s",
        category="block",
    )
    served = pipeline.prepare(pixels).model_input
    trained = make_item(raw, pipeline.input_size)["image"].numpy()
    np.testing.assert_array_equal(served, trained)


def test_multi_prompt_batch_equals_single_prompt_runs(tiny_model_dir: Path) -> None:
    pipeline = open_pipeline(tiny_model_dir)
    image = scene_image()
    prompts = ["a", "the red block on the left", "pick up the mug by its handle"]
    together = pipeline.predict(image, prompts, top_k=3)
    for prompt, batched in zip(prompts, together, strict=True):
        alone = pipeline.predict(image, [prompt], top_k=3)[0]
        assert alone.prompt == batched.prompt == prompt
        assert alone.presence == pytest.approx(batched.presence, abs=1e-5)
        np.testing.assert_allclose(alone.grasps, batched.grasps, atol=1e-3)


def test_postprocess_maps_to_the_original_image_and_ranks(tiny_model_dir: Path) -> None:
    pipeline = open_pipeline(tiny_model_dir, presence_threshold=0.0)
    outputs, (frame,) = network_outputs(pipeline, [scene_image(320, 192)], ["the red block"])
    letterbox = frame.letterbox
    result = pipeline.postprocess(
        outputs, 0, letterbox, "the red block", RequestOptions(top_k=4, nms_iou=0.3)
    )
    assert result.found and 1 <= len(result.grasps) <= 4
    assert np.all(np.diff(result.scores) <= 0) and np.all((result.scores > 0) & (result.scores < 1))
    # Every answer is a proposal of the model, mapped back through the letterbox.
    proposals = letterbox.to_original(outputs["rects"][0])
    for grasp in result.grasps:
        distance = np.abs(proposals[:, :4] - grasp[:4]).max(axis=1)
        assert distance.min() < 1e-3
    assert np.all(result.grasps[:, 0] < 320) and np.all(result.grasps[:, 1] < 192)
    np.testing.assert_allclose(result.corners, geometry.corners(result.grasps))
    widest = float(np.max(proposals[:, 2]))
    limited = pipeline.postprocess(
        outputs, 0, letterbox, "", RequestOptions(top_k=4, max_opening_px=widest / 2)
    )
    assert limited.dropped_by_gripper_limits > 0
    assert np.all(limited.grasps[:, 2] <= widest / 2)
    absent = open_pipeline(tiny_model_dir, presence_threshold=1.0)
    nothing = absent.postprocess(outputs, 0, letterbox, "", RequestOptions(top_k=4))
    assert not nothing.found and len(nothing.grasps) == 0


def _copy(source: Path, destination: Path) -> Path:
    shutil.copytree(source, destination)
    return destination


def test_missing_truncated_or_swapped_files_are_refused(
    tiny_model_dir: Path, tmp_path: Path
) -> None:
    missing = _copy(tiny_model_dir, tmp_path / "missing")
    (missing / "grasp_decoder.onnx").unlink()
    with pytest.raises(ModelFolderError, match="missing model file"):
        GraspPipeline(missing)
    truncated = _copy(tiny_model_dir, tmp_path / "truncated")
    data = (truncated / "image_encoder.onnx").read_bytes()
    (truncated / "image_encoder.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFolderError, match="bytes"):
        GraspPipeline(truncated)
    swapped = _copy(tiny_model_dir, tmp_path / "swapped")
    shutil.copy2(swapped / "grasp_decoder.onnx", swapped / "image_encoder.onnx")
    with pytest.raises(ModelFolderError):
        GraspPipeline(swapped)
    # Even with hashing off, onnxruntime's own checks see a decoder where the encoder should be.
    card = json.loads((swapped / "card.json").read_text())
    size = (swapped / "image_encoder.onnx").stat().st_size
    card["files"]["image_encoder.onnx"]["bytes"] = size
    (swapped / "card.json").write_text(json.dumps(card))
    with pytest.raises(ModelFolderError, match="image_encoder"):
        GraspPipeline(swapped, check_hashes=False)
    no_card = _copy(tiny_model_dir, tmp_path / "no_card")
    (no_card / "card.json").unlink()
    with pytest.raises(ModelFolderError, match="card.json"):
        GraspPipeline(no_card)


def test_pipeline_and_runtime_cli_run_without_torch(tiny_model_dir: Path) -> None:
    script = BLOCK_TORCH + (
        "import numpy as np\n"
        "from maskgrasp.pipeline import GraspPipeline\n"
        "from maskgrasp.runtime import main\n"
        f"pipeline = GraspPipeline({str(tiny_model_dir)!r}, presence_threshold=0)\n"
        "result = pipeline.predict(np.full((40, 50, 3), 9, np.uint8), ['a mug'])[0]\n"
        "assert 'torch' not in sys.modules\n"
        "print('grasps', len(result.grasps))\n"
        f"main([{str(tiny_model_dir)!r}, 'a mug'])\n"
        f"main([{str(tiny_model_dir)!r}, 'a mug', '--votes', '1,3', '--repeats', '2'])\n"
        "assert 'torch' not in sys.modules\n"
    )
    completed = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert completed.returncode == 0, completed.stderr
    assert "grasps" in completed.stdout and "found=" in completed.stdout
    assert "votes 3: model" in completed.stdout and "(votes 3)" in completed.stdout


def test_frames_batched_together_equal_each_frame_alone(tiny_model_dir: Path) -> None:
    """One run over several frames (and prompts per frame) answers each as if it ran alone."""
    pipeline = open_pipeline(tiny_model_dir, presence_threshold=0.0)
    images = [scene_image(160, 96, seed=seed) for seed in range(4)]
    prompts = [["a"], ["the red block", "a mug by its handle"], ["x"], ["the left thing"]]
    queries = [
        Query(pipeline.prepare(image), list(texts), RequestOptions(top_k=3, raw=True))
        for image, texts in zip(images, prompts, strict=True)
    ]
    together, timing = pipeline.run(queries)
    assert set(timing) == {"text", "model", "postprocess"}
    for image, texts, batched in zip(images, prompts, together, strict=True):
        alone, _ = pipeline.run(
            [Query(pipeline.prepare(image), list(texts), RequestOptions(3, raw=True))]
        )
        for one, many in zip(alone[0], batched, strict=True):
            assert one.prompt == many.prompt
            assert one.presence == pytest.approx(many.presence, abs=1e-5)
            np.testing.assert_allclose(one.grasps, many.grasps, atol=1e-3)
            assert one.raw is not None and many.raw is not None
            np.testing.assert_allclose(one.raw.score_logits, many.raw.score_logits, atol=1e-4)


def test_card_is_validated(tiny_model_dir: Path, tmp_path: Path) -> None:
    card = ModelCard.read(tiny_model_dir)
    assert card.card_format == 1 and card.input_size == 64
    assert card.calibration.presence_threshold == pytest.approx(0.5)
    document = json.loads((tiny_model_dir / "card.json").read_text())
    assert ModelCard.from_dict(document) == card
    for broken, message in (
        ({**document, "card_format": 2}, "card_format 2"),
        ({k: v for k, v in document.items() if k != "card_format"}, "card_format None"),
        ({k: v for k, v in document.items() if k != "input_size"}, "input_size"),
        ({**document, "outputs": {**document["outputs"], "grasp_decoder": ["rects"]}}, "scores"),
        ({**document, "preprocess": {**document["preprocess"], "std": [1, 0, 1]}}, "std"),
    ):
        with pytest.raises(ModelFolderError, match=message):
            ModelCard.from_dict(broken)
    folder = _copy(tiny_model_dir, tmp_path / "future")
    (folder / "card.json").write_text(json.dumps({**document, "card_format": 99}))
    with pytest.raises(ModelFolderError, match="card_format 99"):
        GraspPipeline(folder)


def test_providers_fall_back_to_cpu(monkeypatch: pytest.MonkeyPatch, tiny_model_dir: Path) -> None:
    assert resolve_providers("") == ["CPUExecutionProvider"]
    # Not in this onnxruntime build: skipped with a warning, CPU serves.
    assert resolve_providers("cuda,cpu") == ["CPUExecutionProvider"]
    assert resolve_providers(["TensorrtExecutionProvider"]) == ["CPUExecutionProvider"]
    with pytest.raises(ValueError, match="unknown execution provider"):
        resolve_providers("warp-drive")
    monkeypatch.setenv("MASKGRASP_PROVIDERS", "cuda")
    assert open_pipeline(tiny_model_dir).provider == "CPUExecutionProvider"
