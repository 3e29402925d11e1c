"""Torch-free inference on an exported model folder (numpy, OpenCV, onnxruntime, tokenizers).

The folder is the contract of docs/interfaces.md: image_encoder.onnx, grasp_decoder.onnx,
text_encoder.onnx with tokenizer/tokenizer.json, and card.json. `GraspRuntime` checks every
file against the card's sha256 (a missing, truncated or swapped file raises ModelFolderError),
creates one onnxruntime session per graph, and offers the stages separately so the service can
time and cache them:

    runtime = GraspRuntime("models/default")
    image, letterbox = runtime.preprocess(pil_image)          # [1,3,S,S], resampled as in training
    tokens, mask = runtime.pad_text(runtime.encode_text(["the red mug"]))
    outputs = runtime.run_grasp_network(image, tokens, mask)  # encoder once, decoder batch P
    result = runtime.postprocess(outputs, 0, letterbox, top_k=5)

`predict(image, prompts)` does all of it. Decoding (calibration, letterbox mapping, gripper
limits, rotated NMS) uses maskgrasp/geometry.py, whose docstring defines the grasp convention.
Self-check: ``python -m maskgrasp.runtime models/default "the red mug" [image.jpg]``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray
from PIL import Image
from tokenizers import Tokenizer

from maskgrasp import geometry
from maskgrasp.preprocess import model_input

FloatArray = NDArray[np.float32]
GripperFilter = Callable[[NDArray[np.float64]], NDArray[np.bool_]]


class ModelFolderError(RuntimeError):
    """The exported folder is missing, incomplete, corrupt or does not match its card."""


def sigmoid(values: NDArray[Any]) -> NDArray[np.float64]:
    return 1.0 / (1.0 + np.exp(-np.asarray(values, dtype=np.float64)))


def default_intra_op_threads(workers: int = 1) -> int:
    """One worker's share of the cores, so several workers do not oversubscribe them."""
    cpu_count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cpu_count or 1) // max(1, workers))


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def verify_folder(folder: Path, card: dict[str, Any], check_hashes: bool = True) -> None:
    """Every file the card lists exists with its size (and sha256); raises ModelFolderError."""
    files = card.get("files")
    if not isinstance(files, dict) or not files:
        raise ModelFolderError(f"{folder}/card.json lists no files")
    for relative, expected in files.items():
        path = folder / relative
        if not path.is_file():
            raise ModelFolderError(f"missing model file {path}")
        size = path.stat().st_size
        if size != expected["bytes"]:
            raise ModelFolderError(f"{path}: {size} bytes, card says {expected['bytes']}")
        if check_hashes and _sha256(path) != expected["sha256"]:
            raise ModelFolderError(f"{path}: sha256 differs from the card (corrupt or replaced)")


@dataclass
class PromptResult:
    """One prompt's answer; grasps in original-image pixels, best first."""

    prompt: str
    found: bool
    presence: float
    grasps: NDArray[np.float64]  # [N,5] (x, y, w, h, angle_rad)
    scores: NDArray[np.float64]  # [N] calibrated probabilities
    corners: NDArray[np.float64]  # [N,4,2]
    dropped_by_gripper_limits: int
    candidates: int  # proposals inside the image, before gripper limits and NMS


@dataclass
class Prediction:
    results: list[PromptResult]
    timing_ms: dict[str, float] = field(default_factory=dict)


