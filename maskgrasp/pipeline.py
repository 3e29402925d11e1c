"""The one inference pipeline on an exported model folder (torch-free: numpy, OpenCV, onnxruntime).

Every caller runs the stages through `GraspPipeline`: the service (service/engine.py batches
concurrent requests into one `run`), `python -m maskgrasp.evaluate --model` (raw rankings),
the benches and the runtime CLI. The stages, each written once:

    decode       bytes → upright RGB (maskgrasp.imageio) → the model input (maskgrasp.preprocess:
                 the S×S letterbox, or for a "frame" card the shorter side at S)
    text         token embeddings per prompt (a cache, e.g. the service's, or the text encoder)
    model        image encoder once per frame (batched over frames of one input shape; a
                 request with votes = K adds K − 1 shifted copies, maskgrasp.vote), grasp
                 decoder once per frame × prompt row (batched over all rows)
    postprocess  calibration, back to original pixels, outside-image filter, gripper limits,
                 (the copies' consensus), rotated NMS, top_k; then the request's pose function

    pipeline = GraspPipeline("models/default")
    frame = pipeline.frame_from_bytes(jpeg_bytes)
    [answer], timing = pipeline.run([Query(frame, ["the red mug"], RequestOptions(top_k=5))])

A request's answer does not depend on its batch-mates beyond float rounding (tests check the
top-1 grasp). What goes in and out (Query, Frame, PromptResult, the stage names) is in
maskgrasp.pipeline_types. Sessions come from maskgrasp.sessions; the card from maskgrasp.card;
decoding uses maskgrasp.geometry, whose docstring defines the grasp convention.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tokenizers import Tokenizer

from maskgrasp import geometry, imageio, vote
from maskgrasp.card import ModelCard, ModelFolderError
from maskgrasp.grasp_network import GraspNetwork, open_session
from maskgrasp.pipeline_types import (
    MODEL,
    POSTPROCESS,
    STAGES,
    TEXT,
    EmbeddingCache,
    FloatArray,
    Frame,
    PromptResult,
    Query,
    RawRanking,
    RequestOptions,
)
from maskgrasp.preprocess import fitted_inputs
from maskgrasp.sessions import SessionSettings, active_provider
from maskgrasp.timing import median_ms

WARMUP_FRAME = (480, 640)  # a VGA camera frame (rows, columns): the most common request

__all__ = ["GraspNetwork", "GraspPipeline", "ModelFolderError", "Query", "RequestOptions", "STAGES"]


def sigmoid(values: NDArray[Any]) -> NDArray[np.float64]:
    return 1.0 / (1.0 + np.exp(-np.asarray(values, dtype=np.float64)))


class GraspPipeline:
    """The three sessions of an exported folder, its tokenizer and card, and the stages."""

    def __init__(
        self,
        folder: str | Path,
        sessions: SessionSettings | None = None,
        check_hashes: bool = True,
        presence_threshold: float | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.card = ModelCard.read(self.folder)
        self.card.verify_files(self.folder, check_hashes)
        self.sessions = sessions or SessionSettings()
        self.intra_op_threads = self.sessions.resolved_threads()
        card = self.card
        self.input_size = card.input_size
        self.mean = np.asarray(card.mean, dtype=np.float32)
        self.std = np.asarray(card.std, dtype=np.float32)
        self.calibration = card.calibration
        self.presence_threshold = float(
            presence_threshold
            if presence_threshold is not None
            else card.calibration.presence_threshold
        )
        self.feature_names = list(card.feature_names)
        self.decoder_output_names = list(card.decoder_outputs)
        self.network = GraspNetwork(
            self.folder / card.graphs["image_encoder"],
            self.folder / card.graphs["grasp_decoder"],
            self.sessions,
        )
        self.image_encoder = self.network.image_encoder
        self.grasp_decoder = self.network.grasp_decoder
        self.text_encoder = open_session(self.folder / card.graphs["text_encoder"], self.sessions)
        self.provider = active_provider(self.image_encoder)
        self._check_graph_names()
        # Card order, which the graph's own order must match by name (checked above).
        self.network.feature_names = self.feature_names
        self.network.output_names = self.decoder_output_names
        self.tokenizer = Tokenizer.from_file(str(self.folder / card.tokenizer))
        self.tokenizer.no_padding()
        self.tokenizer.enable_truncation(max_length=card.max_tokens)

    def _check_graph_names(self) -> None:
        def names(values: Sequence[Any]) -> list[str]:
            return [value.name for value in values]

        expectations = [
            ("image_encoder", names(self.image_encoder.get_inputs()), ["image"]),
            ("image_encoder", names(self.image_encoder.get_outputs()), self.feature_names),
            (
                "grasp_decoder",
                names(self.grasp_decoder.get_inputs()),
                [*self.feature_names, "text_tokens", "text_mask"],
            ),
            ("grasp_decoder", names(self.grasp_decoder.get_outputs()), self.decoder_output_names),
            ("text_encoder", names(self.text_encoder.get_inputs()), list(self.card.text_inputs)),
        ]
        for graph, found, expected in expectations:
            if sorted(found) != sorted(expected):
                raise ModelFolderError(f"{graph}.onnx has {found}, card.json says {expected}")

    # --- decode --------------------------------------------------------------------------------

    def prepare(self, image: NDArray[np.uint8], votes: int = 1) -> Frame:
        """Upright RGB uint8 [H,W,3] → the model input, resampled as in training (the card's fit
        and prefilter: maskgrasp.preprocess); with `votes` > 1 also the shift vote's other
        copies (maskgrasp.vote)."""
        height, width = image.shape[:2]
        box = geometry.Letterbox.fit(width, height, self.input_size, self.card.resize)
        boxes = vote.shifted_letterboxes(box, votes)
        inputs = fitted_inputs(image, boxes, self.mean, self.std, self.card.antialias)
        copies = [(tensor[0], copy) for tensor, copy in zip(inputs, boxes, strict=True)]
        return Frame(copies[0][0], box, box.width, box.height, copies[1:])

    def frame_from_bytes(
        self, data: bytes, header: imageio.ImageHeader | None = None, votes: int = 1
    ) -> Frame:
        """Encoded picture → Frame (maskgrasp.imageio; raises imageio.ImageDecodeError)."""
        return self.prepare(imageio.decode(data, header), votes)

    # --- text ----------------------------------------------------------------------------------

    def tokenize(self, prompts: Sequence[str]) -> dict[str, NDArray[np.int64]]:
        """Token ids padded to the longest prompt of the batch (int64 [P,K])."""
        encodings = self.tokenizer.encode_batch(list(prompts))
        length = max(len(encoding.ids) for encoding in encodings)
        arrays = {
            name: np.zeros((len(encodings), length), np.int64) for name in self.card.text_inputs
        }
        for row, encoding in enumerate(encodings):
            count = len(encoding.ids)
            arrays["input_ids"][row, :count] = encoding.ids
            arrays["attention_mask"][row, :count] = 1
            if "token_type_ids" in arrays:
                arrays["token_type_ids"][row, :count] = encoding.type_ids
        return arrays

    def encode_text(self, prompts: Sequence[str]) -> list[FloatArray]:
        """Token embeddings of each prompt, unpadded: a list of float32 [k_i, D]."""
        if not prompts:
            return []
        inputs = self.tokenize(prompts)
        embeddings = self.text_encoder.run(["token_embeddings"], inputs)[0]  # [P,K,D]
        lengths = inputs["attention_mask"].sum(axis=1)
        return [
            np.ascontiguousarray(embeddings[row, :length], dtype=np.float32)
            for row, length in enumerate(lengths)
        ]

    def text_embeddings(
        self, prompts: Sequence[str], cache: EmbeddingCache | None = None
    ) -> tuple[list[FloatArray], list[bool]]:
        """Embeddings of `prompts` and, per prompt, whether `cache` had it (misses are added)."""
        if cache is None:
            return self.encode_text(prompts), [False] * len(prompts)
        keys = [cache.key(prompt) for prompt in prompts]
        found = {key: cache.get(key) for key in dict.fromkeys(keys)}
        missing = [key for key, embedding in found.items() if embedding is None]
        for key, embedding in zip(missing, self.encode_text(missing), strict=True):
            cache.put(key, embedding)
            found[key] = embedding
        return [found[key] for key in keys], [key not in missing for key in keys]  # type: ignore[misc]

    def pad_text(self, embeddings: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray]:
        """Stack per-prompt embeddings: tokens [P,K,D] zero-padded, mask [P,K] (1 = real)."""
        length = max(embedding.shape[0] for embedding in embeddings)
        tokens = np.zeros((len(embeddings), length, self.card.text_dim), np.float32)
        mask = np.zeros((len(embeddings), length), np.float32)
        for row, embedding in enumerate(embeddings):
            tokens[row, : embedding.shape[0]] = embedding
            mask[row, : embedding.shape[0]] = 1.0
        return tokens, mask

    # --- model ---------------------------------------------------------------------------------

    def grasp_network(
        self,
        images: Sequence[FloatArray] | FloatArray,
        prompts_per_image: Sequence[int],
        embeddings: list[FloatArray],
    ) -> dict[str, FloatArray]:
        """Image encoder on B frames [3,Hi,Wi], features repeated per prompt, decoder on all
        rows."""
        tokens, mask = self.pad_text(embeddings)
        return self.network.run(images, prompts_per_image, tokens, mask)

    # --- postprocess ---------------------------------------------------------------------------

    def postprocess(
        self,
        outputs: dict[str, FloatArray],
        row: int,
        letterbox: geometry.Letterbox,
        prompt: str,
        options: RequestOptions,
        shifted_rows: Sequence[tuple[int, geometry.Letterbox]] = (),
    ) -> PromptResult:
        """Calibrate, map to the original image, drop non-executable grasps, NMS, top_k.

        `shifted_rows`: a shift vote's other copies of this prompt (row, letterbox); the
        copies' grasps are then ranked by their consensus (maskgrasp.vote) and presence is
        their mean logit. Candidates, raw ranking and attention are the plain copy's."""
        calibration = self.calibration
        presence_logit = outputs["presence"][row]
        if shifted_rows:
            rows = [row, *(shifted_row for shifted_row, _ in shifted_rows)]
            presence_logit = np.mean([outputs["presence"][each] for each in rows])
        presence = float(sigmoid(presence_logit / calibration.presence_temperature))
        grasps, scores, raw, candidates, dropped = self._executable(
            outputs, row, letterbox, options
        )
        if shifted_rows:
            copies = [(grasps, scores)] + [
                self._executable(outputs, each, box, options)[:2] for each, box in shifted_rows
            ]
            grasps, scores = vote.consensus(copies, options.top_k)
        found = presence >= self.presence_threshold
        if found and len(grasps) and options.top_k > 0:
            kept = geometry.rotated_nms(
                grasps, scores, iou_threshold=options.nms_iou, max_keep=options.top_k
            )
        else:
            # "Not in this scene": below the presence threshold no grasp is offered.
            kept = np.zeros(0, dtype=np.int64)
        grasps, scores = grasps[kept], scores[kept]
        attention = outputs.get("attention")
        return PromptResult(
            prompt=prompt,
            found=found,
            presence=presence,
            grasps=grasps,
            scores=scores,
            corners=geometry.corners(grasps) if len(grasps) else np.zeros((0, 4, 2)),
            dropped_by_gripper_limits=dropped,
            candidates=candidates,
            poses=options.poses(grasps) if options.poses is not None else None,
            attention=attention[row] if attention is not None else None,
            raw=raw,
        )

    def _executable(
        self,
        outputs: dict[str, FloatArray],
        row: int,
        letterbox: geometry.Letterbox,
        options: RequestOptions,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], RawRanking | None, int, int]:
        """One row's grasps in original pixels that are inside the picture and executable,
        their calibrated scores, the raw ranking (options.raw), the count inside and the
        count dropped by gripper limits."""
        scores = sigmoid(outputs["scores"][row] / self.calibration.score_temperature)  # [M]
        all_rects = letterbox.to_original(outputs["rects"][row])  # [M,5]
        raw = None
        if options.raw:
            raw = RawRanking(
                all_rects.astype(np.float64, copy=True),
                outputs["scores"][row].astype(np.float64),
                float(outputs["presence"][row]),
            )
        grasps = all_rects
        grasps[:, 4] = geometry.wrap_angle(grasps[:, 4])
        inside = geometry.centres_inside(grasps, letterbox.width, letterbox.height)
        grasps, scores = grasps[inside], scores[inside]
        candidates = len(grasps)
        executable = geometry.within_gripper_limits(
            grasps[:, 2], grasps[:, 3], options.max_opening_px, options.min_jaw_px
        )
        if options.gripper_filter is not None and len(grasps):
            executable &= options.gripper_filter(grasps)
        dropped = int(candidates - int(executable.sum()))
        return grasps[executable], scores[executable], raw, candidates, dropped

    # --- the whole pipeline --------------------------------------------------------------------

    def run(
        self, queries: Sequence[Query], cache: EmbeddingCache | None = None
    ) -> tuple[list[list[PromptResult]], dict[str, float]]:
        """Text (for queries without embeddings), model and postprocess for a batch of frames.

        Returns each query's results and the batch's text / model / postprocess times in ms.
        """
        outputs, timing = self.run_model(queries, cache)
        return self.finish(queries, outputs, timing), timing

    def run_model(
        self, queries: Sequence[Query], cache: EmbeddingCache | None = None
    ) -> tuple[dict[str, FloatArray], dict[str, float]]:
        """`run`'s first half: text and the grasp network; the outputs go to `finish`.

        (The service postprocesses one batch in another thread while the next batch runs.)"""
        started = time.perf_counter()
        for query in queries:
            if query.embeddings is None:
                query.embeddings = self.text_embeddings(query.prompts, cache)[0]
        text_done = time.perf_counter()
        # Every copy of every frame (one, or a shift vote's K), each with its query's prompts.
        images: list[FloatArray] = []  # B x [3,Hi,Wi]
        counts: list[int] = []
        embeddings: list[FloatArray] = []
        for query in queries:
            for copy, _ in query.frame.copies():
                images.append(copy)
                counts.append(len(query.prompts))
                embeddings.extend(query.embeddings or [])
        outputs = self.grasp_network(images, counts, embeddings)
        timing = {
            TEXT: (text_done - started) * 1000.0,
            MODEL: (time.perf_counter() - text_done) * 1000.0,
        }
        return outputs, timing

    def finish(
        self, queries: Sequence[Query], outputs: dict[str, FloatArray], timing: dict[str, float]
    ) -> list[list[PromptResult]]:
        """`run`'s second half: postprocess every row of `run_model`'s outputs (adds its time
        to `timing`)."""
        started = time.perf_counter()
        answers: list[list[PromptResult]] = []
        first = 0  # the query's first row: its prompts on copy 0, then on each shifted copy
        for query in queries:
            count, frame = len(query.prompts), query.frame
            results = []
            for index, prompt in enumerate(query.prompts):
                shifted = [
                    (first + copy * count + index, box)
                    for copy, (_, box) in enumerate(frame.shifted, start=1)
                ]
                row = first + index
                results.append(
                    self.postprocess(outputs, row, frame.letterbox, prompt, query.options, shifted)
                )
            first += count * frame.votes
            answers.append(results)
        timing[POSTPROCESS] = (time.perf_counter() - started) * 1000.0
        return answers

    def predict(
        self, image: NDArray[np.uint8], prompts: Sequence[str], **options: Any
    ) -> list[PromptResult]:
        """One upright RGB picture and its prompts, every stage (a convenience for scripts)."""
        answers, _ = self.run(
            [Query(self.prepare(image), list(prompts), RequestOptions(**options))]
        )
        return answers[0]

    def time_model(self, frame: Frame, embeddings: list[FloatArray], repeats: int) -> float:
        """Median ms of image encoder + grasp decoder for one frame, after one warm-up run."""
        images = frame.model_input[None]  # [1,3,Hi,Wi]
        return median_ms(lambda: self.grasp_network(images, [len(embeddings)], embeddings), repeats)

    def warmup(self, runs: int = 3) -> dict[str, float]:
        """Run every graph a few times; returns the median ms of the grasp network and text."""
        frame = self.prepare(np.zeros((self.input_size, self.input_size, 3), np.uint8))
        text_times = []
        for _ in range(max(1, runs)):
            started = time.perf_counter()
            embeddings = self.encode_text(["warm up the model"])
            text_times.append((time.perf_counter() - started) * 1000.0)
        timings = {
            "grasp_network_ms": self.time_model(frame, embeddings, max(1, runs)),
            "text_encoder_ms": float(np.median(text_times)),
        }
        if self.card.resize == geometry.FRAME:
            # A camera frame's first run at its input shape plans that shape's buffers.
            camera = self.prepare(np.zeros(WARMUP_FRAME + (3,), np.uint8))
            timings["camera_frame_ms"] = self.time_model(camera, embeddings, max(1, runs))
        return timings
