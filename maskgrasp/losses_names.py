"""Name contrast: the target's own prompt must outscore other prompts on the target's proposals.

The grasp losses (maskgrasp.losses) only ever compare proposals under one prompt: which object
and grasp a name picks. Nothing asks which name an object deserves, so a name the model never
trained on drifts to whichever known object looks closest. This term scores row b's positive
proposals under the prompts of other batch rows as well (`MaskGrasp.score_other_prompts`) and
applies a softmax cross-entropy over the prompts, own prompt first:

    own_b = logsumexp_m∈pos(b) s_b,m      other_b,r = logsumexp_m∈pos(b) s_(b-r),m
    L = mean over rows with positives of −log softmax([own_b, other_b,1..R])_0

Another prompt whose mean token embedding is nearly the same (cosine ≥ `same_prompt_cosine`,
e.g. the same name) is not a negative. Recipes turn it on with loss.name_contrast_weight and
loss.name_contrast_prompts (R).

    python -m pytest tests/test_losses.py -k name_contrast
"""

from __future__ import annotations

from typing import Any

import torch


def name_contrast_loss(
    pred_scores: torch.Tensor,
    pred_scores_other_prompts: torch.Tensor,
    positive: torch.Tensor,
    other_prompt_similarity: torch.Tensor,
    same_prompt_cosine: float = 0.95,
) -> torch.Tensor:
    """Scores [B,M] under the own prompt and [B,R,M] under others, positives [B,M] → scalar."""
    has_positive = positive.any(1)  # [B]
    if not has_positive.any():
        return pred_scores.sum() * 0.0
    own = pred_scores.masked_fill(~positive, float("-inf")).logsumexp(1)  # [B]
    other = pred_scores_other_prompts.masked_fill(~positive[:, None, :], float("-inf"))
    other = other.logsumexp(2)  # [B,R]
    negative = other_prompt_similarity < same_prompt_cosine  # [B,R]
    logits = torch.cat([own[:, None], other.masked_fill(~negative, float("-inf"))], 1)  # [B,1+R]
    rows = logits[has_positive]
    return -torch.log_softmax(rows, dim=1)[:, 0].mean()


def check_name_contrast_settings(loss: dict[str, Any]) -> None:
    """A recipe's [loss] (defaults filled in): a weight without prompts to contrast, or prompts
    without a weight, is an error: the term would be silently off, or its second decode
    computed for nothing."""
    weight, prompts = float(loss["name_contrast_weight"]), int(loss["name_contrast_prompts"])
    if (weight > 0) != (prompts > 0):
        raise ValueError(
            "loss.name_contrast_weight and loss.name_contrast_prompts go together: "
            f"got weight {weight} with {prompts} prompts"
        )
