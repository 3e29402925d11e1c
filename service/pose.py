"""3D grasp poses from an aligned depth image: intrinsics, back-projection, metric gripper limits.

What a robot needs on top of the 2D rectangles of ``POST /grasp``: for each grasp a position in
metres in the camera optical frame, a top-down orientation quaternion and the gripper opening in
metres. Numpy only; service.engine hands its gripper filter and
pose function to maskgrasp.pipeline as request options, which runs them after the model.

Frames and conventions (docs/robot.md says more):

* camera optical frame (REP 103 ``*_optical``): x right, y down, z forward along the optical axis;
* grasp frame: x = closing axis (fingers move along it), y = jaw axis, z = approach direction,
  which is the camera's +z (top-down when the camera looks straight down at the table);
* quaternion order (x, y, z, w) as in geometry_msgs/Pose, with w >= 0;
* grasp pixels follow maskgrasp.geometry (pixel i covers [i, i + 1)), while camera intrinsics follow
  OpenCV/ROS (pixel centres at integers), hence the half-pixel shift in :func:`grasp_poses`.

Depth in metres comes from service/depth.py (16-bit PNG or .npy uploads); zero, negative and
non-finite depths are "no measurement".

Run ``python -m service.pose`` for a worked example on a synthetic plane.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maskgrasp.geometry import as_grasps, within_gripper_limits
from maskgrasp.pipeline_types import GripperFilter
from service.depth import DepthError, check_aligned, decode_depth

# The part of the rectangle whose depth is trusted: the fingers' ends touch the background and
# the jaw's edges may overhang the object, so only the central region is sampled.
INNER_FRACTION = 0.5
# Below this share of valid depth samples in the inner region the median says too little.
MIN_VALID_FRACTION = 0.2
# Sample grid over the inner region (odd counts, so the centre is one of the points).
SAMPLES_ALONG = 9
SAMPLES_ACROSS = 5

PoseStatus = Literal["ok", "no_valid_depth", "outside_depth_image"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the camera that took the image, in original-image pixels.

    `depth_scale` is metres per unit of an integer depth image (0.001 for millimetre PNGs); float
    depth (.npy) is already in metres and ignores it.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "depth_scale"):
            if not math.isfinite(getattr(self, name)):
                raise DepthError("invalid_intrinsics", f"{name} must be a finite number")
        if self.fx <= 0 or self.fy <= 0:
            raise DepthError("invalid_intrinsics", "fx and fy must be positive (pixels)")
        if self.depth_scale <= 0:
            raise DepthError("invalid_intrinsics", "depth_scale must be positive (metres per unit)")

    @classmethod
    def from_fields(cls, fields: dict[str, object]) -> CameraIntrinsics | None:
        """Intrinsics from form/JSON fields; None when none of fx, fy, cx, cy is given."""
        names = ("fx", "fy", "cx", "cy")
        given = [name for name in names if fields.get(name) not in (None, "")]
        if not given:
            return None
        missing = [name for name in names if name not in given]
        if missing:
            raise DepthError(
                "invalid_intrinsics", f"intrinsics need fx, fy, cx, cy; missing {missing}"
            )
        values: dict[str, float] = {}
        for name in (*names, "depth_scale"):
            raw = fields.get(name)
            if raw in (None, ""):
                continue
            try:
                values[name] = float(raw)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise DepthError("invalid_intrinsics", f"{name} must be a number") from None
        return cls(**values)


class Position(TypedDict):
    x: float
    y: float
    z: float


class Quaternion(TypedDict):
    x: float
    y: float
    z: float
    w: float


class Pose(TypedDict):
    position: Position
    orientation: Quaternion
    opening_m: float
    jaw_m: float


class GraspPose(TypedDict):
    pose: Pose | None
    pose_status: PoseStatus
    depth_valid_fraction: float


def yaw_quaternion(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Top-down grasp orientation (N, 4) as (x, y, z, w) in the camera optical frame.

    The grasp's closing axis is (cos a, -sin a) in the image; in the optical frame (y down) that
    is a rotation about +z by -a, so the quaternion is (0, 0, sin(-a/2), cos(-a/2)).
    """
    angle = np.atleast_1d(np.asarray(angle_rad, dtype=np.float64))
    half = -angle / 2
    quaternion = np.zeros((len(angle), 4))
    quaternion[:, 2] = np.sin(half)
    quaternion[:, 3] = np.cos(half)
    # q and -q are the same rotation; w >= 0 keeps the answer unique.
    quaternion[quaternion[:, 3] < 0] *= -1
    return quaternion


