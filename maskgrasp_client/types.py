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
    """A grasp lifted to 3-D with the depth map and the camera intrinsics (camera frame, metres)."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] | None
    approach: tuple[float, float, float] | None
    width_m: float | None
    depth_m: float | None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Pose:
        position = data.get("position") or [
            data.get("x", 0.0),
            data.get("y", 0.0),
            data.get("z", 0.0),
        ]
        if isinstance(position, dict):
            position = [position.get("x", 0.0), position.get("y", 0.0), position.get("z", 0.0)]
        quaternion = data.get("quaternion") or data.get("orientation")
        if isinstance(quaternion, dict):
            quaternion = [quaternion.get(k, 0.0) for k in ("x", "y", "z", "w")]
        approach = data.get("approach")
        return cls(
            position=tuple(float(v) for v in position),  # type: ignore[arg-type]
            quaternion=tuple(float(v) for v in quaternion) if quaternion else None,  # type: ignore[arg-type]
            approach=tuple(float(v) for v in approach) if approach else None,  # type: ignore[arg-type]
            width_m=_optional_float(data.get("width_m")),
            depth_m=_optional_float(data.get("depth_m", data.get("depth"))),
            raw=data,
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

    @classmethod
    def from_json(cls, data: dict[str, Any], prompt: str = "") -> PromptResult:
        return cls(
            prompt=str(data.get("prompt", prompt)),
            found=bool(data.get("found", False)),
            presence=float(data.get("presence", 0.0)),
            grasps=tuple(Grasp.from_json(g) for g in data.get("grasps", [])),
            text_cached=data.get("text_cached"),
        )


@dataclass(frozen=True)
class GraspResult:
    """A whole `POST /grasp` answer. For a single prompt `results` has one entry and the
    shortcuts `found`, `presence` and `grasps` read it; for several prompts read `results`."""

    request_id: str
    model: str
    image_width: int
    image_height: int
    results: tuple[PromptResult, ...]
    timing_ms: dict[str, float]
    text_cached: bool | None
    raw: dict[str, Any] = field(compare=False, repr=False)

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
    def best(self) -> Grasp | None:
        return self.grasps[0] if self.grasps else None

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GraspResult:
        width, height = _image_size(data)
        if isinstance(data.get("results"), list):
            results = tuple(PromptResult.from_json(r) for r in data["results"])
        else:
            results = (PromptResult.from_json(data),)
        model = data.get("model", "")
        if isinstance(model, dict):
            model = f"{model.get('name', '')}:{model.get('version', '')}".strip(":")
        timing = {str(k): float(v) for k, v in (data.get("timing_ms") or {}).items()}
        return cls(
            request_id=str(data.get("request_id", "")),
            model=str(model),
            image_width=width,
            image_height=height,
            results=results,
            timing_ms=timing,
            text_cached=data.get("text_cached"),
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


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _image_size(data: dict[str, Any]) -> tuple[int, int]:
    image = data.get("image")
    if isinstance(image, dict):
        return int(image.get("width", 0)), int(image.get("height", 0))
    return int(data.get("image_width", data.get("width", 0))), int(
        data.get("image_height", data.get("height", 0))
    )
