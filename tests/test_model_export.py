"""ONNX export of MaskGrasp's two graphs (encode_image, decode) and parity with onnxruntime.

python -m pytest tests/test_model_export.py -q
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from torch import nn

from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.maskgrasp import MaskGrasp

FEATURES = ("vision_tokens", "proposal_rects", "segmentation_tokens")
OUTPUTS = ("pred_rects", "pred_scores", "pred_presence", "pred_attention")


class ImageEncoder(nn.Module):
    def __init__(self, model: MaskGrasp):
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        features = self.model.encode_image(image)
        return tuple(features[name] for name in FEATURES)


class GraspDecoder(nn.Module):
    def __init__(self, model: MaskGrasp):
        super().__init__()
        self.model = model

    def forward(
        self,
        vision_tokens: torch.Tensor,
        proposal_rects: torch.Tensor,
        segmentation_tokens: torch.Tensor,
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        features = {
            "vision_tokens": vision_tokens,
            "proposal_rects": proposal_rects,
            "segmentation_tokens": segmentation_tokens,
        }
        outputs = self.model.decode(features, text_tokens, text_mask)
        return tuple(outputs[name] for name in OUTPUTS)


def session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


@pytest.mark.parametrize(("proposal_version", "stride4_channels"), [(1, None), (2, None), (2, 8)])
def test_encode_image_and_decode_match_onnxruntime(
    tmp_path: Path, proposal_version: int, stride4_channels: int | None
) -> None:
    torch.manual_seed(0)
    config = MaskGraspConfig(
        proposal_version=proposal_version,
        stride4_channels=stride4_channels,
        input_size=96,
        num_proposals=24,
        proposal_channels=16,
        segmentation_channels=16,
        model_dim=32,
        num_heads=4,
        text_dim=24,
        pretrained_backbone=False,
    )
    model = MaskGrasp(config).eval()
    # A trained head spreads its graspability logits; random init would leave near-ties.
    nn.init.normal_(model.proposal_head.predict.weight, std=1.0)
    batch = torch.export.Dim("batch", min=1, max=64)
    tokens_dim = torch.export.Dim("tokens", min=1, max=128)
    image = torch.randn(2, 3, 96, 96)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            ImageEncoder(model).eval(),
            (image,),
            str(tmp_path / "enc.onnx"),
            dynamo=True,
            input_names=["image"],
            output_names=list(FEATURES),
            dynamic_shapes={"image": {0: batch}},
        )
        with torch.no_grad():
            features = ImageEncoder(model)(image)
        text = torch.randn(2, 5, 24)
        mask = torch.ones(2, 5)
        names = [*FEATURES, "text_tokens", "text_mask"]
        shapes = {name: {0: batch} for name in FEATURES}
        shapes.update(
            {"text_tokens": {0: batch, 1: tokens_dim}, "text_mask": {0: batch, 1: tokens_dim}}
        )
        torch.onnx.export(
            GraspDecoder(model).eval(),
            (*features, text, mask),
            str(tmp_path / "dec.onnx"),
            dynamo=True,
            input_names=names,
            output_names=["rects", "scores", "presence", "attention"],
            dynamic_shapes=shapes,
        )
    encoder, decoder = session(tmp_path / "enc.onnx"), session(tmp_path / "dec.onnx")

    # Other batch size and prompt length than at export time, with a padded prompt.
    image = torch.randn(3, 3, 96, 96)
    text = torch.randn(3, 9, 24)
    mask = torch.ones(3, 9)
    mask[1, 3:] = 0.0
    with torch.no_grad():
        expected_features = ImageEncoder(model)(image)
        expected = GraspDecoder(model)(*expected_features, text, mask)
    got_features = encoder.run(list(FEATURES), {"image": image.numpy()})
    for name, want, got in zip(FEATURES, expected_features, got_features, strict=True):
        assert np.abs(want.numpy() - got).max() <= 1e-4, name
    inputs = dict(zip(FEATURES, got_features, strict=True))
    inputs.update({"text_tokens": text.numpy(), "text_mask": mask.numpy()})
    got = decoder.run(["rects", "scores", "presence", "attention"], inputs)
    for name, want, value in zip(OUTPUTS, expected, got, strict=True):
        assert value.shape == tuple(want.shape), name
        assert np.abs(want.numpy() - value).max() <= 1e-4, name
