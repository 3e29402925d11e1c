"""ivalab's grasp_multiObject (the multi-object extension of Cornell).

``rgb_NNNN.png`` (or ``.jpg``) with ``annotations/rgb_NNNN_annotations.txt`` (or the file beside
the image): four ``x y`` corner lines per rectangle, read as Cornell's (first edge along the
opening), several objects per image, no names and no grouping of rectangles into objects.
The image is one target: every rectangle is a correct grasp of "Give me any object." (or of
the ``--names`` entry, key ``rgb_NNNN``), as the dataset is scored (a grasp matching any
annotated rectangle). No mask: the union of the rectangles.

    python -m maskgrasp.data import --format multiobject SRC --out DST [--names FILE]
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

from maskgrasp.data.importers.common import (
    ImportedObject,
    ImportedScene,
    Names,
    Problems,
    named_object,
    read_corner_file,
    read_image,
)

GENERIC_PROMPT = "Give me any object."
IMAGE_NAME = re.compile(r"rgb_\d+\.(png|jpg|jpeg)", re.IGNORECASE)


def _annotation(source: Path, image_path: Path) -> Path:
    beside = image_path.with_name(f"{image_path.stem}_annotations.txt")
    if beside.is_file():
        return beside
    return source / "annotations" / f"{image_path.stem}_annotations.txt"


def scenes(source: Path, names: Names, problems: Problems) -> Iterator[ImportedScene]:
    images = sorted(p for p in source.rglob("rgb_*") if IMAGE_NAME.fullmatch(p.name))
    if not images:
        problems.add(source, "no rgb_NNNN.png / .jpg image found")
    for image_path in images:
        annotation = _annotation(source, image_path)
        if not annotation.is_file():
            problems.add(annotation, "missing annotation file; image skipped")
            continue
        grasps = read_corner_file(annotation, problems)
        if grasps is None:
            continue
        image = read_image(image_path, problems)
        if image is None:
            continue
        name, prompt = named_object(names, [image_path.stem], GENERIC_PROMPT)
        yield ImportedScene(
            image_path.stem, image_path, image, [ImportedObject(name, prompt, grasps)]
        )
