"""Tests of the baselines (maskgrasp/baselines/): contract shapes, training signal, sizes, ONNX.

Real parts only: scenes from the synthetic generator, the registry's builders, the export
module's graph wrappers and onnxruntime. Run: ``python -m pytest -q tests/test_baselines.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from maskgrasp.baselines import BASELINES, build_baseline
from maskgrasp.baselines.dense import DenseDecodeConfig, PeakDecoder
from maskgrasp.baselines.losses import dense_grasp_losses, grasp_target_maps
from maskgrasp.data.dataset import SyntheticSceneDataset
from maskgrasp.data.items import collate_samples
from maskgrasp.geometry import to_grasp_anything
from maskgrasp.metrics import grasp_success
from maskgrasp.model.registry import build_model, config_dict, count_parameters

NAMES = sorted(BASELINES)
TEXT_DIM = 384


def make_model(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    # ImageNet weights are irrelevant to these tests and cost a file read per build.
    options = {"pretrained_backbone": False} if name == "clip_fusion" else {}
    return build_model(name, options)


@pytest.fixture(scope="module")
def scene_batch() -> dict:
    """Eight real prompts of generated scenes (present and absent ones), collated."""
    dataset = SyntheticSceneDataset(seed=3, num_scenes=12, split="seen", augment=False)
    batch = collate_samples([dataset[index] for index in range(8)])
    assert batch["gt_present"].any() and not batch["gt_present"].all()
    generator = torch.Generator().manual_seed(0)
    # Stand-in token embeddings with ragged lengths: the text encoder is not under test here.
    batch["text_tokens"] = torch.randn(8, 9, TEXT_DIM, generator=generator)
    lengths = torch.tensor([9, 3, 5, 9, 7, 2, 9, 4])
    batch["text_mask"] = (torch.arange(9)[None, :] < lengths[:, None]).float()
    return batch


@pytest.mark.parametrize("name", NAMES)
def test_forward_follows_the_model_contract(name: str, scene_batch: dict) -> None:
    model = make_model(name).eval()
    config = model.config
    image = scene_batch["image"][:3]
    tokens, mask = scene_batch["text_tokens"][:3], scene_batch["text_mask"][:3]
    with torch.inference_mode():
        features = model.encode_image(image)
        decoded = model.decode(features, tokens, mask)
        full = model(image, tokens, mask)
    batch, slots = 3, config.num_grasps
    assert decoded["pred_rects"].shape == (batch, slots, 5)
    assert decoded["pred_scores"].shape == (batch, slots)
    assert decoded["pred_presence"].shape == (batch,)
    assert decoded["pred_attention"].shape == (
        batch,
        config.input_size // 4,
        config.input_size // 4,
    )
    for key in ("quality_map", "cos_map", "sin_map", "width_map"):
        assert full[key].shape == (batch, config.input_size, config.input_size)
    torch.testing.assert_close(full["pred_rects"], decoded["pred_rects"])

    rects = decoded["pred_rects"]
    assert (rects[..., 0] >= 0).all() and (rects[..., 0] < config.input_size).all()
    assert (rects[..., 1] >= 0).all() and (rects[..., 1] < config.input_size).all()
    assert (rects[..., 4] >= -math.pi / 2).all() and (rects[..., 4] < math.pi / 2).all()
    torch.testing.assert_close(rects[..., 3], rects[..., 2] * config.jaw_ratio)
    # Ranked best first.
    assert (decoded["pred_scores"][:, 1:] <= decoded["pred_scores"][:, :-1] + 1e-6).all()


@pytest.mark.parametrize("name", NAMES)
def test_losses_train_the_visual_encoder_and_the_text_fusion(name: str, scene_batch: dict) -> None:
    model = make_model(name).train()
    outputs = model(
        scene_batch["image"][:4], scene_batch["text_tokens"][:4], scene_batch["text_mask"][:4]
    )
    batch = {key: value[:4] for key, value in scene_batch.items()}
    losses = model.compute_losses(outputs, batch)
    assert set(losses) >= {
        "loss",
        "quality_loss",
        "cos_loss",
        "sin_loss",
        "width_loss",
        "presence_loss",
    }
    assert all(torch.isfinite(value) for value in losses.values())
    losses["loss"].backward()
    first_visual_conv = next(
        module for module in model.modules() if isinstance(module, torch.nn.Conv2d)
    )
    assert first_visual_conv.weight.grad is not None
    assert first_visual_conv.weight.grad.abs().sum() > 0, "the visual encoder must train"
    text_side = [
        parameter
        for parameter_name, parameter in model.named_parameters()
        if parameter_name.startswith(("film", "text_projection"))
    ]
    assert text_side and any(p.grad is not None and p.grad.abs().sum() > 0 for p in text_side)


def test_grconvnet_text_has_grconvnets_size() -> None:
    counts = count_parameters(make_model("grconvnet_text"))
    visual = sum(
        counts[part]["total"] for part in ("encoder", "residual_blocks", "decoder", "heads")
    )
    # GR-ConvNet (RGB, 32 channels) has 1.90M parameters; the paper's "+CLIP" version 2.07M.
    assert 1.85e6 < visual < 1.95e6
    assert 1.9e6 < counts["total"]["total"] < 2.15e6
    assert counts["total"]["frozen"] == 0


def test_ggcnn_text_stays_small() -> None:
    counts = count_parameters(make_model("ggcnn_text"))
    visual = sum(counts[part]["total"] for part in ("encoder", "decoder", "heads"))
    assert 55_000 < visual < 70_000  # GG-CNN's 62k
    assert counts["total"]["total"] < 150_000


def test_target_maps_decode_back_into_successful_grasps(scene_batch: dict) -> None:
    """Rasterising the target's grasps and peak-decoding them must hit those grasps."""
    config = DenseDecodeConfig(input_size=scene_batch["image"].shape[-1])
    maps = grasp_target_maps(
        scene_batch["gt_grasps"],
        scene_batch["gt_grasps_valid"],
        config.input_size,
        config.width_scale,
    )
    decoded = PeakDecoder(config)(maps)
    present = torch.nonzero(scene_batch["gt_present"]).flatten().tolist()
    hits = 0
    for index in present:
        ground_truth = scene_batch["gt_grasps"][index][scene_batch["gt_grasps_valid"][index]]
        top_grasp = decoded["pred_rects"][index, 0].numpy()
        hits += grasp_success(to_grasp_anything(top_grasp), to_grasp_anything(ground_truth.numpy()))
    assert hits == len(present)
    for index in torch.nonzero(~scene_batch["gt_present"]).flatten().tolist():
        assert maps["quality_map"][index].sum() == 0, "an absent target has no grasp pixels"
        assert torch.sigmoid(decoded["pred_scores"][index, 0]) < 0.01


