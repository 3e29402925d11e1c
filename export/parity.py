"""onnxruntime-versus-PyTorch parity checks run by the export before it writes a card.

The checks use fresh random inputs with other batch sizes and token counts than the export
example, so a shape baked into the graph shows up here. A grasp network passes when scores
and rectangles agree within `TOLERANCE` and onnxruntime ranks the proposals as PyTorch does
(up to near-ties: two proposals closer than twice the observed score difference may swap,
since their order is below the numerical precision of the comparison). Any failure raises ParityError and no card is written.

Used by export.pipeline and tests/test_export.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from export.graphs import DECODER_OUTPUTS, GraspModel, TextTransformer

TOLERANCE = 1e-4
TIE_GAP = 1e-6
CHECK_SHAPES = [(3, 5), (1, 13)]  # (batch, tokens) pairs, neither the example's (2, 8)


class ParityError(RuntimeError):
    """onnxruntime disagrees with PyTorch beyond the tolerance."""


def _session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def same_ranking(
    reference_scores: np.ndarray, candidate_scores: np.ndarray, tie_gap: float = TIE_GAP
) -> bool:
    """Does sorting by `candidate_scores` give an order that `reference_scores` also accept?

    Each row of the reference, read in the candidate's order, must never rise by more than
    `tie_gap`: only near-ties may swap.
    """
    order = np.argsort(-candidate_scores, axis=-1, kind="stable")
    reordered = np.take_along_axis(reference_scores, order, axis=-1)
    return bool(np.all(np.diff(reordered, axis=-1) <= tie_gap))


def _random_text_mask(batch: int, tokens: int, generator: torch.Generator) -> torch.Tensor:
    lengths = torch.randint(1, tokens + 1, (batch,), generator=generator)
    lengths[0] = tokens
    return (torch.arange(tokens)[None, :] < lengths[:, None]).float()  # [B,K]


def check_grasp_network(
    model: GraspModel,
    folder: Path,
    feature_names: list[str],
    output_keys: list[str],
    input_size: int,
    text_dim: int,
    seed: int,
) -> dict[str, Any]:
    """Encoder + decoder graphs against model.encode_image/decode; returns the max deviations."""
    generator = torch.Generator().manual_seed(seed)
    encoder = _session(folder / "image_encoder.onnx")
    decoder = _session(folder / "grasp_decoder.onnx")
    worst: dict[str, float] = {DECODER_OUTPUTS[key]: 0.0 for key in output_keys}
    worst_tie_gap = 0.0
    for batch, tokens in CHECK_SHAPES:
        image = torch.randn(batch, 3, input_size, input_size, generator=generator)
        text_tokens = torch.randn(batch, tokens, text_dim, generator=generator)
        text_mask = _random_text_mask(batch, tokens, generator)
        with torch.inference_mode():
            reference = model.decode(model.encode_image(image), text_tokens, text_mask)
        encoded = encoder.run(feature_names, {"image": image.numpy()})
        decoder_inputs = dict(zip(feature_names, encoded, strict=True))
        decoder_inputs["text_tokens"] = text_tokens.numpy()
        decoder_inputs["text_mask"] = text_mask.numpy()
        output_names = [DECODER_OUTPUTS[key] for key in output_keys]
        produced = dict(zip(output_names, decoder.run(output_names, decoder_inputs), strict=True))
        for key, name in zip(output_keys, output_names, strict=True):
            expected = reference[key].float().numpy()
            if produced[name].shape != expected.shape:
                raise ParityError(f"{name}: shape {produced[name].shape} != torch {expected.shape}")
            worst[name] = max(worst[name], float(np.abs(produced[name] - expected).max()))
        expected_scores = reference["pred_scores"].float().numpy()
        score_error = float(np.abs(produced["scores"] - expected_scores).max())
        tie_gap = max(TIE_GAP, 2 * score_error)
        worst_tie_gap = max(worst_tie_gap, tie_gap)
        if not same_ranking(expected_scores, produced["scores"], tie_gap):
            raise ParityError(f"onnxruntime ranks proposals differently (batch {batch})")
    for name in ("rects", "scores", "presence"):
        if worst[name] > TOLERANCE:
            raise ParityError(f"{name}: max abs difference {worst[name]:.3g} > {TOLERANCE}")
    return {
        "max_abs_diff": worst,
        "same_ranking": True,
        "ranking_tie_gap": worst_tie_gap,
        "tolerance": TOLERANCE,
        "checked_shapes": [{"batch": b, "tokens": k} for b, k in CHECK_SHAPES],
    }


def random_text_inputs(
    names: list[str], vocab_size: int, batch: int, tokens: int, generator: torch.Generator
) -> dict[str, torch.Tensor]:
    input_ids = torch.randint(1000, max(1001, vocab_size - 1), (batch, tokens), generator=generator)
    input_ids[:, 0] = 101  # [CLS]
    attention_mask = _random_text_mask(batch, tokens, generator).long()
    inputs = {"input_ids": input_ids, "attention_mask": attention_mask}
    if "token_type_ids" in names:
        inputs["token_type_ids"] = torch.zeros_like(input_ids)
    return inputs


def _masked_max_difference(first: np.ndarray, second: np.ndarray, mask: np.ndarray) -> float:
    """Largest difference over real tokens only: padded positions are never read downstream."""
    difference = np.abs(first - second).max(axis=-1)  # [B,K]
    return float(difference[mask.astype(bool)].max())


def check_text_encoder(
    transformer: TextTransformer, path: Path, names: list[str], vocab_size: int, seed: int
) -> dict[str, Any]:
    generator = torch.Generator().manual_seed(seed)
    session = _session(path)
    worst = 0.0
    for batch, tokens in CHECK_SHAPES:
        inputs = random_text_inputs(names, vocab_size, batch, tokens, generator)
        with torch.inference_mode():
            expected = transformer(**inputs).last_hidden_state.numpy()
        produced = session.run(None, {name: value.numpy() for name, value in inputs.items()})[0]
        worst = max(
            worst, _masked_max_difference(produced, expected, inputs["attention_mask"].numpy())
        )
    if worst > TOLERANCE:
        raise ParityError(f"text encoder: max abs difference {worst:.3g} > {TOLERANCE}")
    return {"max_abs_diff": worst, "tolerance": TOLERANCE}


def compare_text_encoders(
    fp32_path: Path,
    quantized_path: Path,
    names: list[str],
    vocab_size: int,
    seed: int,
    prompt_inputs: dict[str, np.ndarray] | None = None,
) -> dict[str, float]:
    """How far the quantised text encoder's token embeddings drift from the fp32 ones.

    Measured on random token ids and, when given, on tokenised example prompts.
    """
    generator = torch.Generator().manual_seed(seed)
    fp32, quantized = _session(fp32_path), _session(quantized_path)
    worst, cosines = 0.0, []
    batches = [
        {
            name: value.numpy()
            for name, value in random_text_inputs(
                names, vocab_size, batch, tokens, generator
            ).items()
        }
        for batch, tokens in CHECK_SHAPES
    ]
    if prompt_inputs is not None:
        batches.append(prompt_inputs)
    for inputs in batches:
        reference, approximate = fp32.run(None, inputs)[0], quantized.run(None, inputs)[0]
        real = inputs["attention_mask"].astype(bool)
        worst = max(worst, _masked_max_difference(reference, approximate, inputs["attention_mask"]))
        dot = (reference * approximate).sum(-1)
        norms = np.linalg.norm(reference, axis=-1) * np.linalg.norm(approximate, axis=-1)
        cosines.append((dot / np.maximum(norms, 1e-12))[real])
    return {
        "max_abs_diff_vs_fp32": worst,
        "min_cosine_vs_fp32": float(np.concatenate(cosines).min()),
    }
