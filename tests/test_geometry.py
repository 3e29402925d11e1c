"""Grasp geometry and the success metric on hand-built cases (numpy; OpenCV as an independent
reference for rectangle intersections)."""

import math

import cv2
import numpy as np
import pytest

from maskgrasp import geometry
from maskgrasp.metrics import (
    bootstrap_interval,
    grasp_iou,
    grasp_match_matrix,
    grasp_matches,
    grasp_success,
    harmonic_mean,
    top_k_success,
)


def test_grasp_anything_round_trip_and_sign_flip() -> None:
    labels = np.array([[0.9, 120.0, 80.0, 40.0, 12.0, 30.0], [1.0, 10.0, 20.0, 5.0, 3.0, -60.0]])
    ours = geometry.from_grasp_anything(labels)
    assert ours[0, 4] == pytest.approx(-math.radians(30.0))
    assert ours[1, 4] == pytest.approx(math.radians(60.0))
    back = geometry.to_grasp_anything(ours, quality=labels[:, 0])
    np.testing.assert_allclose(back, labels, atol=1e-12)


def test_positive_angle_turns_counter_clockwise_as_displayed() -> None:
    # Closing axis at +90°: pointing to the top of the picture, i.e. towards -y.
    corner_points = geometry.corners([50.0, 50.0, 20.0, 4.0, math.pi / 4])[0]
    closing = corner_points[1] - corner_points[0]
    assert closing[0] > 0 and closing[1] < 0


def test_angle_wrap_around() -> None:
    assert geometry.wrap_angle(math.pi / 2) == pytest.approx(-math.pi / 2)
    assert geometry.angle_difference(math.radians(89), math.radians(-89)) == pytest.approx(
        math.radians(2)
    )
    gt = [[100.0, 100.0, 40.0, 20.0, 89.0]]
    assert grasp_success([100.0, 100.0, 40.0, 20.0, -89.0], gt)
    assert grasp_success([100.0, 100.0, 40.0, 20.0, 269.0], gt)


def test_thirty_degree_boundary_is_inclusive() -> None:
    gt = [[100.0, 100.0, 40.0, 10.0, 0.0]]
    assert grasp_success([100.0, 100.0, 40.0, 10.0, 30.0], gt)
    assert grasp_success([100.0, 100.0, 40.0, 10.0, -30.0], gt)
    assert not grasp_success([100.0, 100.0, 40.0, 10.0, 30.5], gt)


def test_iou_boundary_is_strict() -> None:
    # Same 50x20 rectangles shifted by 30 px along the opening: overlap 20x20, IoU = 400/1600.
    gt = [[100.0, 100.0, 50.0, 20.0, 0.0]]
    assert grasp_iou([130.0, 100.0, 50.0, 20.0, 0.0], gt)[0] == pytest.approx(0.25, abs=1e-12)
    assert not grasp_success([130.0, 100.0, 50.0, 20.0, 0.0], gt)
    assert grasp_success([129.9, 100.0, 50.0, 20.0, 0.0], gt)


def test_rotated_iou_of_square_and_its_diagonal_turn() -> None:
    square = [0.0, 0.0, 10.0, 10.0, 0.0]
    turned = [0.0, 0.0, 10.0, 10.0, math.pi / 4]
    assert geometry.rotated_iou(square, [turned])[0] == pytest.approx(math.sqrt(2) / 2, rel=1e-9)
    assert geometry.rotated_iou(square, [[100.0, 0.0, 10.0, 10.0, 0.0]])[0] == 0.0


def test_success_needs_one_matching_gt_and_top_k() -> None:
    gts = [[10.0, 10.0, 20.0, 10.0, 0.0], [200.0, 200.0, 20.0, 10.0, 45.0]]
    assert grasp_success([200.0, 200.0, 20.0, 10.0, 50.0], gts)
    assert not grasp_success([300.0, 300.0, 20.0, 10.0, 50.0], gts)
    assert not grasp_success([10.0, 10.0, 20.0, 10.0, 0.0], np.zeros((0, 5)))
    ranked = [[300.0, 300.0, 20.0, 10.0, 0.0], [10.0, 10.0, 20.0, 10.0, 5.0]]
    assert not top_k_success(ranked, gts, k=1)
    assert top_k_success(ranked, gts, k=2)


