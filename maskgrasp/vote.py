"""The shift vote: one picture answered by K copies of its model input, shifted by a few pixels.

The network is not shift invariant (its backbone subsamples by 32): the same pixels one input
pixel further right change the top-1 grasp on about a third of prompts, mostly between distinct
good grasps of near-equal score (docs/results.md, "Camera frames fitted"). A request that asks
for `votes` = K > 1 is answered from K copies of its input whose letterbox pads are moved by the
sub-stride offsets of SHIFTS (copy 0 is the plain input); the copies go through the image encoder
as one batch, so the cost is about K model runs.

`consensus` turns the K rankings into one: the candidates are each copy's best few grasps; a
candidate's score is the mean over copies of the best calibrated probability among that copy's
top SUPPORTERS grasps that match it by the benchmark's criterion (angle ≤ 30°, IoU > 0.25:
maskgrasp.metrics.grasp_match_matrix, all pairs in one call), a copy without such a grasp
counting 0. A grasp most copies rank high wins over one that a single copy puts first; the score
stays a probability. Numpy only (maskgrasp.pipeline uses it).

    python -m maskgrasp.vote   # the offsets of each vote count
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from maskgrasp.geometry import Letterbox, as_grasps, to_grasp_anything
from maskgrasp.metrics import grasp_match_matrix

# Input-pixel offsets (x, y) of the copies, in the order a vote of K uses the first K: a 2-pixel
# grid first, then the 1-pixel points between; all inside one stride-4 cell of the finest map.
SHIFTS = ((0, 0), (2, 0), (0, 2), (2, 2), (1, 1), (3, 1), (1, 3), (3, 3))
MAX_VOTES = len(SHIFTS)
CANDIDATES = 5  # per copy, at least; 2 x top_k for longer answers (NMS thins them), at most 16
SUPPORTERS = 16  # per copy: the grasps that can vote for a candidate

Grasps = NDArray[np.float64]


def shifted_letterboxes(box: Letterbox, votes: int) -> list[Letterbox]:
    """The letterboxes of a vote's `votes` copies; the first is `box` itself."""
    if not 1 <= votes <= MAX_VOTES:
        raise ValueError(f"votes must be between 1 and {MAX_VOTES}, got {votes}")
    return [
        dataclasses.replace(box, pad_x=box.pad_x + dx, pad_y=box.pad_y + dy)
        for dx, dy in SHIFTS[:votes]
    ]


def consensus(
    copies: list[tuple[Grasps, NDArray[np.float64]]], top_k: int = 1
) -> tuple[Grasps, NDArray[np.float64]]:
    """Rank the grasps of K copies' answers, each (grasps [N_k,5], calibrated scores [N_k]), in
    the same picture's pixels, for an answer of `top_k` grasps. Returns (grasps [C,5], vote
    scores [C]), best first; ties keep copy 0's order."""
    candidates = min(SUPPORTERS, max(CANDIDATES, 2 * top_k))
    pools, supporters, support_scores, owners = [], [], [], []
    for copy, (grasps, scores) in enumerate(copies):
        grasps, scores = as_grasps(grasps) if len(grasps) else np.zeros((0, 5)), np.asarray(scores)
        order = np.argsort(-scores, kind="stable")
        pools.append(grasps[order[:candidates]])
        supporters.append(grasps[order[:SUPPORTERS]])
        support_scores.append(scores[order[:SUPPORTERS]])
        owners.append(np.full(min(SUPPORTERS, len(order)), copy))
    pool = np.concatenate(pools) if pools else np.zeros((0, 5))
    if len(pool) == 0:
        return np.zeros((0, 5)), np.zeros(0)
    # The benchmark's criterion takes Grasp-Anything labels: both sides converted once.
    pool_labels = to_grasp_anything(pool)  # [C,5]
    voter_labels = to_grasp_anything(np.concatenate(supporters))  # [V,5]
    voter_scores = np.concatenate(support_scores)  # [V]
    voter_copy = np.concatenate(owners)  # [V]
    matched = grasp_match_matrix(pool_labels, voter_labels)  # [C,V]
    # Each candidate's best matching score in each copy (0 where none matches), averaged.
    best = np.zeros((len(pool), len(copies)))
    candidate, voter = np.nonzero(matched)
    np.maximum.at(best, (candidate, voter_copy[voter]), voter_scores[voter])
    votes = best.mean(axis=1)
    order = np.argsort(-votes, kind="stable")
    return pool[order], votes[order]


if __name__ == "__main__":
    for count in range(1, MAX_VOTES + 1):
        print(count, SHIFTS[:count])
