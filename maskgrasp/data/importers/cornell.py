"""Cornell grasping dataset: ``pcdNNNNr.png`` with ``pcdNNNNcpos.txt`` / ``pcdNNNNcneg.txt``.

Each rectangle is four ``x y`` corner lines; read as GR-ConvNet's loader reads them (first edge
along the opening: maskgrasp.geometry.from_corners). One object per image, no name: ``--names``
(keys ``pcdNNNN`` or ``pcdNNNNr``) or the generic "Give me the object.". No mask: the union of
the positive rectangles. The SRC folder is searched recursively (the archive's 01/ ... 10/).

    python -m maskgrasp.data import --format cornell SRC --out DST [--names FILE]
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
    read_corner_file,
    read_image,
)
from maskgrasp.data.prompts import name_prompt

GENERIC_PROMPT = name_prompt("object")


def scenes(source: Path, names: Names, problems: Problems) -> Iterator[ImportedScene]:
    images = sorted(source.rglob("pcd*r.png"))
    if not images:
        problems.add(source, "no pcdNNNNr.png image found")
    for image_path in images:
        base = image_path.name.removesuffix("r.png")  # pcdNNNN
        positives_path = image_path.with_name(f"{base}cpos.txt")
        if not positives_path.is_file():
            problems.add(positives_path, "missing positive rectangles; image skipped")
            continue
        positives = read_corner_file(positives_path, problems)
        if positives is None:
            continue
        negatives_path = image_path.with_name(f"{base}cneg.txt")
        negatives = read_corner_file(negatives_path, problems) if negatives_path.is_file() else None
        image = read_image(image_path, problems)
        if image is None:
            continue
        name, prompt = named_object(names, [base, image_path.stem], GENERIC_PROMPT)
        obj = ImportedObject(
            name, prompt, positives, negatives if negatives is not None else np.zeros((0, 5))
        )
        yield ImportedScene(base, image_path, image, [obj])
