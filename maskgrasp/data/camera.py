"""The camera of generator v2: a mildly tilted view of the table and a sensor's imperfections.

``tilt`` draws a homography from the flat table (where objects are placed, as in v1) to the
image: the far edge shrinks towards the top (keystone) and may leave a band of backdrop above
it, as when a camera looks down at a table from the front. ``warp_placed`` moves a placed
object's polygons and grasps through it (a grasp's centre is mapped, its opening and jaw
size follow the local stretch), so masks, parts and grasps stay exact. ``expose`` applies
lens blur, exposure and gamma, shot plus read noise and coarse colour noise.

Used by maskgrasp.data.scene_v2.
"""

from __future__ import annotations

import cv2
import numpy as np

from maskgrasp.data.shapes import PlacedObject
from maskgrasp.geometry import wrap_angle

TILT_PROBABILITY = 0.75


def tilt(rng: np.random.Generator, size: int) -> np.ndarray | None:
    """A table → image homography (3×3), or None for a straight top-down view."""
    if rng.random() >= TILT_PROBABILITY:
        return None
    keystone = rng.uniform(0.03, 0.14) * size
    far_edge = rng.uniform(0.0, 0.18) * size if rng.random() < 0.6 else 0.0
    spread = rng.uniform(0.0, 0.06) * size
    sway = rng.uniform(-0.03, 0.03) * size
    source = np.array([[0, 0], [size, 0], [size, size], [0, size]], np.float32)
    target = np.array(
        [
            [keystone + sway, far_edge],
            [size - keystone + sway, far_edge],
            [size + spread, size + spread],
            [-spread, size + spread],
        ],
        np.float32,
    )
    return np.asarray(cv2.getPerspectiveTransform(source, target), np.float64)


def _apply(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    mapped = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ homography.T
    return mapped[:, :2] / mapped[:, 2:3]


def warp_placed(placed: PlacedObject, homography: np.ndarray | None) -> PlacedObject:
    """`placed` seen through the camera: polygons and grasps in image pixels."""
    if homography is None:
        return placed
    polygons = [_apply(homography, polygon) for polygon in placed.polygons]
    grasps = placed.grasps.copy()
    if len(grasps):
        x, y, w, h, angle = (grasps[:, i] for i in range(5))
        closing = np.stack([np.cos(angle), -np.sin(angle)], axis=1)  # image vector, y down
        across = np.stack([closing[:, 1], -closing[:, 0]], axis=1)
        centre = np.stack([x, y], axis=1)
        ends = [_apply(homography, centre + sign * closing * (w[:, None] / 2)) for sign in (1, -1)]
        sides = [_apply(homography, centre + sign * across * (h[:, None] / 2)) for sign in (1, -1)]
        opening = ends[0] - ends[1]
        grasps[:, :2] = _apply(homography, centre)
        grasps[:, 2] = np.hypot(opening[:, 0], opening[:, 1])
        grasps[:, 3] = np.hypot(*(sides[0] - sides[1]).T)
        grasps[:, 4] = wrap_angle(np.arctan2(-opening[:, 1], opening[:, 0]))
    return PlacedObject(placed.model, polygons, grasps, placed.grasp_parts)


def view_table(table: np.ndarray, homography: np.ndarray | None, beyond: np.ndarray) -> np.ndarray:
    """The flat table top as the camera sees it, `beyond` where the table does not reach."""
    if homography is None:
        return table
    size = table.shape[0]
    seen = cv2.warpPerspective(table, homography, (size, size), flags=cv2.INTER_LINEAR)
    cover = cv2.warpPerspective(
        np.ones((size, size), np.float32), homography, (size, size), flags=cv2.INTER_LINEAR
    )
    return seen + beyond * (1 - cover[..., None])


def expose(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Lens blur, gamma, shot and read noise, colour noise: float 0..255 → uint8 RGB."""
    size = image.shape[0]
    frame = cv2.GaussianBlur(image.clip(0, 255).astype(np.uint8), (0, 0), rng.uniform(0.4, 1.1))
    gamma = rng.uniform(0.85, 1.15)
    levels = np.arange(256) / 255.0
    frame = cv2.LUT(frame, np.clip(255.0 * levels**gamma + 0.5, 0, 255).astype(np.uint8))
    # Shot noise grows with the square root of the signal, read noise does not: one table.
    read, shot = rng.uniform(1.0, 4.0), rng.uniform(0.0, 0.06)
    sigma = np.sqrt(read**2 + shot * 255.0 * levels).astype(np.float32)
    noise = sigma[cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY).astype(np.intp)]
    noise *= rng.standard_normal((size, size), dtype=np.float32)
    coarse = rng.uniform(0.0, 2.5) * rng.standard_normal(
        (size // 2, size // 2, 3), dtype=np.float32
    )
    chroma = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_NEAREST)
    exposed = frame.astype(np.float32)
    exposed += noise[..., None]
    exposed += chroma
    return exposed.clip(0, 255).astype(np.uint8)
