"""Our own labels format, for a team's images: one JSON or CSV file (docs/own-data.md).

JSON::

    {"images": [{"image": "photos/0001.jpg",
                 "objects": [{"name": "mug", "prompt": "Pick up the mug by its handle.",
                              "grasps": [[x, y, w, h, angle_deg], ...],
                              "negative_grasps": [[x, y, w, h, angle_deg], ...],
                              "mask": "masks/0001_mug.png"}],
                 "absent": ["Give me the banana.", {"prompt": "...", "name": "banana"}]}]}

CSV: a header row with ``image,name,prompt,x,y,w,h,angle_deg`` (``object`` optional: rows of one
image with the same object value, else the same name and prompt, are one object); one row per
grasp; a row without x is an absent prompt.

A grasp is our convention (maskgrasp/geometry.py) with the angle in degrees: centre (x, y) in
pixels of the image, w the opening along the closing axis, h the jaw, the closing axis turned
counter-clockwise as displayed from the image's +x axis. Image and mask paths are relative to
the labels file; a mask is a picture of the image's size, non-zero = object (optional: the
union of the object's rectangles otherwise). ``prompt`` and ``name`` are optional (the prompt
defaults to "Give me the <name>.", the name to ``--names`` by image stem, else "object").

    python -m maskgrasp.data import --format labels LABELS.json --out DST
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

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
from maskgrasp.geometry import wrap_angle

GENERIC_PROMPT = name_prompt("object")
CSV_COLUMNS = ("image", "name", "prompt", "x", "y", "w", "h", "angle_deg")


def to_grasps(rows: Any) -> np.ndarray:
    """[[x, y, w, h, angle_deg], ...] → our grasps [N, 5]; ValueError when not that."""
    array = np.asarray(rows if len(rows) else np.zeros((0, 5)), dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError("grasps must be [x, y, w, h, angle_deg] lists")
    array = array.copy()
    array[:, 4] = wrap_angle(np.deg2rad(array[:, 4]))
    return array


def _entries_from_json(path: Path) -> list[dict[str, Any]]:
    loaded = json.loads(path.read_text())
    images = loaded.get("images") if isinstance(loaded, dict) else None
    if not isinstance(images, list):
        raise ValueError('expected {"images": [...]}')
    return images


def _entries_from_csv(path: Path) -> list[dict[str, Any]]:
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"the header lacks {missing}")
        by_image: dict[str, dict[str, Any]] = {}
        for row in reader:
            entry = by_image.setdefault(row["image"], {"image": row["image"], "objects": []})
            name, prompt = (row.get("name") or "").strip(), (row.get("prompt") or "").strip()
            if not (row.get("x") or "").strip():
                entry.setdefault("absent", []).append({"prompt": prompt, "name": name})
                continue
            key = (row.get("object") or "").strip() or f"{name}\n{prompt}"
            objects = entry.setdefault("_by_key", {})
            if key not in objects:
                objects[key] = {
                    "name": name,
                    "prompt": prompt,
                    "grasps": [],
                    "mask": row.get("mask"),
                }
                entry["objects"].append(objects[key])
            objects[key]["grasps"].append([row[c] for c in ("x", "y", "w", "h", "angle_deg")])
    return list(by_image.values())


def _object(
    entry: dict[str, Any],
    base: Path,
    image_path: Path,
    shape: tuple[int, int],
    names: Names,
    problems: Problems,
) -> ImportedObject:
    name = str(entry.get("name") or "").strip()
    prompt = str(entry.get("prompt") or "").strip()
    if not name:
        name, default_prompt = named_object(names, [image_path.stem], GENERIC_PROMPT)
    else:
        default_prompt = name_prompt(name)
    grasps = to_grasps(entry.get("grasps") or [])
    negatives = to_grasps(entry.get("negative_grasps") or [])
    mask = read_mask_image(base / entry["mask"], shape, problems) if entry.get("mask") else None
    return ImportedObject(name, prompt or default_prompt, grasps, negatives, mask)


def scenes(source: Path, names: Names, problems: Problems) -> Iterator[ImportedScene]:
    try:
        if source.suffix.lower() == ".csv":
            entries = _entries_from_csv(source)
        else:
            entries = _entries_from_json(source)
    except (OSError, UnicodeDecodeError, ValueError, KeyError) as error:
        problems.add(source, f"unreadable labels file ({error}); nothing imported")
        return
    base = source.parent
    for number, entry in enumerate(entries):
        where = f"{source} (image entry {number})"
        if not isinstance(entry, dict) or not isinstance(entry.get("image"), str):
            problems.add(where, "expected an object with an 'image' path; skipped")
            continue
        image_path = base / entry["image"]
        image = read_image(image_path, problems)
        if image is None:
            continue
        try:
            objects = [
                _object(item, base, image_path, image.shape[:2], names, problems)
                for item in entry.get("objects") or []
            ]
            absent = [
                (item, "unnamed")
                if isinstance(item, str)
                else (str(item["prompt"]), str(item["name"]))
                for item in entry.get("absent") or []
            ]
        except (TypeError, ValueError, KeyError) as error:
            problems.add(
                f"{where}: {image_path.name}",
                f"malformed object or absent entry ({error}); skipped",
            )
            continue
        yield ImportedScene(image_path.stem, image_path, image, objects, absent)
