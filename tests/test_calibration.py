"""Calibration tests: temperature fit, ECE, AUROC and the false-grasp-rate presence threshold.

python -m pytest -q tests/test_calibration.py
"""

from __future__ import annotations

import numpy as np
import pytest

from maskgrasp.calibration import (
    calibrate,
    expected_calibration_error,
    false_grasp_threshold,
    fit_temperature,
    operating_point,
    sigmoid,
)
from maskgrasp.evaluate import Record
from maskgrasp.metrics import auroc


def test_temperature_undoes_overconfident_logits() -> None:
    rng = np.random.default_rng(0)
    true_logits = rng.normal(0, 1.5, 4000)
    labels = (rng.random(4000) < sigmoid(true_logits)).astype(float)
    overconfident = 3.0 * true_logits
    temperature = fit_temperature(overconfident, labels)
    assert temperature == pytest.approx(3.0, rel=0.15)
    before, _ = expected_calibration_error(sigmoid(overconfident), labels)
    after, _ = expected_calibration_error(sigmoid(overconfident / temperature), labels)
    assert after < before / 2


def test_auroc_extremes_and_chance() -> None:
    labels = np.array([0, 0, 1, 1], dtype=float)
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), labels) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.2, 0.1]), labels) == 0.0
    assert auroc(np.full(4, 0.5), labels) == 0.5
    assert auroc(np.array([0.5, 0.6]), np.ones(2)) is None


def test_threshold_keeps_the_false_grasp_rate_at_most_the_target() -> None:
    # Ten absent prompts at 0.05, 0.15, ..., 0.95; present ones spread over [0.3, 1].
    absent = np.linspace(0.05, 0.95, 10)
    present = np.linspace(0.3, 1.0, 30)
    probabilities = np.concatenate([absent, present])
    labels = np.concatenate([np.zeros(10), np.ones(30)])
    threshold = false_grasp_threshold(probabilities, labels, 0.10)
    # Only the 0.95 absent prompt may be answered: the lowest such threshold is just above 0.85.
    assert threshold == pytest.approx(0.86)
    point = operating_point(probabilities, labels, threshold)
    assert point["false_grasp_rate"] == pytest.approx(0.1)
    assert point["present_answered_rate"] == pytest.approx((present >= 0.86).mean())
    assert false_grasp_threshold(probabilities, labels, 0.0) == pytest.approx(0.96)
    assert false_grasp_threshold(probabilities, labels, 1.0) == pytest.approx(0.01)


def _records(rng: np.random.Generator, count: int) -> list[Record]:
    records = []
    for index in range(count):
        present = bool(rng.random() < 0.8)
        presence = rng.normal(1.5 if present else -1.5, 1.0)
        score = rng.normal(0, 2)
        success = present and bool(rng.random() < sigmoid(np.array(score / 2))[()])
        records.append(
            Record(f"s{index}", "mug", "the mug", present, success, success, score, presence)
        )
    return records


def test_calibrate_reports_operating_point_on_held_out_records() -> None:
    rng = np.random.default_rng(1)
    report = calibrate(_records(rng, 600), _records(rng, 600), max_false_grasp_rate=0.1)
    assert report["measured_on"] == "test"
    assert report["score_temperature"] == pytest.approx(2.0, rel=0.35)
    assert 0.85 < report["presence_auroc"] < 0.99
    point = report["presence_operating_point"]
    assert point["threshold"] == report["presence_threshold"]
    # Fitted on validation, measured on test: close to, not exactly, the 10% target.
    assert point["false_grasp_rate"] < 0.2 and point["present_answered_rate"] > 0.5
    assert report["ece"]["presence"]["after"] < 0.08
