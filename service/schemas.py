"""Request and response models of ``POST /grasp``, as documented in openapi.json.

Coordinates follow maskgrasp/geometry.py (its module docstring is the reference): pixels of the
original image, origin top-left, y down; `width` is the gripper opening along the closing axis,
`height` the jaw size; `angle_rad` is the closing axis's direction from +x, counter-clockwise as
the image is displayed, wrapped to [-π/2, π/2). The handlers build plain dicts of this shape;
these models document it and validate JSON requests.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

CONVENTION = (
    "Pixels of the original image, origin top-left, y down (maskgrasp/geometry.py docstring)."
)
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _integral_number(value: Any) -> Any:
    # JSON Schema counts 3.0 as an integer; `true` and 2.5 stay refused by the strict int.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


JsonInteger = Annotated[int, BeforeValidator(_integral_number)]


class GraspJsonRequest(BaseModel):
    """The application/json body; `image` (and `depth`) are base64 or data URLs.

    Strict (a JSON string is not a number, `true` is not a count) and without nulls (a field
    is given or left out), as service/request_schema.py documents it.
    """

    model_config = ConfigDict(extra="forbid", strict=True)

    @model_validator(mode="before")
    @classmethod
    def no_nulls(cls, data: Any) -> Any:
        if isinstance(data, dict):
            nulls = sorted(str(key) for key, value in data.items() if value is None)
            if nulls:
                raise ValueError(f"fields may be left out but not null: {', '.join(nulls)}")
        return data

    image: str = Field(description="base64 JPEG/PNG/WebP/BMP (a data: URL is accepted too)")
    prompt: str | None = Field(
        default=None, description="one instruction; the answer has the single shape"
    )
    prompts: list[str] | None = Field(
        None, description="several instructions for one image; the answer carries `results`"
    )
    # Strict: JSON `true` or `2.0` is not a count.
    top_k: JsonInteger | None = Field(
        default=None, strict=True, description="grasps per prompt after NMS (default 5)"
    )
    votes: JsonInteger | None = Field(
        default=None,
        strict=True,
        description="shift vote: answer from this many shifted copies of the input (default 1)",
    )
    max_opening_px: FiniteFloat | None = Field(
        default=None, description="drop grasps wider than this"
    )
    min_jaw_px: FiniteFloat | None = Field(
        default=None, description="drop grasps whose jaw is shorter"
    )
    max_opening_m: FiniteFloat | None = Field(
        None, description="metric opening limit; needs depth and fx, fy, cx, cy"
    )
    depth: str | None = Field(
        None, description="base64 depth aligned to the image: 16-bit PNG or float32 .npy (metres)"
    )
    fx: FiniteFloat | None = None
    fy: FiniteFloat | None = None
    cx: FiniteFloat | None = None
    cy: FiniteFloat | None = None
    depth_scale: FiniteFloat | None = Field(default=None, description="metres per PNG unit (0.001)")
    attention: bool | None = Field(
        default=None,
        description="POST /grasp/visualize only: overlay the prompt's attention heat map "
        "(same as the query parameter); POST /grasp ignores it",
    )


class Point(BaseModel):
    x: float
    y: float


class Position(BaseModel):
    x: float
    y: float
    z: float


class Quaternion(BaseModel):
    x: float
    y: float
    z: float
    w: float


class Pose(BaseModel):
    """Camera optical frame (x right, y down, z forward), metres; see service/pose.py."""

    position: Position
    orientation: Quaternion
    opening_m: float
    jaw_m: float


class Grasp(BaseModel):
    rank: int = Field(description="1 = best")
    score: float = Field(
        description="calibrated probability that this grasp succeeds, 0..1 (voted: its mean "
        "over the copies, a copy without a matching grasp counting 0)"
    )
    center: Point = Field(description=CONVENTION)
    width: float = Field(description="opening: distance between the fingers, pixels")
    height: float = Field(description="jaw size: extent of each finger, pixels")
    angle_deg: float = Field(description="closing-axis angle, degrees, CCW as displayed")
    angle_rad: float = Field(description="closing-axis angle in [-pi/2, pi/2), CCW as displayed")
    corners: list[list[float]] = Field(
        description="four [x, y] corners in order around the rectangle (geometry.corners)"
    )
    pose: Pose | None = Field(default=None, description="only when depth and intrinsics are given")
    pose_status: Literal["ok", "no_valid_depth", "outside_depth_image"] | None = None
    depth_valid_fraction: float | None = None


class PromptAnswer(BaseModel):
    prompt: str
    found: bool = Field(description="presence >= presence_threshold; when false `grasps` is empty")
    presence: float = Field(description="calibrated probability that the target is in the image")
    grasps: list[Grasp] = Field(description="ranked by score, after gripper limits, NMS, top_k")
    text_cached: bool = Field(description="the prompt's text embedding came from the cache")
    dropped_by_gripper_limits: int = Field(description="candidates the gripper cannot execute")
    candidates: int = Field(description="proposals inside the image before limits and NMS")


class ModelRef(BaseModel):
    name: str
    version: str
    interim: bool


class ImageSize(BaseModel):
    width: int
    height: int


class Timing(BaseModel):
    decode: float = Field(description="image (and depth) decoding and letterboxing, ms")
    text: float = Field(description="text embeddings (cache or encoder), ms")
    model: float = Field(description="image encoder + grasp decoder, ms")
    postprocess: float = Field(description="calibration, mapping, gripper limits, NMS, poses, ms")
    total: float = Field(description="whole request inside the service, ms")


class GraspResponse(PromptAnswer):
    """The answer to a single `prompt`."""

    request_id: str
    model: ModelRef
    image: ImageSize
    presence_threshold: float
    votes: int = Field(description="copies of the input the answer was voted over (1: no vote)")
    timing_ms: Timing


class MultiGraspResponse(BaseModel):
    """The answer to `prompts` (or repeated `prompt` fields): one entry per prompt, in order."""

    request_id: str
    model: ModelRef
    image: ImageSize
    presence_threshold: float
    votes: int = Field(description="copies of the input the answer was voted over (1: no vote)")
    results: list[PromptAnswer]
    timing_ms: Timing
