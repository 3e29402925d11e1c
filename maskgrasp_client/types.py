"""Typed results and errors of the maskgrasp HTTP API, as the client hands them out.

The dataclasses mirror the JSON the service answers on `POST /grasp` (see the service's
openapi.json); `GraspResult.from_json` builds them from a decoded response body. Nothing here
does I/O. Used by `maskgrasp_client.client`; import from `maskgrasp_client` directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Point:
    x: float
    y: float


@dataclass(frozen=True)
class Pose:
    """A grasp lifted to 3-D with the depth image and the camera intrinsics: position in metres
    in the camera optical frame (x right, y down, z forward), orientation quaternion (x, y, z, w),
    gripper opening and jaw size in metres."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    opening_m: float
    jaw_m: float

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Pose:
        position, orientation = data["position"], data["orientation"]
        return cls(
            position=(float(position["x"]), float(position["y"]), float(position["z"])),
            orientation=(
                float(orientation["x"]),
                float(orientation["y"]),
                float(orientation["z"]),
                float(orientation["w"]),
            ),
            opening_m=float(data["opening_m"]),
            jaw_m=float(data["jaw_m"]),
        )


@dataclass(frozen=True)
class Grasp:
    """One ranked grasp rectangle in the original image's pixels (the project's convention:
    `width` is the opening, `angle_rad` the closing axis counter-clockwise as displayed)."""

    rank: int
    score: float
    center: Point
    width: float
    height: float
    angle_deg: float
    angle_rad: float
    corners: tuple[tuple[float, float], ...]
    pose: Pose | None = None
    pose_status: str | None = None

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Grasp:
        center = data["center"]
        pose = data.get("pose")
        return cls(
            rank=int(data["rank"]),
            score=float(data["score"]),
            center=Point(float(center["x"]), float(center["y"])),
            width=float(data["width"]),
            height=float(data["height"]),
            angle_deg=float(data["angle_deg"]),
            angle_rad=float(data["angle_rad"]),
            corners=tuple((float(c[0]), float(c[1])) for c in data.get("corners", [])),
            pose=Pose.from_json(pose) if isinstance(pose, dict) else None,
            pose_status=data.get("pose_status"),
        )

    def as_array(self) -> list[float]:
        """`[x, y, w, h, angle_rad]`, the layout `maskgrasp.geometry` works with."""
        return [self.center.x, self.center.y, self.width, self.height, self.angle_rad]


@dataclass(frozen=True)
class PromptResult:
    """The answer for one prompt: whether the target is there and its ranked grasps."""

    prompt: str
    found: bool
    presence: float
    grasps: tuple[Grasp, ...]
    text_cached: bool | None = None
    dropped_by_gripper_limits: int = 0
    candidates: int = 0

    @classmethod
    def from_json(cls, data: dict[str, Any], prompt: str = "") -> PromptResult:
        return cls(
            prompt=str(data.get("prompt", prompt)),
            found=bool(data.get("found", False)),
            presence=float(data.get("presence", 0.0)),
            grasps=tuple(Grasp.from_json(g) for g in data.get("grasps", [])),
            text_cached=data.get("text_cached"),
            dropped_by_gripper_limits=int(data.get("dropped_by_gripper_limits", 0)),
            candidates=int(data.get("candidates", 0)),
        )


@dataclass(frozen=True)
class GraspResult:
    """A whole `POST /grasp` answer. For a single prompt `results` has one entry and the
    shortcuts `found`, `presence` and `grasps` read it; for several prompts read `results`."""

    request_id: str
    model: str
    model_version: str
    image_width: int
    image_height: int
    presence_threshold: float
    results: tuple[PromptResult, ...]
    timing_ms: dict[str, float]
    multi_prompt: bool
    raw: dict[str, Any] = field(compare=False, repr=False)
    votes: int = 1  # copies of the input the service voted over (1: no vote)

    @property
    def found(self) -> bool:
        return self.results[0].found

    @property
    def presence(self) -> float:
        return self.results[0].presence

    @property
    def grasps(self) -> tuple[Grasp, ...]:
        return self.results[0].grasps

    @property
    def text_cached(self) -> bool | None:
        return self.results[0].text_cached

    @property
    def best(self) -> Grasp | None:
        return self.grasps[0] if self.grasps else None

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GraspResult:
        image = data["image"]
        multi_prompt = isinstance(data.get("results"), list)
        if multi_prompt:
            results = tuple(PromptResult.from_json(r) for r in data["results"])
        else:
            results = (PromptResult.from_json(data),)
        model = data.get("model") or {}
        timing = {str(k): float(v) for k, v in (data.get("timing_ms") or {}).items()}
        return cls(
            request_id=str(data.get("request_id", "")),
            model=str(model.get("name", "")),
            model_version=str(model.get("version", "")),
            image_width=int(image["width"]),
            image_height=int(image["height"]),
            presence_threshold=float(data.get("presence_threshold", 0.5)),
            votes=int(data.get("votes", 1)),
            results=results,
            timing_ms=timing,
            multi_prompt=multi_prompt,
            raw=data,
        )


class GraspError(Exception):
    """An error answer from the service (or a transport failure after the last retry).

    `code` is the service's machine-readable error code (e.g. `image_too_large`,
    `overloaded`); transport failures use `connection_error` / `timeout` and `status` 0.
    """

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        *,
        request_id: str | None = None,
        retry_after: float | None = None,
        body: Any = None,
    ) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message
        self.request_id = request_id
        self.retry_after = retry_after
        self.body = body
