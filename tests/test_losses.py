"""Losses on known and empty cases: triplet L_cor by hand, matching vs the metric, finiteness.

python -m pytest tests/test_losses.py -q
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from maskgrasp import geometry
from maskgrasp.losses import (
    correspondence_loss,
    grasp_loss,
    listwise_shares,
    maskgrasp_losses,
    presence_loss,
    proposal_loss,
    segmentation_loss,
)
from maskgrasp.matching import match_proposals
from maskgrasp.metrics import grasp_matches, grasp_success


def test_correspondence_loss_by_hand() -> None:
    # Two proposals in 2-D, already unit length: s = inner product.
    z_vis = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    z_seg = torch.tensor([[[0.8, 0.6], [0.6, 0.8]]])
    # S = [[0.8, 0.6], [0.6, 0.8]]; for m=0: [0.1-0.8+0.6]_+ = 0 twice; same for m=1 -> 0.
    assert correspondence_loss(z_vis, z_seg, margin=0.1).item() == 0.0
    # Margin 0.3: each of the 4 terms is 0.3 - 0.8 + 0.6 = 0.1; mean over m of the sum = 0.2.
    torch.testing.assert_close(correspondence_loss(z_vis, z_seg, margin=0.3), torch.tensor(0.2))


def test_correspondence_loss_uses_the_hardest_negative() -> None:
    z_vis = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    z_seg = torch.tensor([[[1.0, 0.0, 0.0], [0.9, 0.1, 0.0], [0.0, 0.0, 1.0]]])
    seg = F.normalize(z_seg, dim=-1)[0]
    vis = z_vis[0]
    s = vis @ seg.T
    alpha = 0.1
    expected = 0.0
    for m in range(3):
        negatives_row = [s[m, i] for i in range(3) if i != m]
        negatives_col = [s[j, m] for j in range(3) if j != m]
        expected += max(0.0, alpha - s[m, m] + max(negatives_row))
        expected += max(0.0, alpha - s[m, m] + max(negatives_col))
    expected /= 3
    torch.testing.assert_close(
        correspondence_loss(z_vis, z_seg, alpha), torch.tensor(float(expected))
    )
    # Excluding proposal 1 as a negative of 0 (same object) removes its large term.
    excluded = torch.zeros(1, 3, 3, dtype=torch.bool)
    excluded[0, 0, 1] = excluded[0, 1, 0] = True
    assert correspondence_loss(z_vis, z_seg, alpha, excluded) < correspondence_loss(
        z_vis, z_seg, alpha
    )


def test_match_proposals_agrees_with_the_success_metric() -> None:
    gt = torch.tensor([[[100.0, 80.0, 24.0, 10.0, 0.3]]])
    valid = torch.ones(1, 1, dtype=torch.bool)
    proposals = torch.tensor(
        [
            [
                [100.0, 80.0, 24.0, 10.0, 0.3],  # identical
                [102.0, 81.0, 22.0, 10.0, 0.35],  # close
                [100.0, 80.0, 24.0, 10.0, 0.3 + math.radians(40)],  # angle off by 40°
                [120.0, 80.0, 24.0, 10.0, 0.3],  # centre 20 px away
                [100.0, 80.0, 120.0, 10.0, 0.3],  # opening 5x: IoU 0.2
            ]
        ]
    )
    positive, matched = match_proposals(proposals, gt, valid)
    assert positive.tolist() == [[True, True, False, False, False]]
    assert matched[0, :2].tolist() == [0, 0]
    gt_labels = geometry.to_grasp_anything(gt[0].numpy())
    for row, is_positive in zip(proposals[0].numpy(), positive[0].tolist(), strict=True):
        assert grasp_success(geometry.to_grasp_anything(row)[0], gt_labels) == is_positive


def test_match_is_a_conservative_stand_in_for_the_metric() -> None:
    rng = np.random.default_rng(0)
    gt = np.array([[60.0, 60.0, 14.0, 6.0, 0.4]])
    jitter = rng.normal(0, 1, (400, 5)) * np.array([4.0, 4.0, 3.0, 1.5, 0.3])
    proposals = gt + jitter
    proposals[:, 2:4] = np.abs(proposals[:, 2:4]) + 1.0
    positive, _ = match_proposals(
        torch.tensor(proposals[None], dtype=torch.float32),
        torch.tensor(gt[None], dtype=torch.float32),
        torch.ones(1, 1, dtype=torch.bool),
    )
    success = np.array(
        [
            grasp_success(geometry.to_grasp_anything(p)[0], geometry.to_grasp_anything(gt))
            for p in proposals
        ]
    )
    marked = positive[0].numpy()
    assert marked.sum() > 20 and success.sum() > 20
    assert success[marked].mean() > 0.8  # what the loss calls positive mostly succeeds


def test_the_official_match_is_the_metric_and_ignores_padding() -> None:
    rng = np.random.default_rng(1)
    gt = np.array([[60.0, 60.0, 14.0, 6.0, 0.4], [90.0, 70.0, 18.0, 8.0, -1.0]])
    proposals = np.concatenate([gt[0] + rng.normal(0, 1, (150, 5)) * [4, 4, 3, 1.5, 0.3],
                                gt[1] + rng.normal(0, 1, (150, 5)) * [4, 4, 3, 1.5, 0.3]])  # fmt: skip
    proposals[:, 2:4] = np.abs(proposals[:, 2:4]) + 1.0
    padded = np.concatenate([gt, [[60.0, 60.0, 14.0, 6.0, 0.4]]])  # a padding row on grasp 0
    positive, matched = match_proposals(
        torch.tensor(proposals[None], dtype=torch.float32),
        torch.tensor(padded[None], dtype=torch.float32),
        torch.tensor([[True, True, False]]),
        rule="official",
    )
    hits = [
        grasp_matches(geometry.to_grasp_anything(p)[0], geometry.to_grasp_anything(gt))
        for p in proposals.astype(np.float32)
    ]
    assert positive[0].tolist() == [bool(h.any()) for h in hits]
    assert 50 < int(positive.sum()) < 290
    for row in np.nonzero(positive[0].numpy())[0]:
        assert hits[row][int(matched[0, row])]  # the matched grasp is one it hits
    stand_in, _ = match_proposals(
        torch.tensor(proposals[None], dtype=torch.float32),
        torch.tensor(gt[None], dtype=torch.float32),
        torch.ones(1, 2, dtype=torch.bool),
    )
    assert int(positive.sum()) > int(stand_in.sum())  # the stand-in is the stricter rule
    with pytest.raises(ValueError, match="loss.match"):
        match_proposals(torch.zeros(1, 1, 5), torch.zeros(1, 1, 5), torch.ones(1, 1), rule="iou")


def test_listwise_shares_even_or_centre_focused() -> None:
    # Target grasps along a bar centred at x = 100; three positives, one negative.
    gt = torch.tensor([[[80.0, 50.0, 20.0, 8.0, 0.0], [100.0, 50.0, 20.0, 8.0, 0.0],
                        [120.0, 50.0, 20.0, 8.0, 0.0], [0.0, 0.0, 1.0, 1.0, 0.0]]])  # fmt: skip
    valid = torch.tensor([[True, True, True, False]])  # the padding row must not move the centre
    rects = gt[:, [0, 1, 2, 0]].clone()
    rects[0, 3, 0] = 300.0
    target = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    even = listwise_shares(target, rects, gt, valid, centre_focus=0.0)
    assert torch.allclose(even, torch.tensor([[1 / 3, 1 / 3, 1 / 3, 0.0]]))
    focused = listwise_shares(target, rects, gt, valid, centre_focus=2.0)
    assert torch.isclose(focused.sum(), torch.tensor(1.0)) and focused[0, 3] == 0
    assert focused[0, 1] > focused[0, 0] and torch.isclose(focused[0, 0], focused[0, 2])
    # Positives all far from the centre still share the mass (no underflow to zeros).
    far = listwise_shares(target, rects + 1e4 * torch.tensor([1.0, 0, 0, 0, 0]), gt, valid, 2.0)
    assert torch.isclose(far.sum(), torch.tensor(1.0))
    none = listwise_shares(torch.zeros(1, 4), rects, gt, valid, centre_focus=2.0)
    assert (none == 0).all()


def test_losses_are_finite_without_ground_truth() -> None:
    batch, proposals = 2, 8
    rects = torch.rand(batch, proposals, 5) * 40 + 5
    scores = torch.randn(batch, proposals, requires_grad=True)
    empty = torch.zeros(batch, 0, 5)
    empty_valid = torch.zeros(batch, 0, dtype=torch.bool)
    positive, matched = match_proposals(rects, empty, empty_valid)
    assert not positive.any()
    result = grasp_loss(scores, rects, empty, positive, matched, stride=4, size_reference=16.0)
    assert torch.isfinite(result["loss"])
    result["loss"].backward()
    assert torch.isfinite(scores.grad).all()  # type: ignore[arg-type]
    dense = torch.randn(batch, 7, 8, 8, requires_grad=True)
    proposal = proposal_loss(dense, empty, empty_valid, stride=4, size_reference=16.0)
    assert torch.isfinite(proposal["loss"])
    foreground = torch.randn(batch, 8, 8, requires_grad=True)
    embedding = torch.randn(batch, 4, 8, 8, requires_grad=True)
    segmentation = segmentation_loss(
        foreground,
        embedding,
        torch.zeros(batch, 0, 32, 32),
        torch.zeros(batch, 0, dtype=torch.bool),
    )
    assert torch.isfinite(segmentation["loss"])
    segmentation["loss"].backward()


def test_full_loss_finite_on_an_absent_target() -> None:
    batch, proposals, size = 2, 6, 32
    outputs = {
        "pred_rects": torch.rand(batch, proposals, 5) * 20 + 4,
        "pred_scores": torch.randn(batch, proposals, requires_grad=True),
        "pred_presence": torch.randn(batch, requires_grad=True),
        "pred_dense": torch.randn(batch, 7, 8, 8, requires_grad=True),
        "z_vis": torch.randn(batch, proposals, 16, requires_grad=True),
        "z_seg": torch.randn(batch, proposals, 16, requires_grad=True),
    }
    masks = torch.zeros(batch, 1, size, size)
    masks[:, 0, 4:20, 4:20] = 1.0
    target = {
        "gt_grasps": torch.zeros(batch, 1, 5),
        "gt_grasps_valid": torch.zeros(batch, 1, dtype=torch.bool),
        "gt_present": torch.tensor([False, False]),
        "gt_all_grasps": torch.tensor([[[10.0, 10.0, 8.0, 3.0, 0.0]]]).repeat(batch, 1, 1),
        "gt_all_grasps_valid": torch.ones(batch, 1, dtype=torch.bool),
        "gt_instance_masks": masks,
        "gt_instance_masks_valid": torch.ones(batch, 1, dtype=torch.bool),
    }
    losses = maskgrasp_losses(outputs, target, stride=4, size_reference=16.0)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert outputs["pred_presence"].grad is not None
    official = maskgrasp_losses(outputs, target, 4, 16.0, weights={"match": "official"})
    assert all(torch.isfinite(v) for v in official.values())
    with pytest.raises(ValueError, match="loss.match"):
        maskgrasp_losses(outputs, target, 4, 16.0, weights={"match": "nearest"})


def test_proposal_loss_prefers_the_right_map() -> None:
    grasps = torch.tensor([[[10.0, 14.0, 8.0, 4.0, 0.5]]])
    valid = torch.ones(1, 1, dtype=torch.bool)
    good = torch.full((1, 7, 8, 8), 0.0)
    good[0, 0] = -8.0
    good[0, 0, 3, 2] = 8.0  # the cell holding the centre (x 10 -> col 2, y 14 -> row 3)
    good[0, 1, 3, 2], good[0, 2, 3, 2] = 0.0, 0.0  # offsets: centre of cell (10, 14)
    good[0, 3, 3, 2], good[0, 4, 3, 2] = math.log(0.5), math.log(0.25)
    good[0, 5, 3, 2], good[0, 6, 3, 2] = math.sin(1.0), math.cos(1.0)
    bad = torch.zeros(1, 7, 8, 8)
    good_loss = proposal_loss(good, grasps, valid, stride=4, size_reference=16.0)
    bad_loss = proposal_loss(bad, grasps, valid, stride=4, size_reference=16.0)
    assert good_loss["box"] < 0.05 < bad_loss["box"]
    assert good_loss["heat"] < bad_loss["heat"]


def test_segmentation_loss_zero_pull_push_for_separated_embeddings() -> None:
    masks = torch.zeros(1, 2, 32, 32)
    masks[0, 0, :, :16] = 1.0
    masks[0, 1, :, 16:] = 1.0
    embedding = torch.zeros(1, 2, 8, 8)
    embedding[0, 0, :, :4] = 5.0  # instance 0 at (5, 0), instance 1 at (0, 0): 5 > 2·1.5
    result = segmentation_loss(
        torch.full((1, 8, 8), 20.0), embedding, masks, torch.ones(1, 2, dtype=torch.bool)
    )
    assert result["pull"].item() == 0.0 and result["push"].item() == 0.0
    assert result["foreground"].item() < 1e-6


def test_presence_loss_known_value() -> None:
    value = presence_loss(torch.zeros(2), torch.tensor([True, False]))
    torch.testing.assert_close(value, torch.tensor(math.log(2.0)))


def test_name_contrast_prefers_the_own_prompt_and_skips_same_names() -> None:
    from maskgrasp.losses_names import name_contrast_loss

    positive = torch.tensor([[True, True, False], [False, False, False]])
    own = torch.tensor([[2.0, 1.0, 9.0], [0.0, 0.0, 0.0]])
    # Row 0 under two other prompts: the first scores its positives low, the second high.
    other = torch.tensor([[[-3.0, -3.0, 9.0], [5.0, 5.0, -9.0]], [[0.0] * 3, [0.0] * 3]])
    different = torch.tensor([[0.1, 0.2], [0.1, 0.1]])
    loss = name_contrast_loss(own, other, positive, different)
    logits = torch.tensor([[2.0, 1.0]]).logsumexp(1).item(), -3 + math.log(2), 5 + math.log(2)
    expected = -torch.log_softmax(torch.tensor(logits), 0)[0]
    assert torch.isclose(loss, expected)  # row 1 (no positives) does not count
    same_name = torch.tensor([[0.1, 0.99], [0.1, 0.1]])
    assert name_contrast_loss(own, other, positive, same_name) < 0.1 * loss
    none = torch.zeros_like(positive)
    assert name_contrast_loss(own, other, none, different) == 0


def test_a_name_contrast_weight_needs_prompts_and_the_other_way_round() -> None:
    from maskgrasp.recipe import load_recipe

    for overrides in (["loss.name_contrast_weight=0.5"], ["loss.name_contrast_prompts=4"]):
        with pytest.raises(ValueError, match="go together"):
            load_recipe(None, overrides)
    both = ["loss.name_contrast_weight=0.5", "loss.name_contrast_prompts=4"]
    assert load_recipe(None, both)["loss"]["name_contrast_prompts"] == 4


def test_a_recipe_names_a_match_rule_the_loss_knows() -> None:
    from maskgrasp.recipe import load_recipe

    assert load_recipe(None, ["loss.match=official"])["loss"]["match"] == "official"
    assert load_recipe(None)["loss"]["match"] == "stand-in"
    with pytest.raises(ValueError, match="loss.match must be one of"):
        load_recipe(None, ["loss.match=iou"])
