"""3D grasp poses from an aligned depth image: depth decoding, intrinsics, back-projection.

What a robot needs on top of the 2D rectangles of ``POST /grasp``: for each grasp a position in
metres in the camera optical frame, a top-down orientation quaternion and the gripper opening in
metres. Numpy only (Pillow for 16-bit PNG depth); service.engine hands its gripper filter and
pose function to maskgrasp.pipeline as request options, which runs them after the model.

Frames and conventions (docs/robot.md says more):

* camera optical frame (REP 103 ``*_optical``): x right, y down, z forward along the optical axis;
* grasp frame: x = closing axis (fingers move along it), y = jaw axis, z = approach direction,
  which is the camera's +z (top-down when the camera looks straight down at the table);
* quaternion order (x, y, z, w) as in geometry_msgs/Pose, with w >= 0;
* grasp pixels follow maskgrasp.geometry (pixel i covers [i, i + 1)), while camera intrinsics follow
  OpenCV/ROS (pixel centres at integers), hence the half-pixel shift in :func:`grasp_poses`.

Depth uploads: a 16-bit PNG (units of ``depth_scale`` metres, 0.001 = millimetres) or a float32
``.npy`` in metres. Zero, negative and non-finite depths are "no measurement".

Run ``python -m service.pose`` for a worked example on a synthetic plane.
"""

from __future__ import annotations

import io
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image

from maskgrasp.geometry import as_grasps, within_gripper_limits

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NPY_MAGIC = b"\x93NUMPY"
# A real .npy header is ~128 bytes; refusing long ones stops a crafted header from costing time.
NPY_MAX_HEADER_BYTES = 4096
# The part of the rectangle whose depth is trusted: the fingers' ends touch the background and
# the jaw's edges may overhang the object, so only the central region is sampled.
INNER_FRACTION = 0.5
# Below this share of valid depth samples in the inner region the median says too little.
MIN_VALID_FRACTION = 0.2
# Sample grid over the inner region (odd counts, so the centre is one of the points).
SAMPLES_ALONG = 9
SAMPLES_ACROSS = 5

PoseStatus = Literal["ok", "no_valid_depth", "outside_depth_image"]


class DepthError(ValueError):
    """A depth upload or intrinsics that cannot be used; `status_code` is the HTTP answer."""

    def __init__(self, code: str, message: str, status_code: int = 422) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status_code = status_code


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


def decode_depth(
    data: bytes,
    depth_scale: float = 0.001,
    max_pixels: int = 4096 * 4096,
    max_bytes: int = 64 << 20,
) -> NDArray[np.float32]:
    """Depth upload (16-bit PNG or .npy) → (H, W) float32 metres, NaN where there is no reading.

    Sizes are checked from the header before anything is decoded.
    """
    if len(data) > max_bytes:
        raise DepthError("depth_too_large", f"depth upload is over {max_bytes} bytes", 413)
    if data.startswith(PNG_MAGIC):
        raw, is_integer = _decode_depth_png(data, max_pixels), True
    elif data.startswith(NPY_MAGIC):
        raw, is_integer = _decode_depth_npy(data, max_pixels)
    else:
        raise DepthError("invalid_depth", "depth must be a 16-bit PNG or a .npy array", 415)
    depth = raw.astype(np.float64) * depth_scale if is_integer else raw.astype(np.float64)
    # No reading (0), sensor error codes (negative) and NaN/inf all become NaN: never a depth.
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth.astype(np.float32)


def _png_header_size(data: bytes) -> tuple[int, int] | None:
    """Width and height from a PNG's IHDR chunk (bytes 16..24), or None if it has none."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _too_large(width: int, height: int, max_pixels: int) -> DepthError:
    return DepthError(
        "depth_too_large", f"depth is {width}x{height}, over {max_pixels} pixels", 413
    )


def _decode_depth_png(data: bytes, max_pixels: int) -> NDArray[np.generic]:
    # Checked on the raw header first: Pillow's own bomb guard would raise before we could
    # tell a too-large depth from a broken one.
    declared = _png_header_size(data)
    if declared is not None and declared[0] * declared[1] > max_pixels:
        raise _too_large(*declared, max_pixels)
    try:
        image = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError:
        raise DepthError("depth_too_large", f"depth is over {max_pixels} pixels", 413) from None
    except Exception as error:  # Pillow raises many kinds on a broken header
        raise DepthError("invalid_depth", f"depth PNG cannot be read: {error}") from None
    width, height = image.size
    if width * height > max_pixels:
        raise _too_large(width, height, max_pixels)
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DepthError(
            "invalid_depth", f"depth PNG must be 16-bit grayscale, got mode {image.mode}", 415
        )
    try:
        image.load()
    except Exception as error:
        raise DepthError("invalid_depth", f"depth PNG is truncated or corrupt: {error}") from None
    return np.asarray(image)


def _decode_depth_npy(data: bytes, max_pixels: int) -> tuple[NDArray[np.generic], bool]:
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            header = np.lib.format.read_array_header_1_0(
                stream, max_header_size=NPY_MAX_HEADER_BYTES
            )
        elif version in ((2, 0), (3, 0)):
            header = np.lib.format.read_array_header_2_0(
                stream, max_header_size=NPY_MAX_HEADER_BYTES
            )
        else:
            raise ValueError(f"unknown .npy version {version}")
    except ValueError as error:
        raise DepthError("invalid_depth", f"depth .npy header refused: {error}") from None
    shape, fortran_order, dtype = header
    if len(shape) != 2:
        raise DepthError("invalid_depth", f"depth .npy must be 2-D (H, W), got shape {shape}")
    if shape[0] * shape[1] > max_pixels:
        raise DepthError(
            "depth_too_large", f"depth is {shape[1]}x{shape[0]}, over {max_pixels} pixels", 413
        )
    if dtype.kind == "f" and dtype.itemsize in (4, 8):
        is_integer = False
    elif dtype.kind == "u" and dtype.itemsize == 2:
        is_integer = True
    else:
        raise DepthError(
            "invalid_depth", f"depth .npy must be float32 metres or uint16, got {dtype}"
        )
    if len(data) - stream.tell() != shape[0] * shape[1] * dtype.itemsize:
        raise DepthError("invalid_depth", "depth .npy data length does not match its header")
    stream.seek(0)
    array = np.load(stream, allow_pickle=False)
    return (np.asfortranarray(array) if fortran_order else array), is_integer


def check_aligned(depth_m: NDArray[np.floating], image_width: int, image_height: int) -> None:
    """Depth must be registered to the colour image pixel for pixel: same width and height."""
    height, width = depth_m.shape
    if (width, height) != (image_width, image_height):
        raise DepthError(
            "depth_not_aligned",
            f"depth is {width}x{height} but the image is {image_width}x{image_height}; "
            "send depth aligned (registered) to the colour image",
        )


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
) -> Callable[[NDArray[np.float64]], NDArray[np.bool_]]:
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


if __name__ == "__main__":
    camera = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5)
    plane = np.full((480, 640), 0.75, dtype=np.float32)
    example = np.array([[400.0, 300.0, 60.0, 20.0, math.radians(30)]])
    print(grasp_poses(example, plane, camera)[0])
