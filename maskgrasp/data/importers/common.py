"""What every importer shares: the imported scene, the layout writer, names files, problems.

An importer (one module per format) yields :class:`ImportedScene` objects: a decoded image and
its objects, each with grasps already in our convention (maskgrasp/geometry.py) and, where the
format has one, a mask. :class:`LayoutWriter` writes them in the Grasp-Anything layout that
maskgrasp.data.layout reads (docs/data.md): it drops grasps the checker would refuse (centre off
the image, non-positive size, non-finite values) with one problem line per file, and gives an
object without a mask the union of its grasp rectangles as mask (see docs/own-data.md for what
training does with it). Run ``python -m maskgrasp.data import --help``.
"""

from __future__ import annotations

import json
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from maskgrasp.data.prompts import name_prompt
from maskgrasp.geometry import corners, from_corners, to_grasp_anything

JPEG_QUALITY = 95
GENERIC_NAME = "object"
FOLDERS = (
    "image",
    "scene_description",
    "mask",
    "grasp_label_positive",
    "grasp_label_negative",
    "object_instructions",
    "absent_prompts",
)


class Problems(list[str]):
    """One line per skipped file or dropped rectangle, in the order they were found."""

    def add(self, path: Path | str, what: str) -> None:
        self.append(f"{path}: {what}")


@dataclass
class ImportedObject:
    name: str
    prompt: str
    grasps: np.ndarray  # [N, 5] ours, source pixels
    negatives: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # [M, 5]
    mask: np.ndarray | None = None  # bool [H, W]; None = union of the grasp rectangles


@dataclass
class ImportedScene:
    key: str  # the source's name for the image (its stem), turned into a scene id
    source: Path  # the image file
    image: np.ndarray  # uint8 [H, W, 3] BGR, as cv2 decodes it
    objects: list[ImportedObject]
    absent: list[tuple[str, str]] = field(default_factory=list)  # (prompt, name) not there


def read_image(path: Path, problems: Problems) -> np.ndarray | None:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        problems.add(path, "missing or undecodable image; skipped")
    return image


def read_mask_image(path: Path, shape: tuple[int, int], problems: Problems) -> np.ndarray | None:
    """A mask picture (non-zero = object) of the image's size, else None and a problem line."""
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        problems.add(path, "missing or undecodable mask; using the grasp rectangles instead")
        return None
    if mask.shape != shape:
        problems.add(
            path, f"mask is {mask.shape}, image {shape}; using the grasp rectangles instead"
        )
        return None
    if not mask.any():
        problems.add(path, "empty mask; using the grasp rectangles instead")
        return None
    return mask > 0


def read_corner_file(path: Path, problems: Problems) -> np.ndarray | None:
    """A Cornell-style file of four ``x y`` lines per rectangle → our grasps [N, 5].

    A rectangle with NaN corners (some Cornell files have them) is dropped, as GR-ConvNet's
    loader does; any other unreadable content makes the whole file a problem (None).
    """
    try:
        lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as error:
        problems.add(path, f"unreadable ({error}); skipped")
        return None
    if not lines or len(lines) % 4 or any(len(line) != 2 for line in lines):
        problems.add(path, "expected groups of four 'x y' corner lines; skipped")
        return None
    try:
        points = np.array(lines, dtype=np.float64).reshape(-1, 4, 2)  # [N, 4, (x, y)]
    except ValueError:
        problems.add(path, "non-numeric corner coordinates; skipped")
        return None
    finite = np.isfinite(points).all(axis=(1, 2))
    if not finite.all():
        problems.add(path, f"{int((~finite).sum())} rectangles with NaN corners dropped")
    return from_corners(points[finite]) if finite.any() else np.zeros((0, 5))


class Names:
    """``--names FILE``: image → object name, from JSON ({key: name}) or ``key,name`` lines."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self.table: dict[str, str] = {}
        if path is None:
            return
        text = Path(path).read_text()
        if Path(path).suffix == ".json":
            loaded = json.loads(text)
            if not isinstance(loaded, dict) or not all(isinstance(v, str) for v in loaded.values()):
                raise ValueError(f"{path}: expected a JSON object of image -> name strings")
            self.table = {str(k): v.strip() for k, v in loaded.items()}
            return
        for number, line in enumerate(text.splitlines(), 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            match = re.fullmatch(r"\s*([^,\t]+?)\s*[,\t]\s*(\S.*?)\s*", line)
            if match is None:
                raise ValueError(f"{path}:{number}: expected 'image,name', got {line!r}")
            self.table[match[1]] = match[2]

    def lookup(self, keys: list[str]) -> str | None:
        """The name of the first key the file knows (image stem, then e.g. its folder)."""
        return next((self.table[key] for key in keys if key in self.table), None)


def named_object(names: Names, keys: list[str], generic_prompt: str) -> tuple[str, str]:
    """(name, prompt): the names file's entry, else the generic name and prompt."""
    name = names.lookup(keys)
    return (name, name_prompt(name)) if name else (GENERIC_NAME, generic_prompt)


