"""Runtime tests: GraspRuntime against PyTorch, letterbox mapping, multi-prompt batching,
model-folder faults, and that it runs where torch cannot be imported.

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
from PIL import Image

from export.pipeline import load_text_transformer
from maskgrasp import geometry
from maskgrasp.runtime import GraspRuntime, ModelFolderError

# Makes `import torch` (and anything that would pull it) fail inside the child process.
BLOCK_TORCH = (
    "import sys, importlib.abc\n"
    "class _NoTorch(importlib.abc.MetaPathFinder):\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name == 'torch' or name.startswith('torch.'):\n"
    "            raise ImportError('torch is blocked in this process')\n"
    "sys.meta_path.insert(0, _NoTorch())\n"
)


def scene_image(width: int = 160, height: int = 96) -> Image.Image:
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    pixels[20:60, 30:90] = (200, 30, 30)
    return Image.fromarray(pixels)


def test_runtime_matches_pytorch_end_to_end(
    tiny_model_dir: Path, tiny_text_encoder_dir: Path
) -> None:
    runtime = GraspRuntime(tiny_model_dir, intra_op_threads=1)
    model = build_tiny_grasp_model()
    transformer, _, _ = load_text_transformer(tiny_text_encoder_dir)
    model_input, letterbox = runtime.preprocess(scene_image())
    assert model_input.shape == (1, 3, 64, 64) and model_input.dtype == np.float32
    prompts = ["the red block", "pick up the thing on the left by its edge"]
    tokens, mask = runtime.pad_text(runtime.encode_text(prompts))
    outputs = runtime.run_grasp_network(model_input, tokens, mask)
    ids = runtime.tokenize(prompts)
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
    from maskgrasp.data.dataset import RawSample, make_item

    runtime = GraspRuntime(tiny_model_dir, intra_op_threads=1)
    image = scene_image(*size)
    pixels = np.asarray(image)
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
    served, _ = runtime.preprocess(image)
    trained = make_item(raw, runtime.input_size)["image"].numpy()
    np.testing.assert_array_equal(served[0], trained)


def test_multi_prompt_batch_equals_single_prompt_runs(tiny_model_dir: Path) -> None:
    runtime = GraspRuntime(tiny_model_dir, intra_op_threads=1)
    image = scene_image()
    prompts = ["a", "the red block on the left", "pick up the mug by its handle"]
    together = runtime.predict(image, prompts, top_k=3).results
    for prompt, batched in zip(prompts, together, strict=True):
        alone = runtime.predict(image, [prompt], top_k=3).results[0]
        assert alone.prompt == batched.prompt == prompt
        assert alone.presence == pytest.approx(batched.presence, abs=1e-5)
        np.testing.assert_allclose(alone.grasps, batched.grasps, atol=1e-3)


def test_postprocess_maps_to_the_original_image_and_ranks(tiny_model_dir: Path) -> None:
    runtime = GraspRuntime(tiny_model_dir, intra_op_threads=1, presence_threshold=0.0)
    image = scene_image(320, 192)
    model_input, letterbox = runtime.preprocess(image)
    tokens, mask = runtime.pad_text(runtime.encode_text(["the red block"]))
    outputs = runtime.run_grasp_network(model_input, tokens, mask)
    result = runtime.postprocess(outputs, 0, letterbox, top_k=4, nms_iou=0.3)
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
    limited = runtime.postprocess(outputs, 0, letterbox, top_k=4, max_opening_px=widest / 2)
    assert limited.dropped_by_gripper_limits > 0
    assert np.all(limited.grasps[:, 2] <= widest / 2)
    absent = GraspRuntime(tiny_model_dir, intra_op_threads=1, presence_threshold=1.0)
    nothing = absent.postprocess(outputs, 0, letterbox, top_k=4)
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
        GraspRuntime(missing)
    truncated = _copy(tiny_model_dir, tmp_path / "truncated")
    data = (truncated / "image_encoder.onnx").read_bytes()
    (truncated / "image_encoder.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFolderError, match="bytes"):
        GraspRuntime(truncated)
    swapped = _copy(tiny_model_dir, tmp_path / "swapped")
    shutil.copy2(swapped / "grasp_decoder.onnx", swapped / "image_encoder.onnx")
    with pytest.raises(ModelFolderError):
        GraspRuntime(swapped)
    # Even with hashing off, onnxruntime's own checks see a decoder where the encoder should be.
    card = json.loads((swapped / "card.json").read_text())
    size = (swapped / "image_encoder.onnx").stat().st_size
    card["files"]["image_encoder.onnx"]["bytes"] = size
    (swapped / "card.json").write_text(json.dumps(card))
    with pytest.raises(ModelFolderError, match="image_encoder"):
        GraspRuntime(swapped, check_hashes=False)
    no_card = _copy(tiny_model_dir, tmp_path / "no_card")
    (no_card / "card.json").unlink()
    with pytest.raises(ModelFolderError, match="card.json"):
        GraspRuntime(no_card)


def test_runtime_runs_without_torch(tiny_model_dir: Path) -> None:
    script = BLOCK_TORCH + (
        "from PIL import Image\n"
        "from maskgrasp.runtime import GraspRuntime\n"
        f"runtime = GraspRuntime({str(tiny_model_dir)!r}, intra_op_threads=1, presence_threshold=0)\n"
        "result = runtime.predict(Image.new('RGB', (50, 40), (9, 9, 9)), ['a mug']).results[0]\n"
        "assert 'torch' not in sys.modules\n"
        "print('grasps', len(result.grasps))\n"
    )
    completed = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert completed.returncode == 0, completed.stderr
    assert "grasps" in completed.stdout