def test_rotated_nms_keeps_distinct_grasps() -> None:
    grasps = [
        [50.0, 50.0, 30.0, 10.0, 0.0],
        [51.0, 50.0, 30.0, 10.0, 0.0],
        [150.0, 50.0, 30.0, 10.0, 0.0],
        [50.0, 50.0, 30.0, 10.0, math.pi / 2],
    ]
    kept = geometry.rotated_nms(grasps, [0.9, 0.95, 0.5, 0.4], iou_threshold=0.3)
    assert kept.tolist() == [1, 2, 3]
    assert geometry.rotated_nms(grasps, [0.9, 0.95, 0.5, 0.4], max_keep=1).tolist() == [1]


def test_rotated_nms_equals_greedy_rotated_iou() -> None:
    """NMS reads one IoU matrix of the best few grasps; it must keep exactly what a greedy loop
    over rotated_iou keeps (the service's answers may not change with the speed-up)."""
    rng = np.random.default_rng(3)
    for trial in range(200):
        count = int(rng.integers(1, 70))
        grasps = np.stack(
            [
                rng.uniform(0, 80, count),
                rng.uniform(0, 80, count),
                rng.uniform(1, 50, count),
                rng.uniform(1, 25, count),
                rng.uniform(-2, 2, count),
            ],
            axis=1,
        )
        scores = rng.random(count).round(1)  # ties, broken by index
        threshold = (0.1, 0.3, 0.5)[trial % 3]
        expected: list[int] = []
        for index in np.argsort(-scores, kind="stable").tolist():
            if all(
                geometry.rotated_iou(grasps[kept], grasps[index][None])[0] <= threshold
                for kept in expected
            ):
                expected.append(index)
        kept = geometry.rotated_nms(grasps, scores, iou_threshold=threshold)
        assert kept.tolist() == expected
        # A capped NMS keeps the same first grasps (it looks only at the best few it needs).
        for cap in (2, 3, 5):
            capped = geometry.rotated_nms(grasps, scores, iou_threshold=threshold, max_keep=cap)
            assert capped.tolist() == expected[:cap]
        np.testing.assert_array_equal(geometry.corners(grasps)[:1], geometry.corners(grasps[:1]))


def test_letterbox_round_trip_keeps_angles() -> None:
    box = geometry.Letterbox.fit(640, 480, 224)
    assert box.scale == pytest.approx(0.35)
    assert box.pad_x == 0 and box.pad_y == 28
    grasps = np.array([[320.0, 240.0, 60.0, 20.0, 0.3], [0.0, 0.0, 10.0, 5.0, -1.2]])
    model_side = box.to_model(grasps)
    assert model_side[0, :2].tolist() == pytest.approx([112.0, 112.0])
    np.testing.assert_allclose(model_side[:, 4], grasps[:, 4])
    np.testing.assert_allclose(box.to_original(model_side), grasps, atol=1e-9)
    strip = geometry.Letterbox.fit(9000, 10, 224)
    assert strip.scaled_size == (224, 1)


def test_frame_fit_keeps_the_square_scale_of_a_camera_frame() -> None:
    """FRAME: the shorter side at S, the input as wide as the frame needs (multiples of 32,
    S to 2S); a square picture gets exactly the square letterbox."""
    frame = geometry.Letterbox.fit(640, 480, 224, geometry.FRAME)
    assert frame.scale == pytest.approx(224 / 480)
    assert (frame.input_width, frame.input_height) == (320, 224)
    assert frame.scaled_size == (299, 224) and (frame.pad_x, frame.pad_y) == (10, 0)
    grasps = np.array([[320.0, 240.0, 60.0, 20.0, 0.3]])
    np.testing.assert_allclose(frame.to_original(frame.to_model(grasps)), grasps, atol=1e-9)
    assert frame.to_model(grasps)[0, :2].tolist() == pytest.approx([10 + 320 * 224 / 480, 112])
    portrait = geometry.Letterbox.fit(480, 640, 224, geometry.FRAME)
    assert (portrait.input_width, portrait.input_height) == (224, 320)
    assert geometry.Letterbox.fit(416, 416, 224, geometry.FRAME) == geometry.Letterbox.fit(
        416, 416, 224
    )
    wide = geometry.Letterbox.fit(1920, 1080, 224, geometry.FRAME)
    assert (wide.input_width, wide.input_height) == (416, 224)
    strip = geometry.Letterbox.fit(9000, 10, 224, geometry.FRAME)  # capped at 2S, padded to S
    assert (strip.input_width, strip.input_height) == (448, 224)
    assert strip.scaled_size[0] == 448
    with pytest.raises(ValueError, match="multiple of 32"):
        geometry.Letterbox.fit(640, 480, 100, geometry.FRAME)
    with pytest.raises(ValueError, match="resize must be"):
        geometry.Letterbox.fit(640, 480, 224, "stretch")


