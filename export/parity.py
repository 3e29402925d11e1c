"""onnxruntime-versus-PyTorch parity checks run by the export before it writes a card.

The checks use fresh random inputs with other batch sizes and token counts than the export
example, so a shape baked into the graph shows up here. A grasp network passes when

- presence agrees within `TOLERANCE`, and so do scores and rectangles slot by slot when the
  graph's proposal slots are not ranked by score (e.g. proposals in image order); in such a row
  the selected set itself may differ by one proposal (a near-tie at the M-th place, or a
  plateau pixel that is a local peak in one runtime only, shifts the slots between them), so
  a row that disagrees slot by slot passes when every proposal but at most
  `MAX_SWAPPED_PER_ROW` pairs with one of the other runtime within `TOLERANCE` (rect + score);
- onnxruntime ranks the proposals as PyTorch does, up to near-ties (two proposals closer than
  twice the observed score difference may swap: their order is below the numerical precision);
- when the graph itself sorts its proposals by score (an in-graph peak decode), scores and
  rectangles agree slot by slot on the slots before the first near-tie of the PyTorch scores
  (closer than `NEAR_TIE`, as tests/test_baselines.py's `_clear_prefix`), and beyond it every
  score of either runtime is within `TOLERANCE` of a score of the other. Past a near-tie two
  peaks may trade slots, or a pixel on a plateau may count as a peak in one runtime only and
  shift every later slot: rounding, not the model (random weights give almost flat maps full
  of such ties). At least one slot must be unambiguous.

Any failure raises ParityError and no card is written.

Used by export.pipeline and tests/test_export.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from export.graphs import DECODER_OUTPUTS, GraspModel, TextTransformer
from maskgrasp.geometry import FRAME, SQUARE
from maskgrasp.sessions import SessionSettings, create_session

TOLERANCE = 1e-4
TIE_GAP = 1e-6
NEAR_TIE = 1e-3  # slot scores this close may come out in either order
MAX_SWAPPED_PER_ROW = 1
CHECK_SHAPES = [(3, 5), (1, 13)]  # (batch, tokens) pairs, neither the example's (2, 8)
# A model taking frames as they are (resize "frame") is also checked on a landscape and a
# portrait input: (batch, tokens, extra height, extra width) over its S x S.
FRAME_CHECK_SHAPES = [(2, 6, 0, 96), (1, 7, 64, 0)]


class ParityError(RuntimeError):
    """onnxruntime disagrees with PyTorch beyond the tolerance."""


def _session(path: Path) -> ort.InferenceSession:
    # The project's one session factory; parity is a CPU figure whatever MASKGRASP_PROVIDERS says.
    return create_session(path, SessionSettings(intra_op_threads=1, providers=("cpu",)))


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


def clear_prefix(scores: np.ndarray, gap: float) -> np.ndarray:
    """[B,M] bool: the leading slots of each row that come before any near-tie (< `gap`)."""
    differences = np.abs(scores[:, :, None] - scores[:, None, :])  # [B,M,M]
    np.einsum("bii->bi", differences)[...] = np.inf
    isolated = differences.min(axis=-1) >= gap  # [B,M]
    return np.cumprod(isolated, axis=1).astype(bool)


def sorted_by_graph(scores: np.ndarray) -> bool:
    return bool(np.all(np.diff(scores, axis=-1) <= 0))


def unmatched_score_gap(first: np.ndarray, second: np.ndarray, where: np.ndarray) -> float:
    """Largest distance from a score of either row set (at `where`) to the other's nearest."""
    worst = 0.0
    for row in range(first.shape[0]):
        a, b = first[row][where[row]], second[row][where[row]]
        if a.size:
            distances = np.abs(a[:, None] - b[None, :])  # [N,N]
            worst = max(worst, float(distances.min(axis=1).max()), float(distances.min(0).max()))
    return worst