class GraspRuntime:
    """The three onnxruntime sessions of an exported folder plus its tokenizer and card."""

    def __init__(
        self,
        folder: str | Path,
        intra_op_threads: int | None = None,
        inter_op_threads: int = 1,
        check_hashes: bool = True,
        presence_threshold: float | None = None,
    ) -> None:
        self.folder = Path(folder)
        card_path = self.folder / "card.json"
        if not card_path.is_file():
            raise ModelFolderError(f"no card.json in {self.folder}")
        try:
            self.card: dict[str, Any] = json.loads(card_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ModelFolderError(f"{card_path} is not valid JSON: {error}") from error
        verify_folder(self.folder, self.card, check_hashes)
        self.intra_op_threads = intra_op_threads or default_intra_op_threads()
        preprocess = self.card["preprocess"]
        self.input_size = int(self.card["input_size"])
        self.mean = np.asarray(preprocess["mean"], dtype=np.float32)
        self.std = np.asarray(preprocess["std"], dtype=np.float32)
        calibration = self.card.get("calibration") or {}
        self.score_temperature = float(calibration.get("score_temperature", 1.0))
        self.presence_temperature = float(calibration.get("presence_temperature", 1.0))
        self.presence_threshold = float(
            presence_threshold
            if presence_threshold is not None
            else calibration.get("presence_threshold", 0.5)
        )
        self.text_dim = int(self.card["text"]["dim"])
        self.max_tokens = int(self.card["text"]["max_tokens"])
        self.text_input_names: list[str] = list(self.card["text"]["inputs"])
        self.feature_names: list[str] = list(self.card["outputs"]["image_encoder"])
        self.decoder_output_names: list[str] = list(self.card["outputs"]["grasp_decoder"])
        graphs = self.card.get("graphs", {})
        self.image_encoder = self._session(graphs.get("image_encoder", "image_encoder.onnx"))
        self.grasp_decoder = self._session(graphs.get("grasp_decoder", "grasp_decoder.onnx"))
        self.text_encoder = self._session(graphs.get("text_encoder", "text_encoder.onnx"))
        self._check_graph_names()
        self.tokenizer = Tokenizer.from_file(str(self.folder / "tokenizer" / "tokenizer.json"))
        self.tokenizer.no_padding()
        self.tokenizer.enable_truncation(max_length=self.max_tokens)

    def _session(self, file_name: str) -> ort.InferenceSession:
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.intra_op_threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Idle pool threads sleep instead of spinning: a spinning thread takes the core the
        # service's event loop needs to accept and shed requests while the model runs.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        path = self.folder / file_name
        try:
            return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own untyped errors
            raise ModelFolderError(f"onnxruntime cannot load {path}: {error}") from error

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
            ("text_encoder", names(self.text_encoder.get_inputs()), self.text_input_names),
        ]
        for graph, found, expected in expectations:
            if sorted(found) != sorted(expected):
                raise ModelFolderError(f"{graph}.onnx has {found}, card.json says {expected}")

    # --- stages -------------------------------------------------------------------------------

    def preprocess(
        self, image: Image.Image, original_size: tuple[int, int] | None = None
    ) -> tuple[FloatArray, geometry.Letterbox]:
        """Letterbox an image into the S×S model input: [1,3,S,S] float32, and the mapping.

        `original_size` (width, height) is the size grasps are mapped back to when `image` was
        decoded at a reduced scale (a JPEG draft); by default the image's own size.
        """
        rgb = image if image.mode == "RGB" else image.convert("RGB")
        return model_input(np.asarray(rgb), self.input_size, self.mean, self.std, original_size)

    def tokenize(self, prompts: Sequence[str]) -> dict[str, NDArray[np.int64]]:
        """Token ids padded to the longest prompt of the batch (int64 [P,K])."""
        encodings = self.tokenizer.encode_batch(list(prompts))
        length = max(len(encoding.ids) for encoding in encodings)
        arrays = {
            name: np.zeros((len(encodings), length), np.int64) for name in self.text_input_names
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

    def pad_text(self, embeddings: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray]:
        """Stack per-prompt embeddings: tokens [P,K,D] zero-padded, mask [P,K] (1 = real)."""
        length = max(embedding.shape[0] for embedding in embeddings)
        tokens = np.zeros((len(embeddings), length, self.text_dim), np.float32)
        mask = np.zeros((len(embeddings), length), np.float32)
        for row, embedding in enumerate(embeddings):
            tokens[row, : embedding.shape[0]] = embedding
            mask[row, : embedding.shape[0]] = 1.0
        return tokens, mask

    def encode_image(self, images: FloatArray) -> list[FloatArray]:
        """The image encoder graph on [B,3,S,S]: its outputs in card order."""
        return list(self.image_encoder.run(self.feature_names, {"image": images}))

    def decode(
        self, features: Sequence[FloatArray], tokens: FloatArray, mask: FloatArray
    ) -> dict[str, FloatArray]:
        """The grasp decoder graph; features, tokens and mask share the batch axis."""
        inputs = dict(zip(self.feature_names, features, strict=True))
        inputs["text_tokens"], inputs["text_mask"] = tokens, mask
        values = self.grasp_decoder.run(self.decoder_output_names, inputs)
        return dict(zip(self.decoder_output_names, values, strict=True))

    def run_grasp_network(
        self, image: FloatArray, tokens: FloatArray, mask: FloatArray
    ) -> dict[str, FloatArray]:
        """One image [1,3,S,S], P prompts: encode once, repeat the features P times, decode."""
        features = self.encode_image(image)
        prompts = tokens.shape[0]
        repeated = [np.repeat(feature, prompts, axis=0) for feature in features]  # [P,...]
        return self.decode(repeated, tokens, mask)

    def postprocess(
        self,
        outputs: dict[str, FloatArray],
        row: int,
        letterbox: geometry.Letterbox,
        prompt: str = "",
        top_k: int = 5,
        nms_iou: float = 0.3,
        max_opening_px: float | None = None,
        min_jaw_px: float | None = None,
        gripper_filter: GripperFilter | None = None,
    ) -> PromptResult:
        """Calibrate, map to the original image, drop non-executable grasps, NMS, top_k."""
        presence = float(sigmoid(outputs["presence"][row] / self.presence_temperature))
        scores = sigmoid(outputs["scores"][row] / self.score_temperature)  # [M]
        grasps = letterbox.to_original(outputs["rects"][row])  # [M,5]
        grasps[:, 4] = geometry.wrap_angle(grasps[:, 4])
        inside = geometry.centres_inside(grasps, letterbox.width, letterbox.height)
        grasps, scores = grasps[inside], scores[inside]
        candidates = len(grasps)
        executable = geometry.within_gripper_limits(
            grasps[:, 2], grasps[:, 3], max_opening_px, min_jaw_px
        )
        if gripper_filter is not None and len(grasps):
            executable &= gripper_filter(grasps)
        grasps, scores = grasps[executable], scores[executable]
        found = presence >= self.presence_threshold
        if found and len(grasps) and top_k > 0:
            kept = geometry.rotated_nms(grasps, scores, iou_threshold=nms_iou, max_keep=top_k)
        else:
            # "Not in this scene": below the presence threshold no grasp is offered.
            kept = np.zeros(0, dtype=np.int64)
        grasps, scores = grasps[kept], scores[kept]
        return PromptResult(
            prompt=prompt,
            found=found,
            presence=presence,
            grasps=grasps,
            scores=scores,
            corners=geometry.corners(grasps) if len(grasps) else np.zeros((0, 4, 2)),
            dropped_by_gripper_limits=int(candidates - int(executable.sum())),
            candidates=candidates,
        )

    # --- whole pipeline -------------------------------------------------------------------------

    def predict(
        self, image: Image.Image, prompts: Sequence[str], **postprocess_options: Any
    ) -> Prediction:
        """Every stage for one image and several prompts, with per-stage times in ms."""
        started = time.perf_counter()
        model_input, letterbox = self.preprocess(image)
        preprocessed = time.perf_counter()
        tokens, mask = self.pad_text(self.encode_text(prompts))
        encoded = time.perf_counter()
        outputs = self.run_grasp_network(model_input, tokens, mask)
        ran = time.perf_counter()
        results = [
            self.postprocess(outputs, row, letterbox, prompt=prompt, **postprocess_options)
            for row, prompt in enumerate(prompts)
        ]
        finished = time.perf_counter()
        timing = {
            "decode": preprocessed - started,
            "text": encoded - preprocessed,
            "model": ran - encoded,
            "postprocess": finished - ran,
            "total": finished - started,
        }
        return Prediction(results, {key: value * 1000.0 for key, value in timing.items()})

    def warmup(self, runs: int = 3) -> dict[str, float]:
        """Run every graph a few times; returns the median ms of the grasp network and text."""
        image = np.zeros((1, 3, self.input_size, self.input_size), np.float32)
        model_times, text_times = [], []
        for _ in range(max(1, runs)):
            started = time.perf_counter()
            tokens, mask = self.pad_text(self.encode_text(["warm up the model"]))
            text_done = time.perf_counter()
            self.run_grasp_network(image, tokens, mask)
            model_times.append((time.perf_counter() - text_done) * 1000.0)
            text_times.append((text_done - started) * 1000.0)
        return {
            "grasp_network_ms": float(np.median(model_times)),
            "text_encoder_ms": float(np.median(text_times)),
        }


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    runtime = GraspRuntime(argv[0])
    image = Image.open(argv[2]) if len(argv) > 2 else Image.new("RGB", (640, 480), (90, 120, 150))
    print("warmup", runtime.warmup())
    prediction = runtime.predict(image, [argv[1]])
    result = prediction.results[0]
    print(f"found={result.found} presence={result.presence:.3f} timing={prediction.timing_ms}")
    for grasp, score in zip(result.grasps, result.scores, strict=True):
        print(f"  score {score:.3f} grasp {np.round(grasp, 2).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
