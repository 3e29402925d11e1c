"""ONNX export of MaskGrasp's two graphs (encode_image, decode) and parity with onnxruntime,
on square inputs and on a camera frame's wider input (the graphs take any height and width).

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

from export.graphs import DECODER_OUTPUTS, export_grasp_decoder, export_image_encoder
from export.pipeline import spatial_feature_axes
from maskgrasp.geometry import FRAME
from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.maskgrasp import MaskGrasp
from maskgrasp.model.registry import input_fit

OUTPUTS = ("pred_rects", "pred_scores", "pred_presence", "pred_attention")


def session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


# The first proposal decode, and the second with the stride-4 maps narrowed as the shipped
# recipe has them (at full width the graph is the same less one 1x1 convolution), with object
# tokens (the instance-mask pooling) and with the grasp-quality head.
@pytest.mark.parametrize(
    ("proposal_version", "stride4_channels", "object_tokens", "grasp_quality"),
    [(1, None, False, False), (2, 8, False, False), (2, 8, True, False), (2, 8, False, True)],
)
def test_encode_image_and_decode_match_onnxruntime(
    tmp_path: Path,
    proposal_version: int,
    stride4_channels: int | None,
    object_tokens: bool,
    grasp_quality: bool,
) -> None:
    torch.manual_seed(0)
    config = MaskGraspConfig(
        proposal_version=proposal_version,
        stride4_channels=stride4_channels,
        object_tokens=object_tokens,
        grasp_quality=grasp_quality,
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
    assert input_fit(model) == FRAME
    # A trained head spreads its graspability logits; random init would leave near-ties.
    nn.init.normal_(model.proposal_head.predict.weight, std=1.0)
    image = torch.randn(2, 3, 96, 96)
    text = torch.randn(2, 5, 24)
    mask = torch.ones(2, 5)
    with torch.inference_mode():
        features = model.encode_image(image)
        spatial = spatial_feature_axes(model, 96, features)
    names = sorted(features)
    assert spatial == {"proposal_map": (1, 2)}  # [B,Hf,Wf]: the attention map's grid
    features = {name: value.clone() for name, value in features.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_image_encoder(model, names, image, tmp_path / "enc.onnx", any_input_shape=True)
        export_grasp_decoder(
            model, names, list(OUTPUTS), features, text, mask, tmp_path / "dec.onnx", spatial
        )
    encoder, decoder = session(tmp_path / "enc.onnx"), session(tmp_path / "dec.onnx")

    # Other batch sizes and prompt lengths than at export time, a padded prompt, and inputs
    # of other shapes: a landscape camera frame's and a portrait one's.
    for batch, height, width in ((3, 96, 96), (2, 96, 160), (1, 128, 96)):
        image = torch.randn(batch, 3, height, width)
        text = torch.randn(batch, 9, 24)
        mask = torch.ones(batch, 9)
        mask[-1, 3:] = 0.0
        with torch.no_grad():
            expected_features = model.encode_image(image)
            expected = model.decode(expected_features, text, mask)
        got_features = encoder.run(names, {"image": image.numpy()})
        for name, got in zip(names, got_features, strict=True):
            assert np.abs(expected_features[name].numpy() - got).max() <= 1e-4, name
        inputs = dict(zip(names, got_features, strict=True))
        inputs.update({"text_tokens": text.numpy(), "text_mask": mask.numpy()})
        got = decoder.run([DECODER_OUTPUTS[key] for key in OUTPUTS], inputs)
        assert got[3].shape == (batch, height // 4, width // 4)  # attention on the input's grid
        for key, value in zip(OUTPUTS, got, strict=True):
            want = expected[key].numpy()
            assert value.shape == want.shape, key
            assert np.abs(want - value).max() <= 1e-4, key


def test_input_fit_follows_the_model_and_what_it_was_trained_on() -> None:
    """MaskGrasp takes frames as they are; trained on an imported folder (pictures fitted as
    squares) it is served as squares; a baseline only ever takes squares."""
    from maskgrasp.geometry import SQUARE
    from maskgrasp.model.registry import build_model

    maskgrasp = build_model("maskgrasp", {"pretrained_backbone": False})
    assert input_fit(maskgrasp) == FRAME
    assert input_fit(maskgrasp, {"data": {"path": ""}}) == FRAME
    assert input_fit(maskgrasp, {"data": {"path": "data/mine"}}) == SQUARE
    assert input_fit(build_model("ggcnn_text", {})) == SQUARE
