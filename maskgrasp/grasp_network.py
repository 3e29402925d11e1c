"""The two grasp graphs of an exported model run together: image encoder, then grasp decoder.

`GraspNetwork.run` takes B model inputs and each one's number of prompt rows: the encoder runs
once per input shape on the stacked frames (camera frames of different aspect ratios cannot be
stacked), its features are repeated per row, and the decoder runs once on all rows. Used by
maskgrasp.pipeline (the one inference pipeline) and bench.compare_speed (a graph pair without a
card); `open_session` opens any graph of a model folder through maskgrasp.sessions.

    from maskgrasp.grasp_network import GraspNetwork
    outputs = GraspNetwork(encoder, decoder).run(images, [2], tokens, mask)   # [2,...] each
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from maskgrasp.card import ModelFolderError
from maskgrasp.pipeline_types import FloatArray
from maskgrasp.sessions import SessionSettings, create_session


class GraspNetwork:
    """The two grasp graphs: image encoder (batched over frames), grasp decoder (over rows)."""

    def __init__(
        self,
        encoder_path: Path,
        decoder_path: Path,
        sessions: SessionSettings | None = None,
    ) -> None:
        self.image_encoder = open_session(encoder_path, sessions)
        self.grasp_decoder = open_session(decoder_path, sessions)
        self.feature_names = [value.name for value in self.image_encoder.get_outputs()]
        self.output_names = [value.name for value in self.grasp_decoder.get_outputs()]

    def run(
        self,
        images: Sequence[FloatArray] | FloatArray,
        prompts_per_image: Sequence[int],
        tokens: FloatArray,
        mask: FloatArray,
    ) -> dict[str, FloatArray]:
        """images: B frames [3,Hi,Wi] (or one [B,3,Hi,Wi] array); tokens [R,K,D] and mask [R,K]
        with R = sum(prompts_per_image). Returns the decoder's outputs, [R,...] each.

        Frames of different input shapes (camera frames of other aspect ratios) cannot be
        stacked: each shape runs on its own and the rows are put back in order; an output
        whose shape follows the input (the attention map) then comes back as an object array
        of per-row arrays."""
        counts = np.asarray(prompts_per_image)
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for index, image in enumerate(images):
            by_shape.setdefault(tuple(image.shape), []).append(index)
        if len(by_shape) == 1:
            stacked = images if isinstance(images, np.ndarray) else np.stack(list(images))
            return self._run_stacked(stacked, counts, tokens, mask)
        first_row = np.concatenate([[0], np.cumsum(counts)])
        row_order, parts = [], []
        for frames in by_shape.values():
            rows = np.concatenate([np.arange(first_row[i], first_row[i + 1]) for i in frames])
            row_order.append(rows)
            stacked = np.stack([images[i] for i in frames])
            parts.append(self._run_stacked(stacked, counts[frames], tokens[rows], mask[rows]))
        inverse = np.argsort(np.concatenate(row_order))
        merged = {}
        for name in self.output_names:
            values = [part[name] for part in parts]
            if len({value.shape[1:] for value in values}) == 1:
                merged[name] = np.concatenate(values)[inverse]
            else:
                ragged = np.empty(len(inverse), dtype=object)
                ragged[:] = [row for value in values for row in value]
                merged[name] = ragged[inverse]
        return merged

    def _run_stacked(
        self, images: FloatArray, counts: NDArray[Any], tokens: FloatArray, mask: FloatArray
    ) -> dict[str, FloatArray]:
        """images [B,3,Hi,Wi] of one shape, rows of prompts per image `counts`."""
        features = self.image_encoder.run(self.feature_names, {"image": images})
        repeated = [np.repeat(feature, counts, axis=0) for feature in features]  # [R,...]
        inputs = dict(zip(self.feature_names, repeated, strict=True))
        inputs["text_tokens"], inputs["text_mask"] = tokens, mask
        values = self.grasp_decoder.run(self.output_names, inputs)
        return dict(zip(self.output_names, values, strict=True))


def open_session(path: Path, sessions: SessionSettings | None) -> Any:
    try:
        return create_session(path, sessions)
    except Exception as error:  # onnxruntime raises its own untyped errors
        raise ModelFolderError(f"onnxruntime cannot load {path}: {error}") from error
