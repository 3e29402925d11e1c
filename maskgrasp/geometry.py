"""Grasp rectangle geometry in numpy: the one place that defines the grasp convention.

Used by evaluation (maskgrasp.metrics), the data generator and loader, the exported-model
runtime and the HTTP service, so it must stay free of torch.

The grasp convention
--------------------
A grasp is a rotated rectangle stored as a float array ``(x, y, w, h, angle_rad)``:

* ``x`` is the column and ``y`` the row of the rectangle's centre, in pixels of the image the
  grasp refers to; the origin is the top-left corner and the y axis points down. Coordinates
  are continuous: pixel (column i, row j) covers [i, i+1) × [j, j+1), so the centre of the
  top-left pixel is (0.5, 0.5) (camera intrinsics put pixel centres at integers, hence the
  half-pixel shift in service/pose.py).
* ``w`` is the *opening*: the distance between the two fingers, measured along the gripper's
  closing axis. ``h`` is the *jaw size*: the extent of each finger, perpendicular to it.
  Both are in pixels.
* ``angle_rad`` is the direction of the closing (``w``) axis, measured from the image's +x axis
  and positive **counter-clockwise as the image is displayed** (from +x towards the top of the
  picture, i.e. towards -y). A parallel gripper is symmetric under a half turn, so angles are
  wrapped to ``[-pi/2, pi/2)`` and compared modulo pi. In image coordinates the closing axis is
  the unit vector ``(cos a, -sin a)`` and the jaw axis ``(sin a, cos a)``.

Grasp-Anything labels are ``(quality, x, y, w, h, theta_deg)`` with the same x, y, w, h and
``theta_deg = -degrees(angle_rad)``: the label angle turns the other way (clockwise as displayed,
the mathematical sense once y points down), which is why the published loaders flip its sign
when they build the rectangle. :func:`from_grasp_anything` and :func:`to_grasp_anything` convert.

Run ``python -m maskgrasp.geometry`` for a quick self-check of the conversions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

HALF_PI = math.pi / 2


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi/2, pi/2): a grasp and its half-turn are the same grasp."""
    angle = np.asarray(angle_rad, dtype=np.float64)
    return np.mod(angle + HALF_PI, math.pi) - HALF_PI


def angle_difference(a_rad: ArrayLike, b_rad: ArrayLike) -> FloatArray:
    """Absolute difference of grasp angles modulo pi, in [0, pi/2]."""
    difference = np.abs(wrap_angle(np.asarray(a_rad, dtype=np.float64) - np.asarray(b_rad)))
    return np.asarray(difference, dtype=np.float64)


