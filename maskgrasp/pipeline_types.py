"""What goes into the inference pipeline (maskgrasp.pipeline) and what comes out of it.

A `Query` is one prepared `Frame` (with its shift vote's copies, if any) with its prompts and
`RequestOptions`; `run` answers each prompt with a `PromptResult` (and, when asked, its
`RawRanking` for evaluation). The stage names here are the keys of every timing_ms answer and
metric.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from maskgrasp import geometry

FloatArray = NDArray[np.float32]
GripperFilter = Callable[[NDArray[np.float64]], NDArray[np.bool_]]
PoseFunction = Callable[[NDArray[np.float64]], list[Any]]
# The stages as answers and metrics name them (timing_ms keys), in order.
DECODE, TEXT, MODEL, POSTPROCESS = "decode", "text", "model", "postprocess"
STAGES = (DECODE, TEXT, MODEL, POSTPROCESS)


class EmbeddingCache(Protocol):
    def key(self, prompt: str) -> str: ...
    def get(self, key: str) -> FloatArray | None: ...
    def put(self, key: str, embedding: FloatArray) -> None: ...


@dataclass
class Frame:
    """One picture ready for the image encoder."""

    model_input: FloatArray  # [3,Hi,Wi]: S x S, or a frame's own shape (card preprocess.resize)
    letterbox: geometry.Letterbox  # maps model-input pixels back to the original picture
    width: int
    height: int
    # A shift vote's other copies (maskgrasp.vote): each input [3,Hi,Wi] with its letterbox.
    shifted: list[tuple[FloatArray, geometry.Letterbox]] = field(default_factory=list)

    @property
    def votes(self) -> int:
        return 1 + len(self.shifted)

    def copies(self) -> list[tuple[FloatArray, geometry.Letterbox]]:
        """Every input the model runs on for this frame, the plain one first."""
        return [(self.model_input, self.letterbox), *self.shifted]


@dataclass
class RequestOptions:
    top_k: int = 5
    nms_iou: float = 0.3
    max_opening_px: float | None = None
    min_jaw_px: float | None = None
    gripper_filter: GripperFilter | None = None  # e.g. metric limits from depth (service.pose)
    poses: PoseFunction | None = None  # kept grasps [N,5] → one pose per grasp
    raw: bool = False  # also return every proposal before filters and NMS (evaluation)


@dataclass
class Query:
    frame: Frame
    prompts: list[str]
    options: RequestOptions = field(default_factory=RequestOptions)
    embeddings: list[FloatArray] | None = None  # [k_i,D] per prompt; None: encoded in `run`


@dataclass
class RawRanking:
    """Every proposal of one prompt as the scorer ranks it (original pixels, logits)."""

    rects: NDArray[np.float64]  # [M,5]
    score_logits: NDArray[np.float64]  # [M]
    presence_logit: float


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
    poses: list[Any] | None = None
    attention: FloatArray | None = None  # [Hf,Wf] when the decoder outputs one
    raw: RawRanking | None = None