def unpaired_proposals(
    first_rects: np.ndarray,
    first_scores: np.ndarray,
    second_rects: np.ndarray,
    second_scores: np.ndarray,
) -> int:
    """How many proposals of one row ([M,5] rects, [M] scores) find no partner in the other
    within `TOLERANCE`, counted in the direction that leaves more unpaired."""
    first = np.concatenate([first_rects, first_scores[:, None]], axis=1)  # [M,6]
    second = np.concatenate([second_rects, second_scores[:, None]], axis=1)  # [M,6]
    distances = np.abs(first[:, None, :] - second[None, :, :]).max(-1)  # [M,M]
    paired = distances <= TOLERANCE
    return int(max((~paired.any(1)).sum(), (~paired.any(0)).sum()))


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
    resize: str = SQUARE,
) -> dict[str, Any]:
    """Encoder + decoder graphs against model.encode_image/decode; returns the max deviations."""
    generator = torch.Generator().manual_seed(seed)
    encoder = _session(folder / "image_encoder.onnx")
    decoder = _session(folder / "grasp_decoder.onnx")
    worst: dict[str, float] = {DECODER_OUTPUTS[key]: 0.0 for key in output_keys}
    worst_tie_gap = 0.0
    compared_slots, total_slots, swapped_rows = 0, 0, 0
    shapes = [(batch, tokens, input_size, input_size) for batch, tokens in CHECK_SHAPES]
    if resize == FRAME:
        shapes += [
            (batch, tokens, input_size + taller, input_size + wider)
            for batch, tokens, taller, wider in FRAME_CHECK_SHAPES
        ]
    for batch, tokens, height, width in shapes:
        image = torch.randn(batch, 3, height, width, generator=generator)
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
        expected_scores = reference["pred_scores"].float().numpy()
        ranked_in_graph = sorted_by_graph(expected_scores)
        # [B,M]: slots that must agree one to one (see the module docstring)
        slots = (
            clear_prefix(expected_scores, NEAR_TIE)
            if ranked_in_graph
            else np.ones(expected_scores.shape, bool)
        )
        expected_rects = reference["pred_rects"].float().numpy()
        if not ranked_in_graph:
            slot_error = np.maximum(
                np.abs(produced["rects"] - expected_rects).max(-1),
                np.abs(produced["scores"] - expected_scores),
            )  # [B,M]
            for row in np.nonzero(slot_error.max(-1) > TOLERANCE)[0]:
                unpaired = unpaired_proposals(
                    expected_rects[row],
                    expected_scores[row],
                    produced["rects"][row],
                    produced["scores"][row],
                )
                if unpaired > MAX_SWAPPED_PER_ROW:
                    raise ParityError(
                        f"{unpaired} proposals of row {row} (batch {batch}) have no "
                        "counterpart in the other runtime"
                    )
                slots[row] = False  # paired above instead of slot by slot
                swapped_rows += 1
        compared_slots, total_slots = compared_slots + int(slots.sum()), total_slots + slots.size
        for key, name in zip(output_keys, output_names, strict=True):
            expected = reference[key].float().numpy()
            if produced[name].shape != expected.shape:
                raise ParityError(f"{name}: shape {produced[name].shape} != torch {expected.shape}")
            difference = np.abs(produced[name] - expected)
            if name in ("rects", "scores"):
                difference = difference[slots]  # [N] or [N,5] over the one-to-one slots
            worst[name] = max(worst[name], float(difference.max(initial=0.0)))
        if ranked_in_graph:
            beyond = unmatched_score_gap(expected_scores, produced["scores"], ~slots)
            worst["scores"] = max(worst["scores"], beyond)
        score_error = float(
            np.abs(produced["scores"][slots] - expected_scores[slots]).max(initial=0.0)
        )
        tie_gap = max(TIE_GAP, 2 * score_error)
        worst_tie_gap = max(worst_tie_gap, tie_gap)
        one_to_one = slots.any(-1) if not ranked_in_graph else np.ones(batch, bool)  # [B]
        if not same_ranking(expected_scores[one_to_one], produced["scores"][one_to_one], tie_gap):
            raise ParityError(f"onnxruntime ranks proposals differently (batch {batch})")
    if compared_slots == 0:
        raise ParityError("every proposal slot is a near-tie: no rectangle could be compared")
    for name in ("rects", "scores", "presence"):
        if worst[name] > TOLERANCE:
            raise ParityError(f"{name}: max abs difference {worst[name]:.3g} > {TOLERANCE}")
    return {
        "max_abs_diff": worst,
        "same_ranking": True,
        "ranking_tie_gap": worst_tie_gap,
        "rect_slots_compared": compared_slots,
        "rect_slots_total": total_slots,
        "rows_paired_with_a_swapped_proposal": swapped_rows,
        "tolerance": TOLERANCE,
        "checked_shapes": [
            {"batch": b, "tokens": k, "height": h, "width": w} for b, k, h, w in shapes
        ],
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
