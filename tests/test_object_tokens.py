"""Object tokens: a proposal's soft object mask follows the instance embeddings, and what it
pools is its own object's features, size and centroid.

python -m pytest tests/test_object_tokens.py -q
"""

from __future__ import annotations

import torch

from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.maskgrasp import MaskGrasp
from maskgrasp.model.object_tokens import object_weights, pool_objects

STRIDE = 8


def two_objects() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 12 x 16 stride-8 map: a red 4 x 4 object on the left, a blue 2 x 6 one on the right,
    embeddings 3 apart (the push loss's separation), background with a low foreground logit."""
    height, width = 12, 16
    foreground = torch.full((1, height, width), -8.0)
    embeddings = torch.zeros(1, 2, height, width)
    colour = torch.zeros(1, 3, height, width)
    foreground[0, 2:6, 1:5] = 8.0
    embeddings[0, :, 2:6, 1:5] = torch.tensor([1.0, 0.0]).view(2, 1, 1)
    colour[0, 0, 2:6, 1:5] = 1.0
    foreground[0, 5:7, 9:15] = 8.0
    embeddings[0, :, 5:7, 9:15] = torch.tensor([1.0, 3.0]).view(2, 1, 1)
    colour[0, 2, 5:7, 9:15] = 1.0
    return foreground, embeddings, colour


def test_each_proposal_pools_its_own_object() -> None:
    foreground, embeddings, colour = two_objects()
    # Centres in input pixels: inside the red object, inside the blue one.
    centres = torch.tensor([[[3.5 * STRIDE, 4.0 * STRIDE], [12.0 * STRIDE, 6.0 * STRIDE]]])
    weights = object_weights(foreground, embeddings, centres, STRIDE)  # [1,2,H*W]
    masks = weights.view(2, 12, 16) > 0.5
    assert masks[0].sum() == 16 and masks[0, 2:6, 1:5].all()
    assert masks[1].sum() == 12 and masks[1, 5:7, 9:15].all()

    pooled = pool_objects(colour, weights)[0]  # [2,3+3]
    red, blue = pooled[0], pooled[1]
    assert red[0] > 0.99 and red[2] < 0.01
    assert blue[2] > 0.99 and blue[0] < 0.01
    # log(1 + area in cells): the 16-cell object is the larger one.
    assert torch.isclose(red[3], torch.log1p(torch.tensor(16.0)), atol=0.05)
    assert torch.isclose(blue[3], torch.log1p(torch.tensor(12.0)), atol=0.05)
    # Centroids over the map's width and height: red on the left, blue on the right and lower.
    assert torch.isclose(red[4], torch.tensor(3.0 / 16), atol=0.01)
    assert torch.isclose(blue[4], torch.tensor(12.0 / 16), atol=0.01)
    assert blue[5] > red[5]


def test_object_tokens_change_the_scores_and_train() -> None:
    torch.manual_seed(0)
    config = MaskGraspConfig(
        object_tokens=True,
        input_size=96,
        num_proposals=16,
        proposal_channels=16,
        stride4_channels=8,
        segmentation_channels=16,
        model_dim=32,
        text_dim=24,
        pretrained_backbone=False,
    )
    model = MaskGrasp(config)
    model.train()
    image, text, mask = torch.randn(2, 3, 96, 128), torch.randn(2, 5, 24), torch.ones(2, 5)
    scores = model(image, text, mask)["pred_scores"]  # [2,16]
    scores.sum().backward()
    assert model.object_tokens is not None
    gradients = [p.grad for p in model.object_tokens.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in gradients)
