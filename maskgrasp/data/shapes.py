"""Drawing kit for procedural objects: polygons in an object's local frame, plus grasps.

An :class:`ObjectModel` is a list of filled polygons (each with a colour tone and an optional
semantic part name, or marked as a hole) and a list of grasps, all in the object's own frame
(pixels, x right, y down, centred near the origin). :func:`place` turns it into image
coordinates with a similarity transform. Angles follow maskgrasp.geometry: positive is
counter-clockwise as the image is displayed, so the closing axis of a grasp at angle ``a`` is
the image vector ``(cos a, -sin a)``.

The category builders live in maskgrasp.data.categories; nothing here knows about categories.
Run ``python -m maskgrasp.data.shapes`` to print a small example.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maskgrasp.geometry import wrap_angle

HALF_PI = math.pi / 2


@dataclass
class Primitive:
    """One filled polygon of an object."""

    polygon: np.ndarray  # float64 [P, 2], (x, y)
    tone: str  # which colour of the object instance paints it: main, accent, metal, ...
    part: str | None = None  # semantic part (e.g. "handle"); None for the unnamed body
    hole: bool = False  # cut out of the object instead of painted


@dataclass
class LocalGrasp:
    """A grasp in an object's frame: centre, closing-axis angle, opening, jaw size, part."""

    x: float
    y: float
    angle: float
    w: float
    h: float
    part: str | None = None


