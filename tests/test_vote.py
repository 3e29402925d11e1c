"""The shift vote (maskgrasp.vote): shifted copies of the input, their consensus, and a vote
through the pipeline and the service's prepare stage, on the shipped models/default and real
encoded pictures. Acceptance and refusal of `votes` by the live server: test_reliability_inputs.

    python -m pytest -q tests/test_vote.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.load import make_test_image
from maskgrasp import geometry, imageio, vote
from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions, sigmoid
from maskgrasp.pipeline_types import Frame
from service.engine import Engine
from service.metrics import ServiceMetrics
from service.parsing import GraspQuery
from service.settings import Settings

PROMPTS = ["pick up the red mug by its handle", "give me the blue box", "the green bottle"]


def test_shifted_copies_are_the_plain_input_moved_by_whole_pixels(
    default_model_dir: Path,
) -> None:
    pipeline = GraspPipeline(default_model_dir)
    picture = imageio.decode(make_test_image(640, 480, seed=3))
    frame = pipeline.prepare(picture, votes=4)
    assert frame.votes == 4 and len(frame.copies()) == 4
    plain = frame.model_input  # [3,224,320]
    margin = 8
    for (copy, box), (dx, dy) in zip(frame.shifted, vote.SHIFTS[1:4], strict=True):
        assert copy.shape == plain.shape
        assert (box.pad_x - frame.letterbox.pad_x, box.pad_y - frame.letterbox.pad_y) == (dx, dy)
        height, width = plain.shape[1:]
        moved = copy[:, margin + dy : height - margin, margin + dx : width - margin]
        same = plain[:, margin : height - margin - dy, margin : width - margin - dx]
        # The same source points, sampled through OpenCV's fixed-point warp: equal but for
        # the rounding of its interpolation weights.
        assert np.abs(moved - same).max() < 0.05
        # A grasp at a model-input point maps back to the same picture point from either copy.
        here = np.array([[150.0, 100.0, 30.0, 10.0, 0.3]])
        there = here + [[dx, dy, 0, 0, 0]]
        np.testing.assert_allclose(box.to_original(there), frame.letterbox.to_original(here))
    assert pipeline.prepare(picture).votes == 1
    with pytest.raises(ValueError, match="votes"):
        pipeline.prepare(picture, votes=vote.MAX_VOTES + 1)


def test_consensus_prefers_the_grasp_most_copies_rank_high() -> None:
    first = [100.0, 100.0, 40.0, 10.0, 0.0]
    second = [200.0, 120.0, 40.0, 10.0, 1.0]
    second_moved = [201.0, 121.0, 40.0, 10.0, 1.02]  # the same grasp by the benchmark's criterion
    copies = [
        (np.array([first, second]), np.array([0.60, 0.55])),
        (np.array([second_moved, first]), np.array([0.62, 0.40])),
        (np.array([second]), np.array([0.58])),
    ]
    grasps, scores = vote.consensus(copies, top_k=1)
    np.testing.assert_allclose(
        grasps[0], second
    )  # copy 0's order breaks its tie with the moved one
    assert scores[0] == pytest.approx((0.55 + 0.62 + 0.58) / 3)
    assert scores[-1] == pytest.approx((0.60 + 0.40 + 0.0) / 3)  # copy 2 has no such grasp
    assert np.all(np.diff(scores) <= 0)
    alone, own = vote.consensus(copies[:1])
    np.testing.assert_allclose(alone, [first, second])
    np.testing.assert_allclose(own, [0.60, 0.55])
    nothing, no_scores = vote.consensus([(np.zeros((0, 5)), np.zeros(0))] * 2)
    assert nothing.shape == (0, 5) and no_scores.shape == (0,)


def test_a_vote_answers_with_the_consensus_of_its_copies(default_model_dir: Path) -> None:
    """The voted answer equals the consensus of the copies each answered on its own (the
    same inputs in the same batch order), and a voted query batched beside a plain one gets
    the top-1 it gets alone."""
    pipeline = GraspPipeline(default_model_dir, presence_threshold=0.0)
    picture = imageio.decode(make_test_image(640, 480, seed=5))
    prompts = PROMPTS[:2]
    voted = pipeline.prepare(picture, votes=3)
    options = RequestOptions(top_k=3)
    (answers,), _ = pipeline.run([Query(voted, prompts, options)])
    copies = [Frame(copy, box, box.width, box.height) for copy, box in voted.copies()]
    separate, _ = pipeline.run(
        [Query(copy, prompts, RequestOptions(top_k=0, raw=True)) for copy in copies]
    )
    calibration = pipeline.calibration
    for index, answer in enumerate(answers):
        rankings = [copy_answers[index].raw for copy_answers in separate]
        assert all(ranking is not None for ranking in rankings)
        logits = [ranking.presence_logit for ranking in rankings if ranking is not None]
        expected = float(sigmoid(np.mean(logits) / calibration.presence_temperature))
        assert answer.presence == pytest.approx(expected, abs=1e-6)
        per_copy = []
        for ranking in rankings:
            assert ranking is not None
            grasps = ranking.rects.copy()
            grasps[:, 4] = geometry.wrap_angle(grasps[:, 4])
            inside = geometry.centres_inside(grasps, 640, 480)
            scores = sigmoid(ranking.score_logits[inside] / calibration.score_temperature)
            per_copy.append((grasps[inside], scores))
        grasps, scores = vote.consensus(per_copy, options.top_k)
        kept = geometry.rotated_nms(grasps, scores, options.nms_iou, max_keep=options.top_k)
        assert len(answer.grasps) == options.top_k
        np.testing.assert_allclose(answer.grasps, grasps[kept], atol=1e-4)
        np.testing.assert_allclose(answer.scores, scores[kept], atol=1e-5)
        assert np.all(np.diff(answer.scores) <= 0)

    other = pipeline.prepare(imageio.decode(make_test_image(416, 416, seed=6)))
    together, _ = pipeline.run([Query(other, PROMPTS[2:], options), Query(voted, prompts, options)])
    for one, alone in zip(together[1], answers, strict=True):
        np.testing.assert_allclose(one.grasps[0], alone.grasps[0], atol=1e-3)


def test_the_service_prepares_the_votes_a_request_asks_for(default_model_dir: Path) -> None:
    engine = Engine(
        Settings(model_dir=default_model_dir, warmup_runs=1, intra_op_threads=1),
        ServiceMetrics(),
    )
    engine.load()
    assert engine.ready, engine.reason
    try:
        image = make_test_image(640, 480, seed=7)
        for votes in (1, 4):
            query = GraspQuery(image, PROMPTS[:1], multi=False, top_k=2, votes=votes)
            assert engine.prepare(query).query.frame.votes == votes
    finally:
        engine.shutdown()
