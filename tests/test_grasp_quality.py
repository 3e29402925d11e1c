"""The prompt-free grasp-quality head (maskgrasp/model/grasp_quality.py) and its loss: labels
come from every object's grasps, the score is the scorer's logit + log σ(q), the loss trains
the head, and a recipe cannot weight a head its model lacks.

    python -m pytest tests/test_grasp_quality.py -q
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from maskgrasp.losses import maskgrasp_losses, quality_loss
from maskgrasp.model.maskgrasp import MaskGrasp
from maskgrasp.recipe import load_recipe
from tests.test_model_forward import small_config

# Two objects' grasps (x, y, w, h, angle); the prompt's target is the first one only.
TARGET_GRASP = [20.0, 20.0, 10.0, 4.0, 0.0]
OTHER_GRASP = [50.0, 40.0, 12.0, 4.0, 1.0]


def test_quality_labels_are_every_objects_grasps_not_only_the_targets() -> None:
    rects = torch.tensor([[TARGET_GRASP, OTHER_GRASP, [80.0, 80.0, 10.0, 4.0, 0.0]]])
    grasps = torch.tensor([[TARGET_GRASP, OTHER_GRASP]])
    logits = torch.tensor([[2.0, -1.0, 0.5]])

    def bce(labels: list[float]) -> float:
        return F.binary_cross_entropy_with_logits(
            logits, torch.tensor([labels], dtype=torch.float32)
        ).item()

    # good, good, bad: the other object's grasp counts although the prompt does not name it
    both = torch.ones(1, 2, dtype=torch.bool)
    assert quality_loss(logits, rects, grasps, both).item() == pytest.approx(bce([1, 1, 0]))
    # a padded grasp is no grasp: the second proposal becomes a bad one
    padded = torch.tensor([[True, False]])
    assert quality_loss(logits, rects, grasps, padded).item() == pytest.approx(bce([1, 0, 0]))


def small_model(grasp_quality: bool, detached: bool = False) -> MaskGrasp:
    torch.manual_seed(0)
    config = small_config(
        num_proposals=12, grasp_quality=grasp_quality, grasp_quality_detached=detached
    )
    return MaskGrasp(config)


def test_score_is_the_scorers_logit_plus_log_sigmoid_quality() -> None:
    with_head, without = small_model(True).eval(), small_model(False).eval()
    missing, unexpected = without.load_state_dict(with_head.state_dict(), strict=False)
    assert not missing and all(key.startswith("grasp_quality.") for key in unexpected)
    image, text, mask = torch.randn(2, 3, 64, 64), torch.randn(2, 5, 24), torch.ones(2, 5)
    with torch.inference_mode():
        features = with_head.encode_image(image)
        scorer_only = without.decode(features, text, mask)["pred_scores"]
        outputs = with_head.decode_with_extras(features, text, mask)
    quality = outputs["pred_quality"]
    assert quality.shape == scorer_only.shape
    torch.testing.assert_close(
        outputs["pred_scores"], scorer_only + torch.nn.functional.logsigmoid(quality)
    )
    # prompt-free: another prompt leaves the quality as it was
    with torch.inference_mode():
        other = with_head.decode_with_extras(features, torch.randn(2, 7, 24), torch.ones(2, 7))
    torch.testing.assert_close(other["pred_quality"], quality)


def test_the_quality_weight_trains_the_head_and_only_with_the_head() -> None:
    model = small_model(True).train()
    image, text, mask = torch.randn(2, 3, 64, 64), torch.randn(2, 5, 24), torch.ones(2, 5)
    outputs = model(image, text, mask)
    rects = outputs["pred_rects"].detach()
    batch = {
        "gt_grasps": rects[:, :1].clone(),
        "gt_grasps_valid": torch.ones(2, 1, dtype=torch.bool),
        "gt_present": torch.tensor([True, True]),
        "gt_all_grasps": rects[:, :3].clone(),
        "gt_all_grasps_valid": torch.ones(2, 3, dtype=torch.bool),
        "gt_instance_masks": torch.ones(2, 1, 64, 64),
        "gt_instance_masks_valid": torch.ones(2, 1, dtype=torch.bool),
    }
    off = maskgrasp_losses(outputs, batch, 4, 16.0)
    assert "quality" not in off
    on = maskgrasp_losses(outputs, batch, 4, 16.0, weights={"quality_weight": 0.5})
    assert on["loss"].item() == pytest.approx(off["loss"].item() + 0.5 * on["quality"].item())
    model.zero_grad()
    on["quality"].backward()
    head = model.grasp_quality
    assert head is not None and head.mlp[0].weight.grad is not None
    assert head.mlp[0].weight.grad.abs().sum() > 0
    assert model.scoring_head.score[0].weight.grad is None  # the prompt plays no part


def test_a_detached_head_leaves_the_shared_tokens_to_the_scorer() -> None:
    image, text, mask = torch.randn(2, 3, 64, 64), torch.randn(2, 5, 24), torch.ones(2, 5)
    for detached in (False, True):
        model = small_model(True, detached).train()
        quality = model(image, text, mask)["pred_quality"]
        quality.square().mean().backward()
        head = model.grasp_quality
        assert head is not None and head.mlp[0].weight.grad is not None
        reached = model.roi_projection.weight.grad
        assert (reached is None or not reached.any()) == detached


def test_a_recipe_cannot_weight_a_quality_head_its_model_lacks() -> None:
    with pytest.raises(ValueError, match="grasp_quality"):
        load_recipe(None, ["loss.quality_weight=0.5"])
    recipe = load_recipe(None, ["loss.quality_weight=0.5", "model.config.grasp_quality=true"])
    assert recipe["loss"]["quality_weight"] == 0.5
    assert load_recipe(None)["loss"]["quality_weight"] == 0.0