def test_gripper_limits_and_statistics() -> None:
    keep = geometry.within_gripper_limits([10.0, 50.0, 30.0], [5.0, 5.0, 1.0], 40.0, 2.0)
    assert keep.tolist() == [True, False, False]
    assert harmonic_mean(0.8, 0.4) == pytest.approx(2 * 0.32 / 1.2)
    low, high = bootstrap_interval([1] * 80 + [0] * 20)
    assert low < 0.8 < high and high - low < 0.2


def random_grasps(rng: np.random.Generator, count: int, spread: float = 40.0) -> np.ndarray:
    return np.stack(
        [
            rng.uniform(0, spread, count),
            rng.uniform(0, spread, count),
            rng.uniform(0.5, 30, count),
            rng.uniform(0.5, 30, count),
            rng.uniform(-math.pi, math.pi, count),
        ],
        axis=1,
    )


def opencv_iou(first: np.ndarray, second: np.ndarray) -> float:
    """IoU by OpenCV's own rotated-rectangle intersection (an independent implementation)."""
    rectangles = [
        ((float(x), float(y)), (float(w), float(h)), -math.degrees(float(a)))
        for x, y, w, h, a in (first, second)
    ]
    status, region = cv2.rotatedRectangleIntersection(*rectangles)
    if status == cv2.INTERSECT_NONE or region is None or len(region) < 3:
        return 0.0
    intersection = cv2.contourArea(cv2.convexHull(region.astype(np.float32)))
    union = first[2] * first[3] + second[2] * second[3] - intersection
    return float(intersection / union)


def test_rotated_iou_pairs_agree_with_opencv() -> None:
    """The vectorised clip against OpenCV on 2,000 random pairs (OpenCV works in float32),
    and exactly on shared edges, containment and coincidence."""
    rng = np.random.default_rng(7)
    first, second = random_grasps(rng, 2000), random_grasps(rng, 2000)
    ours = geometry.rotated_iou_pairs(first, second)
    reference = np.array([opencv_iou(a, b) for a, b in zip(first, second, strict=True)])
    assert (reference > 0).sum() > 500  # most pairs overlap, some do not
    np.testing.assert_allclose(ours, reference, atol=1e-3)  # float32 on thin slivers
    assert np.median(np.abs(ours - reference)) < 1e-6
    square = [0.0, 0.0, 2.0, 2.0, 0.0]
    cases = {
        "same": ([10.0, 10.0, 5.0, 3.0, 0.3], [10.0, 10.0, 5.0, 3.0, 0.3], 1.0),
        "half": (square, [1.0, 0.0, 2.0, 2.0, 0.0], 1 / 3),
        "touching": (square, [2.0, 0.0, 2.0, 2.0, 0.0], 0.0),
        "inside": ([0.0, 0.0, 4.0, 4.0, 0.0], [0.0, 0.0, 2.0, 2.0, 0.5], 0.25),
        "crossed": ([0.0, 0.0, 4.0, 2.0, 0.0], [0.0, 0.0, 4.0, 2.0, math.pi / 2], 1 / 3),
        "reversed": (square, [0.0, 0.0, 2.0, 2.0, math.pi], 1.0),
    }
    for name, (a, b, expected) in cases.items():
        assert geometry.rotated_iou_pairs([a], [b])[0] == pytest.approx(expected, abs=1e-12), name
    assert geometry.rotated_iou_matrix(first[:7], second[:5]) == pytest.approx(
        np.stack([geometry.rotated_iou(row, second[:5]) for row in first[:7]])
    )
    assert geometry.rotated_iou_matrix(first[:0], second[:5]).shape == (0, 5)


def test_the_match_matrix_is_each_prediction_matched_alone() -> None:
    rng = np.random.default_rng(11)
    predictions = geometry.to_grasp_anything(random_grasps(rng, 30, spread=20.0))
    truths = geometry.to_grasp_anything(random_grasps(rng, 40, spread=20.0))
    matrix = grasp_match_matrix(predictions, truths)
    assert matrix.shape == (30, 40) and matrix.any()
    for row, prediction in zip(matrix, predictions, strict=True):
        np.testing.assert_array_equal(row, grasp_matches(prediction, truths))
    assert grasp_match_matrix(predictions, np.zeros((0, 5))).shape == (30, 0)
