"""The two ways a model is run for evaluation, behind one `Predictor` protocol: a training
checkpoint in PyTorch, fed exactly as in training (`CheckpointPredictor`), or an exported folder
through maskgrasp.pipeline, preprocessed as served (`ExportedPredictor`, the raw ranking).

maskgrasp.evaluate, maskgrasp.calibration and the bench scripts score what `predict` returns:
per sample the proposals' rectangles in original-image pixels, their score logits and the
presence logit.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from maskgrasp import geometry


class Predictor(Protocol):
    def predict(self, raws: list[Any]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Raw samples -> per sample (rects [M,5] original pixels, score logits [M], presence)."""
        ...


class CheckpointPredictor:
    """A training checkpoint run in PyTorch, fed exactly as in training (make_item): its own fit,
    and the prefilter it trained with unless `antialias` says the one it is to be served with."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu", antialias: float | None = None):
        import torch

        from maskgrasp.model.registry import input_antialias, input_fit, load_checkpoint
        from maskgrasp.text import TextEncoder

        self.torch = torch
        loaded: tuple[Any, dict[str, Any]] = load_checkpoint(checkpoint, map_location=device)
        self.model, state = loaded
        self.device = torch.device(device)
        self.model.to(self.device)
        text = state.get("text_encoder") or {}
        path = text.get("path") if isinstance(text, dict) else None
        self.text = TextEncoder(
            path if path and Path(path).is_dir() else None,
            max_tokens=int(text.get("max_tokens", 32)) if isinstance(text, dict) else 32,
            device=device,
        )
        self.input_size = int(self.model.config.input_size)
        # The fit it is exported with (the card's preprocess.resize), so that a checkpoint is
        # scored on the inputs its exported folder is served.
        self.resize = input_fit(self.model, state.get("recipe"))
        self.antialias = input_antialias(state.get("recipe")) if antialias is None else antialias

    def predict(self, raws: list[Any]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        from maskgrasp.data.items import make_item

        torch = self.torch
        # Pictures of one input shape run together (a frame fit makes shapes differ).
        boxes = [
            geometry.Letterbox.fit(
                raw.image.shape[1], raw.image.shape[0], self.input_size, self.resize
            )
            for raw in raws
        ]
        by_shape: dict[tuple[int, int], list[int]] = {}
        for row, box in enumerate(boxes):
            by_shape.setdefault((box.input_height, box.input_width), []).append(row)
        answers: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        for rows in by_shape.values():
            items = [
                make_item(raws[row], self.input_size, resize=self.resize, antialias=self.antialias)
                for row in rows
            ]
            images = torch.stack([item["image"] for item in items]).to(self.device)
            tokens, mask = self.text.encode([item["prompt"] for item in items])
            with torch.inference_mode():
                outputs = self.model.decode(
                    self.model.encode_image(images), tokens.to(self.device), mask.to(self.device)
                )
            for index, row in enumerate(rows):
                rects = boxes[row].to_original(outputs["pred_rects"][index].double().cpu().numpy())
                scores = outputs["pred_scores"][index].double().cpu().numpy()
                answers[row] = (rects, scores, float(outputs["pred_presence"][index]))
        return [answers[row] for row in range(len(raws))]


class ExportedPredictor:
    """An exported model folder run through maskgrasp.pipeline, preprocessed as served.

    The pipeline returns the raw ranking (every proposal, before the service's outside-image
    filter, gripper limits and NMS) by the `raw` request option; frames are batched.
    """

    def __init__(self, folder: str | Path):
        from maskgrasp.pipeline import GraspPipeline

        self.pipeline = GraspPipeline(folder)

    def predict(self, raws: list[Any]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        from maskgrasp.pipeline import Query, RequestOptions

        options = RequestOptions(top_k=0, raw=True)
        queries = [Query(self.pipeline.prepare(raw.image), [raw.prompt], options) for raw in raws]
        answers, _ = self.pipeline.run(queries)
        results = []
        for (result,) in answers:
            assert result.raw is not None
            results.append((result.raw.rects, result.raw.score_logits, result.raw.presence_logit))
        return results


def add_antialias_argument(parser: argparse.ArgumentParser) -> None:
    """`--antialias C`: feed a checkpoint with the prefilter its export is to be served with."""
    parser.add_argument(
        "--antialias",
        type=float,
        help="checkpoint only: prefilter strength (maskgrasp.preprocess.prefilter; "
        "default: the one it trained with, data.antialias)",
    )


def build_predictor(
    checkpoint: str | None, model: str | None, device: str = "cpu", antialias: float | None = None
) -> tuple[Predictor, dict[str, float]]:
    """The predictor and its calibration (card's for an exported model, defaults otherwise).

    `antialias` feeds a checkpoint with that prefilter (None: its training's); an exported
    model is fed as its card says, so asking for one there is an error."""
    from maskgrasp.card import Calibration

    if model:
        if antialias is not None:
            raise ValueError("--antialias is for checkpoints: an exported model follows its card")
        exported = ExportedPredictor(model)
        return exported, exported.pipeline.calibration.to_dict()
    assert checkpoint is not None
    return CheckpointPredictor(checkpoint, device, antialias), Calibration().to_dict()