@dataclass
class ObjectModel:
    category: str
    primitives: list[Primitive] = field(default_factory=list)
    grasps: list[LocalGrasp] = field(default_factory=list)
    round_shading: bool = False  # radial highlight (balls, fruit) instead of a linear ramp

    def add(
        self, polygon: np.ndarray, tone: str = "main", part: str | None = None, hole: bool = False
    ) -> None:
        self.primitives.append(Primitive(np.asarray(polygon, np.float64), tone, part, hole))

    def grasp_across(
        self,
        x: float,
        y: float,
        closing_angle: float,
        thickness: float,
        part: str | None = None,
    ) -> None:
        """An antipodal grasp whose fingers close over `thickness` pixels of material."""
        opening = thickness + max(6.0, 0.2 * thickness)
        jaw = float(np.clip(0.45 * opening, 8.0, 20.0))
        self.grasps.append(LocalGrasp(x, y, closing_angle, opening, jaw, part))

    def grasps_along(
        self,
        start: tuple[float, float],
        end: tuple[float, float],
        count: int,
        thickness: float,
        part: str | None = None,
    ) -> None:
        """At least `count` grasps spread along a segment, closing across it (perpendicular).

        Long segments get one grasp every ~16 px, so the ground truth covers the places a
        gripper could really take, without being dense enough for random grasps to score.
        """
        direction = math.atan2(-(end[1] - start[1]), end[0] - start[0])
        count = max(count, int(math.hypot(end[0] - start[0], end[1] - start[1]) // 16))
        for fraction in np.linspace(0.0, 1.0, count + 2)[1:-1] if count > 1 else [0.5]:
            x = start[0] + fraction * (end[0] - start[0])
            y = start[1] + fraction * (end[1] - start[1])
            self.grasp_across(x, y, direction + HALF_PI, thickness, part)

    @property
    def part_names(self) -> list[str]:
        names: list[str] = []
        for primitive in self.primitives:
            if primitive.part is not None and primitive.part not in names:
                names.append(primitive.part)
        return names


def rotate_points(points: np.ndarray, angle: float) -> np.ndarray:
    """Rotate (x, y-down) points counter-clockwise as displayed by `angle` radians."""
    cos_a, sin_a = math.cos(angle), math.sin(angle)
    x, y = points[:, 0], points[:, 1]
    return np.stack([x * cos_a + y * sin_a, -x * sin_a + y * cos_a], axis=1)


def rect(cx: float, cy: float, length: float, width: float, angle: float = 0.0) -> np.ndarray:
    """Rectangle with its `length` along the local x axis turned by `angle`."""
    half_l, half_w = length / 2, width / 2
    corners = np.array([[-half_l, -half_w], [half_l, -half_w], [half_l, half_w], [-half_l, half_w]])
    return rotate_points(corners, angle) + [cx, cy]


def rounded_rect(
    cx: float, cy: float, length: float, width: float, radius: float, angle: float = 0.0
) -> np.ndarray:
    radius = min(radius, length / 2, width / 2)
    half_l, half_w = length / 2 - radius, width / 2 - radius
    points = []
    for corner_x, corner_y, start in (
        (half_l, half_w, 0.0),
        (-half_l, half_w, HALF_PI),
        (-half_l, -half_w, math.pi),
        (half_l, -half_w, 3 * HALF_PI),
    ):
        for t in np.linspace(start, start + HALF_PI, 5):
            points.append([corner_x + radius * math.cos(t), corner_y + radius * math.sin(t)])
    return rotate_points(np.array(points), angle) + [cx, cy]


def ellipse(
    cx: float,
    cy: float,
    radius_x: float,
    radius_y: float,
    angle: float = 0.0,
    start_deg: float = 0.0,
    end_deg: float = 360.0,
    count: int = 32,
) -> np.ndarray:
    """Ellipse (or an arc of it, closed through its chord) in local coordinates."""
    t = np.deg2rad(np.linspace(start_deg, end_deg, count, endpoint=end_deg - start_deg < 360))
    points = np.stack([radius_x * np.cos(t), radius_y * np.sin(t)], axis=1)
    return rotate_points(points, angle) + [cx, cy]


def ring_arc(
    cx: float,
    cy: float,
    outer: float,
    inner: float,
    start_deg: float,
    end_deg: float,
    count: int = 20,
) -> np.ndarray:
    """A thick circular arc (a C shape) between radii `inner` and `outer`; y-down degrees."""
    t = np.deg2rad(np.linspace(start_deg, end_deg, count))
    outer_points = np.stack([cx + outer * np.cos(t), cy + outer * np.sin(t)], axis=1)
    inner_points = np.stack([cx + inner * np.cos(t[::-1]), cy + inner * np.sin(t[::-1])], axis=1)
    return np.concatenate([outer_points, inner_points])


def trapezoid(
    cx: float, cy: float, length: float, width_start: float, width_end: float, angle: float = 0.0
) -> np.ndarray:
    """Quadrilateral along local x: `width_start` at -length/2, `width_end` at +length/2."""
    half_l = length / 2
    points = np.array(
        [
            [-half_l, -width_start / 2],
            [half_l, -width_end / 2],
            [half_l, width_end / 2],
            [-half_l, width_start / 2],
        ]
    )
    return rotate_points(points, angle) + [cx, cy]


def crescent(
    cx: float, cy: float, radius: float, thickness: float, start_deg: float, end_deg: float
) -> np.ndarray:
    """A banana-like arc whose thickness swells in the middle and tapers at both ends."""
    t = np.linspace(0.0, 1.0, 24)
    angles = np.deg2rad(start_deg + t * (end_deg - start_deg))
    half = thickness / 2 * (0.25 + 0.75 * np.sin(np.pi * t))
    outer = np.stack([(radius + half) * np.cos(angles), (radius + half) * np.sin(angles)], 1)
    inner = np.stack([(radius - half) * np.cos(angles), (radius - half) * np.sin(angles)], 1)
    return np.concatenate([outer, inner[::-1]]) + [cx, cy]


@dataclass
class PlacedObject:
    """An object model moved into the image: polygons and grasps in image pixels."""

    model: ObjectModel
    polygons: list[np.ndarray]  # one per primitive, float64 [P, 2]
    grasps: np.ndarray  # float64 [N, 5], our convention
    grasp_parts: list[str | None]


def place(
    model: ObjectModel, centre_x: float, centre_y: float, angle: float, scale: float, mirror: bool
) -> PlacedObject:
    """Similarity transform (optional mirror, scale, rotation, translation) into the image."""
    polygons = []
    for primitive in model.primitives:
        points = primitive.polygon * [(-1.0 if mirror else 1.0), 1.0] * scale
        polygons.append(rotate_points(points, angle) + [centre_x, centre_y])
    rows = []
    for grasp in model.grasps:
        local = np.array([[(-grasp.x if mirror else grasp.x) * scale, grasp.y * scale]])
        x, y = (rotate_points(local, angle) + [centre_x, centre_y])[0]
        # Mirroring x reflects a direction at angle a to pi - a.
        grasp_angle = (math.pi - grasp.angle if mirror else grasp.angle) + angle
        rows.append([x, y, grasp.w * scale, grasp.h * scale, float(wrap_angle(grasp_angle))])
    grasps = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return PlacedObject(model, polygons, grasps, [grasp.part for grasp in model.grasps])


if __name__ == "__main__":
    example = ObjectModel("stick")
    example.add(rect(0, 0, 80, 10), part="handle")
    example.grasps_along((-30, 0), (30, 0), 3, 10, part="handle")
    placed = place(example, 200, 200, math.pi / 4, 1.0, mirror=False)
    print(placed.polygons[0].round(1))
    print(placed.grasps.round(2))