def as_grasps(grasps: ArrayLike) -> FloatArray:
    """View any (5,) or (N, 5) array-like as an (N, 5) float64 array of grasps."""
    array = np.asarray(grasps, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError(f"grasps must have shape (5,) or (N, 5), got {array.shape}")
    return array


def from_grasp_anything(labels: ArrayLike) -> FloatArray:
    """Grasp-Anything labels (N, 6) with quality or (N, 5) without → our grasps (N, 5)."""
    array = np.asarray(labels, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] not in (5, 6):
        raise ValueError(f"Grasp-Anything labels must be (N, 5) or (N, 6), got {array.shape}")
    if array.shape[1] == 6:
        array = array[:, 1:]
    grasps = array.copy()
    grasps[:, 4] = wrap_angle(-np.deg2rad(array[:, 4]))
    return grasps


def to_grasp_anything(grasps: ArrayLike, quality: ArrayLike | None = None) -> FloatArray:
    """Our grasps (N, 5) → Grasp-Anything labels: (N, 5), or (N, 6) when quality is given."""
    array = as_grasps(grasps).copy()
    array[:, 4] = -np.rad2deg(array[:, 4])
    if quality is None:
        return array
    quality_column = np.broadcast_to(np.asarray(quality, dtype=np.float64), (len(array),))
    return np.concatenate([quality_column[:, None], array], axis=1)


def corners(grasps: ArrayLike) -> FloatArray:
    """Rectangle corners (N, 4, 2) as (x, y), in order around the rectangle.

    Corner 0→1 runs along the closing axis on one jaw, 1→2 along that finger, 2→3 back along the
    closing axis on the other side; the two jaws are the edges 1→2 and 3→0.
    """
    array = as_grasps(grasps)
    x, y, w, h, angle = array.T
    cos, sin = np.cos(angle), np.sin(angle)
    # Half the closing axis (w/2)·(cos, -sin) and half the jaw axis (h/2)·(sin, cos), each
    # coordinate written into one array: the service's NMS calls this per request, and seven
    # np.stack calls cost more than the arithmetic (same float operations, same values).
    half_w_x, half_w_y = (w / 2) * cos, (w / 2) * -sin
    half_h_x, half_h_y = (h / 2) * sin, (h / 2) * cos
    points = np.empty((len(array), 4, 2), dtype=np.float64)
    points[:, 0, 0], points[:, 0, 1] = x - half_w_x - half_h_x, y - half_w_y - half_h_y
    points[:, 1, 0], points[:, 1, 1] = x + half_w_x - half_h_x, y + half_w_y - half_h_y
    points[:, 2, 0], points[:, 2, 1] = x + half_w_x + half_h_x, y + half_w_y + half_h_y
    points[:, 3, 0], points[:, 3, 1] = x - half_w_x + half_h_x, y - half_w_y + half_h_y
    return points


def from_corners(points: ArrayLike) -> FloatArray:
    """Rectangle corners (N, 4, 2) as (x, y), in :func:`corners`' order → our grasps (N, 5).

    The inverse of :func:`corners`, and the reading of the Cornell grasp files (GR-ConvNet's
    loader): the first edge 0→1 runs along the closing axis, so its length is the opening and
    its direction the angle; the edge 1→2 is the jaw. The centre is the corners' mean.
    """
    array = np.asarray(points, dtype=np.float64)
    if array.ndim == 2:
        array = array[None]
    if array.ndim != 3 or array.shape[1:] != (4, 2):
        raise ValueError(f"corners must have shape (4, 2) or (N, 4, 2), got {array.shape}")
    closing = array[:, 1] - array[:, 0]  # (N, 2)
    jaw = array[:, 2] - array[:, 1]  # (N, 2)
    centre = array.mean(axis=1)  # (N, 2)
    # y points down: -dy is "up" as displayed, which makes the angle counter-clockwise.
    angle = wrap_angle(np.arctan2(-closing[:, 1], closing[:, 0]))
    return np.stack(
        [centre[:, 0], centre[:, 1], np.hypot(*closing.T), np.hypot(*jaw.T), angle], axis=1
    )


_NEXT_CORNER = np.array([1, 2, 3, 0])  # a rectangle's corners in order, each one's successor


def _counter_clockwise(points: FloatArray) -> FloatArray:
    """Rectangles' corners (N, 4, 2) in counter-clockwise order (x right, y up: positive
    shoelace area); those listed the other way are reversed."""
    following = points[:, _NEXT_CORNER]
    area = (points[..., 0] * following[..., 1] - following[..., 0] * points[..., 1]).sum(axis=1)
    return np.where((area < 0)[:, None, None], points[:, ::-1], points)


def _intersection_areas(first: FloatArray, second: FloatArray) -> FloatArray:
    """Areas of the intersections of rectangles (any convex quadrilaterals), pair by pair:
    corners (N, 4, 2) × (N, 4, 2) → (N,).

    Green's theorem: the intersection's boundary is the part of each one's boundary inside the
    other, so its area is the sum of those parts' shoelace terms cross(start, end) / 2. Each
    edge is clipped to the other quadrilateral by Cyrus–Beck (t in [low, high] of start +
    t·step), all pairs and both ways at once in fixed-shape numpy: the shift vote's and the
    evaluation's thousands of pairs cost microseconds each. A boundary the two share is counted
    once: on the first's edges where it runs the same way as the second's, never on the
    second's."""
    pairs = len(first)
    first, second = _counter_clockwise(first), _counter_clockwise(second)
    edges_of, inside_of = np.concatenate([first, second]), np.concatenate([second, first])
    closed = (np.arange(2 * pairs) < pairs)[:, None]  # (2N, 1): the first's edges
    start_x, start_y = edges_of[..., 0], edges_of[..., 1]  # (2N, 4) each
    step_x = start_x[:, _NEXT_CORNER] - start_x
    step_y = start_y[:, _NEXT_CORNER] - start_y
    low, high = np.zeros_like(start_x), np.ones_like(start_x)
    outside = np.zeros(start_x.shape, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for corner in range(4):
            corner_x, corner_y = inside_of[:, corner, 0:1], inside_of[:, corner, 1:2]  # (2N, 1)
            following = inside_of[:, _NEXT_CORNER[corner]]
            side_x, side_y = following[:, 0:1] - corner_x, following[:, 1:2] - corner_y
            # n + t·d ≥ 0: start + t·step is left of (inside) this edge of the other.
            n = side_x * (start_y - corner_y) - side_y * (start_x - corner_x)  # (2N, 4)
            d = side_x * step_y - side_y * step_x
            crossing = -n / d  # ±inf or nan where parallel (d = 0): not used there
            low = np.where(d > 0, np.maximum(low, crossing), low)
            high = np.where(d < 0, np.minimum(high, crossing), high)
            on_line_kept = closed & (side_x * step_x + side_y * step_y > 0)
            outside |= (d == 0) & ((n < 0) | ((n == 0) & ~on_line_kept))
    kept = (low < high) & ~outside
    first_x, first_y = start_x + low * step_x, start_y + low * step_y
    last_x, last_y = start_x + high * step_x, start_y + high * step_y
    terms = np.where(kept, first_x * last_y - last_x * first_y, 0.0).sum(axis=1) / 2  # (2N,)
    return np.maximum(terms[:pairs] + terms[pairs:], 0.0)


def rotated_iou_pairs(first: ArrayLike, second: ArrayLike) -> FloatArray:
    """IoU of rotated rectangles pair by pair: `first` (N, 5) with `second` (N, 5) → (N,).

    Exact (`_intersection_areas`); pairs whose bounding circles do not touch are 0 without
    clipping, which is most pairs of a picture's grasps."""
    left, right = as_grasps(first), as_grasps(second)
    if left.shape != right.shape:
        raise ValueError(f"IoU pairs need equal counts, got {left.shape} and {right.shape}")
    result = np.zeros(len(left), dtype=np.float64)
    reach = (np.hypot(left[:, 2], left[:, 3]) + np.hypot(right[:, 2], right[:, 3])) / 2
    touching = np.nonzero(np.hypot(*(left[:, :2] - right[:, :2]).T) < reach)[0]
    if len(touching) == 0:
        return result
    left, right = left[touching], right[touching]
    intersection = _intersection_areas(corners(left), corners(right))  # (T,)
    union = left[:, 2] * left[:, 3] + right[:, 2] * right[:, 3] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        result[touching] = np.where(union > 0, intersection / union, 0.0)
    return result


def rotated_iou(grasp: ArrayLike, others: ArrayLike) -> FloatArray:
    """IoU of one rotated rectangle (5,) with each of `others` (N, 5) → (N,)."""
    candidates = as_grasps(others) if np.size(others) else np.zeros((0, 5))
    reference = np.broadcast_to(as_grasps(grasp)[0], candidates.shape)
    return rotated_iou_pairs(reference, candidates)


def rotated_iou_matrix(first: ArrayLike, second: ArrayLike) -> FloatArray:
    """Pairwise IoU (N, M) between two sets of grasps, in one `rotated_iou_pairs` call."""
    left = as_grasps(first) if np.size(first) else np.zeros((0, 5))
    right = as_grasps(second) if np.size(second) else np.zeros((0, 5))
    rows, columns = np.meshgrid(np.arange(len(left)), np.arange(len(right)), indexing="ij")
    overlaps = rotated_iou_pairs(left[rows.ravel()], right[columns.ravel()])
    return overlaps.reshape(len(left), len(right))


def rotated_nms(
    grasps: ArrayLike,
    scores: ArrayLike,
    iou_threshold: float = 0.3,
    angle_threshold_deg: float | None = None,
    max_keep: int | None = None,
) -> NDArray[np.int64]:
    """Greedy non-maximum suppression of rotated rectangles; returns kept indices, best first.

    A lower-scored grasp is suppressed when its IoU with a kept one exceeds `iou_threshold`
    (and, when `angle_threshold_deg` is given, only if their angles are also that close).
    """
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    score_array = np.asarray(scores, dtype=np.float64).reshape(-1)
    order = np.argsort(-score_array, kind="stable")
    if max_keep is not None and max_keep <= 1:
        return np.asarray(order[: max(max_keep, 0)], dtype=np.int64)
    # A grasp's fate depends only on the better-scored ones, so the greedy pass over the best
    # `limit` is exact for them: widen it only while it keeps fewer than max_keep.
    limit = len(order) if max_keep is None else min(len(order), 4 * max_keep)
    while True:
        kept = _greedy(array[order[:limit]], iou_threshold, angle_threshold_deg, max_keep)
        if limit == len(order) or (max_keep is not None and len(kept) >= max_keep):
            return np.asarray(order[kept], dtype=np.int64)
        limit = min(len(order), 2 * limit)


def _greedy(
    ranked: FloatArray,
    iou_threshold: float,
    angle_threshold_deg: float | None,
    max_keep: int | None,
) -> NDArray[np.int64]:
    """Greedy NMS of grasps (N, 5) already in score order → positions kept, best first. Every
    pair's IoU at once (one vectorised clip, each unordered pair once), then one pass."""
    upper = np.triu_indices(len(ranked), 1)
    close = np.zeros((len(ranked), len(ranked)), dtype=bool)
    close[upper] = rotated_iou_pairs(ranked[upper[0]], ranked[upper[1]]) > iou_threshold
    if angle_threshold_deg is not None:
        turn = angle_difference(ranked[upper[0], 4], ranked[upper[1], 4])
        close[upper] &= np.rad2deg(turn) <= angle_threshold_deg
    suppressed = np.zeros(len(ranked), dtype=bool)
    kept: list[int] = []
    for index in range(len(ranked)):
        if suppressed[index]:
            continue
        kept.append(index)
        if max_keep is not None and len(kept) >= max_keep:
            break
        suppressed |= close[index]  # the upper triangle: only worse-scored grasps
    return np.asarray(kept, dtype=np.int64)


def _scaled_side(side: int, scale: float) -> int:
    # At least one pixel: a 9000x10 strip would otherwise scale to a zero-height image.
    return max(1, round(side * scale))


# How a picture becomes the model input (the card's preprocess.resize).
SQUARE = "letterbox"  # into an S×S square, the longer side to S
FRAME = "frame"  # the shorter side to S, the input as wide as the picture needs (up to 2S)
RESIZE_MODES = (SQUARE, FRAME)
FRAME_MULTIPLE = 32  # input sides of a frame fit: multiples of the backbone's coarsest stride
FRAME_MAX_ASPECT = 2  # input sides of a frame fit: S to 2S


@dataclass(frozen=True)
class Letterbox:
    """An aspect-preserving resize of a `width`×`height` picture into the model input.

    The picture is scaled by `scale` and pasted at (`pad_x`, `pad_y`) into an
    `input_width`×`input_height` input; the rest is padding. Uniform scaling keeps rectangles
    rectangular and angles unchanged, which a plain non-uniform resize would not. `size` is the
    model's reference side S (its training input was S×S).

    `fit(..., SQUARE)` makes the S×S square of training. `FRAME` scales the shorter side to S, so a
    640×480 camera frame reaches the model at the scale of a square training picture rather
    than shrunk by 3/4 into a square (which changed the top-1 grasp on most prompts,
    bench.sampling); its input is S tall and as wide as the frame needs, rounded up to
    FRAME_MULTIPLE, at most FRAME_MAX_ASPECT × S (a wider picture is scaled to fit that).
    """

    width: int
    height: int
    size: int
    scale: float
    pad_x: float
    pad_y: float
    input_width: int
    input_height: int

    @classmethod
    def fit(cls, width: int, height: int, size: int, resize: str = SQUARE) -> Letterbox:
        if width <= 0 or height <= 0 or size <= 0:
            raise ValueError(f"letterbox needs positive sizes, got {width}x{height} -> {size}")
        if resize == SQUARE:
            scale = size / max(width, height)
            input_width = input_height = size
        elif resize == FRAME:
            if size % FRAME_MULTIPLE:
                raise ValueError(f"a frame fit needs S a multiple of {FRAME_MULTIPLE}, got {size}")
            longest = FRAME_MAX_ASPECT * size
            scale = min(size / min(width, height), longest / max(width, height))

            def side(length: int) -> int:
                rounded = -(-_scaled_side(length, scale) // FRAME_MULTIPLE) * FRAME_MULTIPLE
                return min(max(size, rounded), longest)

            input_width, input_height = side(width), side(height)
        else:
            raise ValueError(f"resize must be one of {RESIZE_MODES}, got {resize!r}")
        scaled_width, scaled_height = _scaled_side(width, scale), _scaled_side(height, scale)
        return cls(
            width=width,
            height=height,
            size=size,
            scale=scale,
            pad_x=(input_width - scaled_width) // 2,
            pad_y=(input_height - scaled_height) // 2,
            input_width=input_width,
            input_height=input_height,
        )

    @property
    def scaled_size(self) -> tuple[int, int]:
        """(width, height) of the image once scaled, before padding."""
        return _scaled_side(self.width, self.scale), _scaled_side(self.height, self.scale)

    def to_model(self, grasps: ArrayLike) -> FloatArray:
        """Grasps in original-image pixels → model-input pixels."""
        array = as_grasps(grasps).copy() if np.size(grasps) else np.zeros((0, 5))
        array[:, 0] = array[:, 0] * self.scale + self.pad_x
        array[:, 1] = array[:, 1] * self.scale + self.pad_y
        array[:, 2:4] *= self.scale
        return array

    def to_original(self, grasps: ArrayLike) -> FloatArray:
        """Grasps in model-input pixels → original-image pixels."""
        array = as_grasps(grasps).copy() if np.size(grasps) else np.zeros((0, 5))
        array[:, 0] = (array[:, 0] - self.pad_x) / self.scale
        array[:, 1] = (array[:, 1] - self.pad_y) / self.scale
        array[:, 2:4] /= self.scale
        return array


def within_gripper_limits(
    openings: ArrayLike, jaws: ArrayLike, max_opening: float | None, min_jaw: float | None
) -> NDArray[np.bool_]:
    """Which grasps a gripper can execute: opening ≤ `max_opening` and jaw ≥ `min_jaw`."""
    opening_array = np.asarray(openings, dtype=np.float64)
    keep = np.ones(opening_array.shape, dtype=bool)
    if max_opening is not None:
        keep &= opening_array <= max_opening
    if min_jaw is not None:
        keep &= np.asarray(jaws, dtype=np.float64) >= min_jaw
    return keep


def centres_inside(grasps: ArrayLike, width: int, height: int) -> NDArray[np.bool_]:
    """Which grasp centres fall inside a `width`×`height` image (drops letterbox-padding grasps)."""
    array = as_grasps(grasps) if np.size(grasps) else np.zeros((0, 5))
    return (array[:, 0] >= 0) & (array[:, 0] < width) & (array[:, 1] >= 0) & (array[:, 1] < height)


if __name__ == "__main__":
    example = np.array([[1.0, 100.0, 50.0, 40.0, 10.0, 30.0]])
    ours = from_grasp_anything(example)
    print("Grasp-Anything", example[0], "-> ours", ours[0])
    print("back", to_grasp_anything(ours, quality=1.0)[0])
    print("corners", corners(ours)[0])
    print("self IoU", rotated_iou(ours[0], ours)[0])
