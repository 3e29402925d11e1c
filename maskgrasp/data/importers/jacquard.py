"""Jacquard: ``*_RGB.png`` with ``*_grasps.txt`` (``x;y;theta;w;h`` lines) and ``*_mask.png``.

theta is in degrees and turns clockwise as displayed, the Grasp-Anything label sense, so a line
converts with maskgrasp.geometry.from_grasp_anything (GR-ConvNet's loader negates it the same
way); w is the opening, h the jaw. One object per image, masked (``*_mask.png``, non-zero =
object; a missing or empty mask falls back to the union of the rectangles). No name:
``--names`` (keys: the image stem without ``_RGB``, e.g. ``0_1a2b3c``, or the object's folder
``1a2b3c``), else "Give me the object.". The SRC folder is searched recursively.

    python -m maskgrasp.data import --format jacquard SRC --out DST [--names FILE]
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from maskgrasp.data.importers.common import (
    ImportedObject,
    ImportedScene,
    Names,
    Problems,
    named_object,
    read_image,
    read_mask_image,
)
from maskgrasp.data.prompts import name_prompt
from maskgrasp.geometry import from_grasp_anything

GENERIC_PROMPT = name_prompt("object")


def read_grasp_file(path: Path, problems: Problems) -> np.ndarray | None:
    """``x;y;theta;w;h`` lines → our grasps [N, 5]; None (and a problem line) if malformed."""
    try:
        lines = [line.strip() for line in path.read_text().splitlines() if line.strip()]
        values = np.array([[float(v) for v in line.split(";")] for line in lines], np.float64)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        problems.add(path, f"expected 'x;y;theta;w;h' lines ({error}); skipped")
        return None
    if values.ndim != 2 or values.shape[1] != 5:
        problems.add(path, "expected 'x;y;theta;w;h' lines (five values each); skipped")
        return None
    x, y, theta, opening, jaw = values.T
    return from_grasp_anything(np.stack([x, y, opening, jaw, theta], axis=1))


def scenes(source: Path, names: Names, problems: Problems) -> Iterator[ImportedScene]:
    images = sorted(source.rglob("*_RGB.png"))
    if not images:
        problems.add(source, "no *_RGB.png image found")
    for image_path in images:
        prefix = image_path.name.removesuffix("_RGB.png")
        grasps_path = image_path.with_name(f"{prefix}_grasps.txt")
        if not grasps_path.is_file():
            problems.add(grasps_path, "missing grasp file; image skipped")
            continue
        grasps = read_grasp_file(grasps_path, problems)
        if grasps is None:
            continue
        image = read_image(image_path, problems)
        if image is None:
            continue
        mask = read_mask_image(
            image_path.with_name(f"{prefix}_mask.png"), image.shape[:2], problems
        )
        name, prompt = named_object(names, [prefix, image_path.parent.name], GENERIC_PROMPT)
        obj = ImportedObject(name, prompt, grasps, mask=mask)
        yield ImportedScene(prefix, image_path, image, [obj])
