"""The service's inference path on image bytes, for the benchmarks that send pictures to it.

`ServedModel(folder).answer(image_bytes, prompts)` is one request to maskgrasp.pipeline, the
pipeline the service runs: decode (maskgrasp.imageio) → preprocess → text embeddings (cached
under the service's prompt normalisation) → image encoder and grasp decoder → postprocess with
the service's defaults (inside-image filter, rotated NMS). It returns the top-1 grasp in pixels
of the picture sent. The presence gate is left open (a prompt the model calls absent still has
its best grasp) and `found` says what the service would answer at the shipped threshold.

Used by bench.sampling and bench.realframes; ``python -m bench.served MODEL IMAGE PROMPT...``
prints one answer.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions
from service.text_cache import normalise_prompt


@dataclass
class Answer:
    prompt: str
    top1: NDArray[np.float64] | None  # (5,) our grasp convention, pixels of the picture sent
    score: float | None  # calibrated probability of the top-1
    presence: float  # calibrated probability that the target is in the picture
    found: bool  # presence ≥ the shipped threshold: what the service answers


class PromptCache:
    """Text embeddings keyed as the service keys them (so "The cup " and "the cup" share one)."""

    def __init__(self) -> None:
        self.entries: dict[str, NDArray[np.float32]] = {}

    def key(self, prompt: str) -> str:
        return normalise_prompt(prompt)

    def get(self, key: str) -> NDArray[np.float32] | None:
        return self.entries.get(key)

    def put(self, key: str, embedding: NDArray[np.float32]) -> None:
        self.entries[key] = embedding


class ServedModel:
    def __init__(self, folder: str | Path) -> None:
        # Threshold 0 opens the gate; the card's threshold decides `found` below.
        self.pipeline = GraspPipeline(folder, presence_threshold=0.0)
        self.presence_threshold = float(self.pipeline.card.calibration.presence_threshold)
        self.cache = PromptCache()

    def describe(self) -> str:
        """Which model this is, as its card says: name, version, graph precisions."""
        card = self.pipeline.card
        document = card.document
        # export/image_int8.py records an int8 image encoder under "image_encoder".
        image, text = document.get("image_encoder") or {}, document.get("text") or {}
        return (
            f"{card.name} {card.version} (image encoder {image.get('precision', 'fp32')}, "
            f"text encoder {text.get('precision', 'fp32')})"
        )

    def answer(self, image_bytes: bytes, prompts: Sequence[str], votes: int = 1) -> list[Answer]:
        """Each prompt's top-1 (the service's answer with top_k 1, `votes` as a request's)."""
        frame = self.pipeline.frame_from_bytes(image_bytes, votes=votes)
        query = Query(frame, list(prompts), RequestOptions(top_k=1))
        [results], _ = self.pipeline.run([query], self.cache)
        answers = []
        for result in results:
            has_grasp = len(result.grasps) > 0
            answers.append(
                Answer(
                    prompt=result.prompt,
                    top1=result.grasps[0].copy() if has_grasp else None,
                    score=float(result.scores[0]) if has_grasp else None,
                    presence=result.presence,
                    found=result.presence >= self.presence_threshold,
                )
            )
        return answers


if __name__ == "__main__":
    if len(sys.argv) < 4:
        print(__doc__)
        sys.exit(2)
    served = ServedModel(sys.argv[1])
    for answer in served.answer(Path(sys.argv[2]).read_bytes(), sys.argv[3:]):
        print(answer)