def test_the_all_zero_map_is_not_a_cheap_answer(scene_batch: dict) -> None:
    """Class-balanced quality loss: predicting "no grasp anywhere" costs about 0.5 per target."""
    size = scene_batch["image"].shape[-1]
    present = scene_batch["gt_present"]
    batch = {key: value[present] for key, value in scene_batch.items() if torch.is_tensor(value)}
    zeros = torch.zeros(int(present.sum()), size, size)
    outputs = {
        "quality_map": zeros,
        "cos_map": zeros,
        "sin_map": zeros,
        "width_map": zeros,
        "pred_presence": torch.zeros(int(present.sum())),
    }
    losses = dense_grasp_losses(outputs, batch, width_scale=size / 2)
    # smooth-L1(0, 1) = 0.5 on every positive pixel; zero on the negatives.
    torch.testing.assert_close(losses["quality_loss"], torch.tensor(0.5))


def test_target_maps_follow_the_angle_convention() -> None:
    """A grasp closing along +x at 45° counter-clockwise (as displayed) covers the up-right diagonal."""
    grasp = torch.tensor([[[32.0, 32.0, 30.0, 3.0, math.pi / 4]]])  # w/3 = 10 px along the axis
    maps = grasp_target_maps(grasp, torch.ones(1, 1, dtype=torch.bool), 64, 32.0)
    quality = maps["quality_map"][0]
    assert quality[32 - 3, 32 + 3] == 1  # up and to the right: on the closing axis
    assert quality[32 + 3, 32 + 3] == 0  # down and to the right: across it
    covered = quality > 0
    torch.testing.assert_close(
        maps["cos_map"][0][covered].mean(), torch.tensor(0.0), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(maps["sin_map"][0][covered].mean(), torch.tensor(1.0))
    torch.testing.assert_close(maps["width_map"][0][covered].mean(), torch.tensor(30.0 / 32.0))


def test_a_few_steps_fit_one_batch() -> None:
    """GG-CNN + text (the cheapest, at 112 px) must be able to reduce its loss on one batch."""
    dataset = SyntheticSceneDataset(
        seed=5, num_scenes=4, split="seen", input_size=112, augment=False
    )
    batch = collate_samples([dataset[index] for index in range(4)])
    torch.manual_seed(0)
    model = build_model("ggcnn_text", {"input_size": 112}).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    inputs = (batch["image"], torch.randn(4, 6, TEXT_DIM), torch.ones(4, 6))
    history = []
    for _ in range(15):
        losses = model.compute_losses(model(*inputs), batch)
        optimiser.zero_grad()
        losses["loss"].backward()
        optimiser.step()
        history.append(losses["loss"].item())
    assert history[-1] < 0.6 * history[0]


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_round_trip_through_the_registry(name: str, tmp_path: Path) -> None:
    from maskgrasp.model.registry import load_checkpoint

    model = make_model(name).eval()
    path = tmp_path / "checkpoint.pt"
    torch.save(
        {
            "model_name": name,
            "config": config_dict(model),
            "state_dict": model.state_dict(),
            "step": 0,
        },
        path,
    )
    loaded, _ = load_checkpoint(path)
    image, tokens, mask = torch.randn(1, 3, 224, 224), torch.randn(1, 4, TEXT_DIM), torch.ones(1, 4)
    with torch.inference_mode():
        torch.testing.assert_close(
            loaded(image, tokens, mask)["pred_scores"], model(image, tokens, mask)["pred_scores"]
        )


def test_unknown_config_fields_are_refused() -> None:
    with pytest.raises(ValueError, match="no fields"):
        build_baseline("ggcnn_text", {"channel_size": 8})


def _clear_prefix(scores: np.ndarray, gap: float = 1e-3) -> np.ndarray:
    """[B,M] bool: the leading slots of each row ranked before any near-tie of scores.

    On a random-init (almost flat) map two pixels 1e-7 apart may swap, or one may count as a
    peak in one runtime and not the other, shifting every slot after it; that is rounding,
    not the model. Slots before the first near-tie must agree.
    """
    differences = np.abs(scores[:, :, None] - scores[:, None, :])  # [B,M,M]
    np.einsum("bii->bi", differences)[...] = np.inf
    isolated = differences.min(axis=-1) > gap  # [B,M]
    return np.cumprod(isolated, axis=1).astype(bool)


@pytest.mark.parametrize("name", NAMES)
def test_onnx_export_matches_eager(name: str, scene_batch: dict, tmp_path: Path) -> None:
    import onnxruntime as ort

    from export import graphs

    model = make_model(name).eval()
    # A fresh quality head gives an almost flat map whose ranking is all near-ties; a wider
    # one makes distinct peaks, as a trained model has, so there is a ranking to compare.
    torch.nn.init.normal_(model.heads.quality.weight, std=1.0)
    image = scene_batch["image"][:2]
    tokens, mask = scene_batch["text_tokens"][:2], scene_batch["text_mask"][:2]
    with torch.inference_mode():
        features = model.encode_image(image)
        feature_names = sorted(features)
        output_keys = graphs.decoder_output_keys(model.decode(features, tokens, mask))
    graphs.export_image_encoder(model, feature_names, image, tmp_path / "image_encoder.onnx")
    graphs.export_grasp_decoder(
        model, feature_names, output_keys, features, tokens, mask, tmp_path / "grasp_decoder.onnx"
    )
    encoder = ort.InferenceSession(str(tmp_path / "image_encoder.onnx"))
    decoder = ort.InferenceSession(str(tmp_path / "grasp_decoder.onnx"))
    # Other shapes than the export examples: three prompts of different lengths.
    image = scene_batch["image"][2:5]
    tokens, mask = scene_batch["text_tokens"][2:5, :7], scene_batch["text_mask"][2:5, :7]
    with torch.inference_mode():
        expected = model.decode(model.encode_image(image), tokens, mask)
    encoded = encoder.run(feature_names, {"image": image.numpy()})
    inputs = dict(zip(feature_names, encoded, strict=True))
    inputs.update(text_tokens=tokens.numpy(), text_mask=mask.numpy())
    output_names = [graphs.DECODER_OUTPUTS[key] for key in output_keys]
    produced = dict(zip(output_keys, decoder.run(output_names, inputs), strict=True))
    for key in ("pred_presence", "pred_attention"):
        np.testing.assert_allclose(produced[key], expected[key].numpy(), atol=1e-4, rtol=0)
    clear = _clear_prefix(expected["pred_scores"].numpy())
    assert clear[:, 0].sum() >= 2, "the best grasp should mostly be unambiguous"
    for key in ("pred_scores", "pred_rects"):
        np.testing.assert_allclose(
            produced[key][clear], expected[key].numpy()[clear], atol=1e-4, rtol=0
        )