def metric_lengths(
    grasps: ArrayLike, depth_m: ArrayLike, intrinsics: CameraIntrinsics
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Opening and jaw size (N,) in metres of grasps seen at depth `depth_m` (N,).

    A pixel step (du, dv) at depth z spans (du z / fx, dv z / fy) metres, so with fx != fy the
    length depends on the rectangle's angle.
    """
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    z = np.asarray(depth_m, dtype=np.float64)
    cos, sin = np.cos(array[:, 4]), np.sin(array[:, 4])
    opening = array[:, 2] * z * np.hypot(cos / intrinsics.fx, sin / intrinsics.fy)
    jaw = array[:, 3] * z * np.hypot(sin / intrinsics.fx, cos / intrinsics.fy)
    return opening, jaw


def inner_region_samples(
    grasps: ArrayLike, depth_m: NDArray[np.floating], inner_fraction: float = INNER_FRACTION
) -> NDArray[np.float64]:
    """Depths (N, S) at a fixed grid of S points over each grasp's central region, NaN if missing.

    The grid spans `inner_fraction` of the opening and of the jaw, always holds the centre, and
    is the same for every grasp so that all candidates of a request are sampled in one numpy
    step (the gripper-limit filter runs on hundreds of them). Points outside the image count
    as missing.
    """
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    height, width = depth_m.shape
    along = np.linspace(-0.5, 0.5, SAMPLES_ALONG) * inner_fraction  # (A,) fractions of w
    across = np.linspace(-0.5, 0.5, SAMPLES_ACROSS) * inner_fraction  # (C,) fractions of h
    along_grid, across_grid = (grid.reshape(-1) for grid in np.meshgrid(along, across))  # (S,)
    x, y, w, h, angle = (column[:, None] for column in array.T)  # (N, 1) each
    # Closing axis (cos a, -sin a), jaw axis (sin a, cos a), as in maskgrasp.geometry.
    points_x = x + along_grid * w * np.cos(angle) + across_grid * h * np.sin(angle)  # (N, S)
    points_y = y - along_grid * w * np.sin(angle) + across_grid * h * np.cos(angle)  # (N, S)
    columns, rows = np.floor(points_x).astype(np.int64), np.floor(points_y).astype(np.int64)
    inside = (columns >= 0) & (columns < width) & (rows >= 0) & (rows < height)
    samples = np.full(columns.shape, np.nan)
    samples[inside] = depth_m[rows[inside], columns[inside]]
    samples[~(samples > 0)] = np.nan  # NaN stays NaN; zero and negative readings become NaN
    return samples


def depth_estimates(
    grasps: ArrayLike,
    depth_m: NDArray[np.floating],
    inner_fraction: float = INNER_FRACTION,
    min_valid_fraction: float = MIN_VALID_FRACTION,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Robust depth (N,) of each grasp, NaN when unsupported, and the valid share of samples (N,).

    The median of the valid samples: holes, speckle and a few background pixels do not move it.
    """
    samples = inner_region_samples(grasps, depth_m, inner_fraction)
    if samples.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    valid_fraction = np.isfinite(samples).mean(axis=1)
    supported = valid_fraction >= max(min_valid_fraction, 1e-9)
    # Row-wise median of the valid samples via one sort (NaN sorts last); np.nanmedian loops
    # in Python over rows and costs ~50 ms for a thousand candidates.
    ordered = np.sort(samples, axis=1)  # (N, S)
    counts = np.isfinite(samples).sum(axis=1)  # (N,)
    rows = np.arange(len(samples))
    low = ordered[rows, np.maximum(counts - 1, 0) // 2]
    high = ordered[rows, counts // 2]
    depth = np.where(supported, (low + high) / 2, np.nan)
    return depth, valid_fraction


def grasp_poses(
    grasps: ArrayLike,
    depth_m: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
    inner_fraction: float = INNER_FRACTION,
    min_valid_fraction: float = MIN_VALID_FRACTION,
) -> list[GraspPose]:
    """3D pose of each grasp (N, 5) in original-image pixels, from aligned depth (H, W) metres.

    Depth is the median of valid readings over the rectangle's inner region; a grasp whose
    region holds too few readings gets ``pose: None`` and a status saying why.
    """
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    height, width = depth_m.shape
    depth, valid_fraction = depth_estimates(array, depth_m, inner_fraction, min_valid_fraction)
    quaternions = yaw_quaternion(array[:, 4]) if len(array) else np.zeros((0, 4))
    openings, jaws = metric_lengths(array, depth, intrinsics)
    # Grasp pixels put pixel centres at i + 0.5, intrinsics at i.
    position_x = (array[:, 0] - 0.5 - intrinsics.cx) * depth / intrinsics.fx
    position_y = (array[:, 1] - 0.5 - intrinsics.cy) * depth / intrinsics.fy
    results: list[GraspPose] = []
    for index, (x, y) in enumerate(array[:, :2]):
        share = float(valid_fraction[index])
        if not (0 <= x < width and 0 <= y < height):
            results.append(
                {"pose": None, "pose_status": "outside_depth_image", "depth_valid_fraction": share}
            )
        elif not np.isfinite(depth[index]):
            results.append(
                {"pose": None, "pose_status": "no_valid_depth", "depth_valid_fraction": share}
            )
        else:
            quaternion = quaternions[index]
            pose: Pose = {
                "position": {
                    "x": float(position_x[index]),
                    "y": float(position_y[index]),
                    "z": float(depth[index]),
                },
                "orientation": {
                    "x": float(quaternion[0]),
                    "y": float(quaternion[1]),
                    "z": float(quaternion[2]),
                    "w": float(quaternion[3]),
                },
                "opening_m": float(openings[index]),
                "jaw_m": float(jaws[index]),
            }
            results.append({"pose": pose, "pose_status": "ok", "depth_valid_fraction": share})
    return results


def exceeds_opening(poses: list[GraspPose], max_opening_m: float | None) -> NDArray[np.bool_]:
    """Which grasps are known to open wider than the gripper can (N,) bool.

    A grasp without a pose has no measured opening, so it is not dropped here; it keeps its
    ``pose_status`` flag and the robot cannot execute it anyway.
    """
    flags = np.zeros(len(poses), dtype=bool)
    if max_opening_m is None:
        return flags
    for index, result in enumerate(poses):
        pose = result["pose"]
        flags[index] = pose is not None and pose["opening_m"] > max_opening_m
    return flags


def metric_gripper_filter(
    depth_m: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
    max_opening_m: float | None = None,
    min_jaw_m: float | None = None,
) -> GripperFilter:
    """A `gripper_filter` request option (maskgrasp.pipeline): keep grasps (M, 5) it can execute.

    Runs on every candidate before NMS and top-k, so a request still gets top_k executable
    grasps. Same depth estimate as :func:`grasp_poses`; grasps without depth are kept (they are
    flagged later, not silently dropped).
    """

    def keep(grasps: NDArray[np.float64]) -> NDArray[np.bool_]:
        depth, _ = depth_estimates(grasps, depth_m)
        openings, jaws = metric_lengths(grasps, depth, intrinsics)
        unknown = ~np.isfinite(depth)
        executable = within_gripper_limits(openings, jaws, max_opening_m, min_jaw_m)
        return np.asarray(executable | unknown, dtype=bool)

    return keep


@dataclass(frozen=True)
class DepthOptions:
    """What an uploaded depth image adds to a request (maskgrasp.pipeline.RequestOptions)."""

    gripper_filter: GripperFilter | None
    poses: Callable[[NDArray[np.float64]], list[GraspPose]] | None


def depth_options(
    depth_bytes: bytes,
    intrinsic_fields: dict[str, object],
    image_size: tuple[int, int],
    max_opening_m: float | None,
    *,
    max_pixels: int,
    max_bytes: int,
) -> DepthOptions:
    """Decode and check a request's depth upload against its image (width, height) and build
    the metric gripper filter and pose function; DepthError (a 4xx) when anything is wrong.

    Without intrinsics the depth is still decoded and checked, but nothing metric follows.
    """
    intrinsics = CameraIntrinsics.from_fields(intrinsic_fields)
    depth_m = decode_depth(
        depth_bytes,
        depth_scale=intrinsics.depth_scale if intrinsics else 0.001,
        max_pixels=max_pixels,
        max_bytes=max_bytes,
    )
    check_aligned(depth_m, *image_size)
    if intrinsics is None:
        return DepthOptions(None, None)
    camera = intrinsics
    gripper_filter = (
        metric_gripper_filter(depth_m, camera, max_opening_m) if max_opening_m is not None else None
    )
    return DepthOptions(gripper_filter, lambda grasps: grasp_poses(grasps, depth_m, camera))


if __name__ == "__main__":
    camera = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5)
    plane = np.full((480, 640), 0.75, dtype=np.float32)
    example = np.array([[400.0, 300.0, 60.0, 20.0, math.radians(30)]])
    print(grasp_poses(example, plane, camera)[0])