def rectangles_mask(grasps: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Union of the grasp rectangles (and their centre pixels), bool [H, W]."""
    mask = np.zeros(shape, np.uint8)
    polygons = [np.round(c).astype(np.int32) for c in corners(grasps)]
    cv2.fillPoly(mask, polygons, 1)
    columns = np.clip(grasps[:, 0].astype(int), 0, shape[1] - 1)
    rows = np.clip(grasps[:, 1].astype(int), 0, shape[0] - 1)
    mask[rows, columns] = 1
    return mask > 0


def usable_grasps(
    grasps: np.ndarray, shape: tuple[int, int], path: Path, problems: Problems
) -> np.ndarray:
    """The grasps the checker accepts: finite, positive size, centre on the image."""
    height, width = shape
    finite = np.isfinite(grasps).all(axis=1)
    keep = finite.copy()
    keep[finite] = (
        (grasps[finite, 2] > 0)
        & (grasps[finite, 3] > 0)
        & (grasps[finite, 0] >= 0)
        & (grasps[finite, 0] < width)
        & (grasps[finite, 1] >= 0)
        & (grasps[finite, 1] < height)
    )
    if not keep.all():
        problems.add(
            path,
            f"{int((~keep).sum())} of {len(grasps)} rectangles dropped "
            f"(centre off the {width}x{height} image, zero size or not finite)",
        )
    return grasps[keep]


def scene_id(key: str, taken: set[str]) -> str:
    """A scene id the layout accepts (no underscore: it separates scene and object)."""
    base = re.sub(r"[^A-Za-z0-9-]+", "-", key).strip("-") or "scene"
    candidate, number = base, 2
    while candidate in taken:
        candidate, number = f"{base}-{number}", number + 1
    taken.add(candidate)
    return candidate


def _pickle(path: Path, value: object) -> None:
    # Protocol 4 writes str/tuple/list natively, which is all the restricted reader accepts.
    with path.open("wb") as handle:
        pickle.dump(value, handle, protocol=4)


def _labels(grasps: np.ndarray, quality: float) -> np.ndarray:
    if len(grasps) == 0:
        return np.zeros((0, 6), np.float32)
    return to_grasp_anything(grasps, quality=quality).astype(np.float32)


@dataclass
class WriteCounts:
    scenes: int = 0
    objects: int = 0
    grasps: int = 0
    negative_grasps: int = 0
    masks_from_source: int = 0
    masks_from_rectangles: int = 0
    absent_prompts: int = 0


class LayoutWriter:
    """Writes imported scenes under `root` in the Grasp-Anything layout (plus our prompts)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        for folder in FOLDERS:
            (self.root / folder).mkdir(parents=True, exist_ok=True)
        self.taken: set[str] = set()
        self.counts = WriteCounts()
        self.sources: dict[str, str] = {}
        self.categories: set[str] = set()

    def write(self, scene: ImportedScene, problems: Problems) -> str | None:
        """Write one scene; returns its id, or None when nothing in it was usable."""
        import torch  # only writing .pt label files needs torch

        shape = scene.image.shape[:2]
        objects: list[ImportedObject] = []
        for obj in scene.objects:
            grasps = usable_grasps(obj.grasps, shape, scene.source, problems)
            if len(grasps) == 0:
                problems.add(scene.source, f"object '{obj.name}' has no usable grasp; skipped")
                continue
            negatives = obj.negatives[np.isfinite(obj.negatives).all(axis=1)]
            negatives = negatives[
                (negatives[:, 2] > 0)
                & (negatives[:, 3] > 0)
                & (negatives[:, 0] >= 0)
                & (negatives[:, 0] < shape[1])
                & (negatives[:, 1] >= 0)
                & (negatives[:, 1] < shape[0])
            ]
            objects.append(ImportedObject(obj.name, obj.prompt, grasps, negatives, obj.mask))
        if not objects:
            problems.add(scene.source, "no object with a usable grasp; image skipped")
            return None
        sid = scene_id(scene.key, self.taken)
        image_path = self.root / "image" / f"{sid}.jpg"
        if scene.source.suffix.lower() in (".jpg", ".jpeg"):
            image_path.write_bytes(scene.source.read_bytes())  # no second JPEG generation
        elif not cv2.imwrite(
            str(image_path), scene.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
        ):
            raise OSError(f"could not write {image_path}")
        names = [obj.name for obj in objects]
        _pickle(self.root / "scene_description" / f"{sid}.pkl", (", ".join(names), names))
        for index, obj in enumerate(objects):
            stem = f"{sid}_{index}"
            if obj.mask is not None:
                mask = obj.mask
                self.counts.masks_from_source += 1
            else:
                mask = rectangles_mask(obj.grasps, shape)
                self.counts.masks_from_rectangles += 1
            np.save(self.root / "mask" / f"{stem}.npy", mask)
            torch.save(
                torch.from_numpy(_labels(obj.grasps, 1.0)),
                self.root / "grasp_label_positive" / f"{stem}.pt",
            )
            if len(obj.negatives):
                torch.save(
                    torch.from_numpy(_labels(obj.negatives, 0.0)),
                    self.root / "grasp_label_negative" / f"{stem}.pt",
                )
            _pickle(self.root / "object_instructions" / f"{stem}.pkl", obj.prompt)
            self.categories.add(obj.name)
            self.counts.objects += 1
            self.counts.grasps += len(obj.grasps)
            self.counts.negative_grasps += len(obj.negatives)
        if scene.absent:
            _pickle(self.root / "absent_prompts" / f"{sid}.pkl", list(scene.absent))
            self.counts.absent_prompts += len(scene.absent)
        self.counts.scenes += 1
        self.sources[sid] = str(scene.source)
        return sid
