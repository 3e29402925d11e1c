"""Reading the Grasp-Anything(++) folder layout safely, and indexing it into prompt samples.

Never runs code from data: pickles go through an unpickler that refuses every global (only
str, numbers, tuples, lists, dicts and sets survive), grasp labels through
``torch.load(weights_only=True)`` and masks through ``np.load(allow_pickle=False)``. Any
malformed file raises :class:`DataError` naming it.

Samples (one per prompt), see docs/data.md:

* ``grasp_instructions/<scene>_<obj>_<part>.pkl`` → a part prompt, scored on that part's grasps;
* ``object_instructions/<scene>_<obj>.pkl`` (ours) → a whole-object prompt;
* ``absent_prompts/<scene>.pkl`` (ours) → prompts naming an absent object;
* a folder without ``object_instructions/`` (published Grasp-Anything): every object with
  positive grasps and no instruction gets "Give me the <name>.".

Torch is imported only when a grasp label is read. Run
``python -m maskgrasp.data.layout DIR`` to print the first samples of a folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from maskgrasp.data.prompts import name_prompt
from maskgrasp.geometry import from_grasp_anything

ALLOWED_TYPES = (str, int, float, bool, type(None), tuple, list, dict, set, frozenset)


class DataError(ValueError):
    """A sample file that is missing, malformed or refused; the message names the file."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        # Every global is refused: plain data never needs one, and globals are how
        # a pickle calls os.system and friends.
        raise pickle.UnpicklingError(f"refused global {module}.{name}")


def _check_types(value: object, path: Path) -> None:
    if not isinstance(value, ALLOWED_TYPES):
        raise DataError(f"{path}: refused pickle: holds {type(value).__name__}")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_types(key, path)
            _check_types(item, path)
    elif isinstance(value, tuple | list | set | frozenset):
        for item in value:
            _check_types(item, path)


def safe_unpickle(path: Path) -> object:
    """Unpickle plain data only; anything needing a global is refused unrun."""
    try:
        data = Path(path).read_bytes()
        value = _RestrictedUnpickler(io.BytesIO(data)).load()
    except FileNotFoundError as error:
        raise DataError(f"{path}: missing file") from error
    except Exception as error:  # noqa: BLE001 - any unpickling failure is a refused file
        raise DataError(f"{path}: refused pickle: {error}") from error
    _check_types(value, path)
    return value


def read_text_pickle(path: Path) -> str:
    value = safe_unpickle(path)
    if not isinstance(value, str) or not value.strip():
        raise DataError(f"{path}: expected a non-empty str, got {type(value).__name__}")
    return value.strip()


def read_scene_description(path: Path) -> tuple[str, list[str]]:
    value = safe_unpickle(path)
    if (
        not isinstance(value, tuple | list)
        or len(value) != 2
        or not isinstance(value[0], str)
        or not isinstance(value[1], list | tuple)
        or not all(isinstance(name, str) for name in value[1])
    ):
        raise DataError(f"{path}: expected (caption, [object names])")
    return value[0], [str(name) for name in value[1]]


def read_absent_prompts(path: Path) -> list[tuple[str, str]]:
    value = safe_unpickle(path)
    if not isinstance(value, list) or not all(
        isinstance(item, tuple | list)
        and len(item) == 2
        and all(isinstance(text, str) for text in item)
        for item in value
    ):
        raise DataError(f"{path}: expected a list of (prompt, category)")
    return [(str(text), str(category)) for text, category in value]


def read_grasp_labels(path: Path) -> np.ndarray:
    """A label file → our grasps [N, 5] (float64, source pixels)."""
    import torch  # label files are torch tensors; the rest of the reader needs no torch

    try:
        tensor = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as error:
        raise DataError(f"{path}: missing file") from error
    except Exception as error:  # noqa: BLE001 - weights_only refusals and corrupt zips alike
        raise DataError(f"{path}: refused or unreadable tensor file: {error}") from error
    if not isinstance(tensor, torch.Tensor) or not tensor.is_floating_point():
        raise DataError(f"{path}: expected a float tensor [N, 6], got {type(tensor).__name__}")
    array = tensor.detach().to(torch.float64).numpy()
    if array.ndim == 1 and array.shape[0] == 6:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 6:
        raise DataError(f"{path}: expected shape [N, 6], got {list(array.shape)}")
    if not np.isfinite(array).all():
        raise DataError(f"{path}: non-finite grasp values")
    if len(array) == 0:
        return np.zeros((0, 5))
    return from_grasp_anything(array)


def read_mask(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A mask file → bool [H, W]."""
    try:
        array = np.load(path, allow_pickle=False)
    except FileNotFoundError as error:
        raise DataError(f"{path}: missing file") from error
    except Exception as error:  # noqa: BLE001 - pickled or corrupt .npy
        raise DataError(f"{path}: unreadable mask: {error}") from error
    if array.ndim == 3 and array.shape[-1] == 1:
        array = array[..., 0]
    if array.ndim != 2 or (shape is not None and array.shape != shape):
        raise DataError(f"{path}: expected a mask of shape {shape}, got {array.shape}")
    if array.dtype.kind not in "biuf":
        raise DataError(f"{path}: mask dtype {array.dtype} is not numeric")
    return array > 0


@dataclass(frozen=True)
class SampleRecord:
    """One prompt of a folder: what it asks for and where its target lives."""

    sample_id: str
    scene: str
    prompt: str
    category: str
    object_index: int | None
    part: str | None
    kind: str  # part, object, name or absent

    @property
    def present(self) -> bool:
        return self.object_index is not None


@dataclass
class FolderIndex:
    root: Path
    scenes: list[str]
    object_names: dict[str, list[str]]
    part_labels: dict[tuple[str, int], list[str]] = field(default_factory=dict)
    samples: list[SampleRecord] = field(default_factory=list)
    benchmark: dict | None = None
    problems: list[str] = field(default_factory=list)


def _stems(folder: Path, suffix: str) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(e.name[: -len(suffix)] for e in os.scandir(folder) if e.name.endswith(suffix))


def split_stem(stem: str) -> tuple[str, int, str | None]:
    """ "<scene>_<obj>[_<part>]" → (scene, obj, part); part names may hold underscores."""
    pieces = stem.split("_", 2)
    if len(pieces) < 2 or not pieces[1].isdigit():
        raise DataError(f"{stem}: expected <scene>_<obj>[_<part>]")
    return pieces[0], int(pieces[1]), pieces[2] if len(pieces) == 3 else None


def index_folder(root: Path, strict: bool = True) -> FolderIndex:
    """List scenes and prompt samples. strict=False collects problems instead of raising."""
    root = Path(root)
    if not (root / "image").is_dir():
        raise DataError(f"{root}: no image/ folder, not a Grasp-Anything layout")
    index = FolderIndex(root, _stems(root / "image", ".jpg"), {})
    benchmark_path = root / "benchmark.json"
    if benchmark_path.is_file():
        try:
            index.benchmark = json.loads(benchmark_path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            index.problems.append(f"{benchmark_path}: unreadable: {error}")

    def fail(error: DataError) -> None:
        if strict:
            raise error
        index.problems.append(str(error))

    for scene in index.scenes:
        try:
            _, names = read_scene_description(root / "scene_description" / f"{scene}.pkl")
            index.object_names[scene] = names
        except DataError as error:
            fail(error)
    for stem in _stems(root / "grasp_label_positive", ".pt"):
        try:
            scene, obj, part = split_stem(stem)
        except DataError as error:
            fail(DataError(f"{root / 'grasp_label_positive' / stem}.pt: {error}"))
            continue
        if part is not None:
            index.part_labels.setdefault((scene, obj), []).append(part)
    has_object_instructions = (root / "object_instructions").is_dir()
    instructed: set[tuple[str, int]] = set()
    by_scene: dict[str, list[SampleRecord]] = defaultdict(list)
    for folder, kind in (("grasp_instructions", "part"), ("object_instructions", "object")):
        for stem in _stems(root / folder, ".pkl"):
            path = root / folder / f"{stem}.pkl"
            try:
                scene, obj, part = split_stem(stem)
                known_names = index.object_names.get(scene)
                if known_names is None or obj >= len(known_names):
                    raise DataError(f"{path}: object {obj} is not in scene {scene}'s description")
                if (kind == "part") != (part is not None):
                    raise DataError(f"{path}: {folder} names need {'a' if part else 'no'} part")
                text = read_text_pickle(path)
            except DataError as error:
                fail(error)
                continue
            instructed.add((scene, obj))
            by_scene[scene].append(
                SampleRecord(stem, scene, text, known_names[obj], obj, part, kind)
            )
    if not has_object_instructions:
        for scene, names in index.object_names.items():
            for obj, name in enumerate(names):
                label = root / "grasp_label_positive" / f"{scene}_{obj}.pt"
                if (scene, obj) not in instructed and label.is_file():
                    record = SampleRecord(
                        f"{scene}_{obj}", scene, name_prompt(name), name, obj, None, "name"
                    )
                    by_scene[scene].append(record)
    for stem in _stems(root / "absent_prompts", ".pkl"):
        try:
            prompts = read_absent_prompts(root / "absent_prompts" / f"{stem}.pkl")
        except DataError as error:
            fail(error)
            continue
        for number, (text, category) in enumerate(prompts):
            by_scene[stem].append(
                SampleRecord(f"{stem}_absent_{number}", stem, text, category, None, None, "absent")
            )
    known = set(index.object_names)
    for scene in sorted(by_scene):
        if scene in known:
            index.samples.extend(sorted(by_scene[scene], key=lambda r: r.sample_id))
    return index


def read_split_ids(path: Path) -> set[str]:
    """A split file of "<scene>_<obj>" ids: pickled list/set (Grasp-Anything's .obj), or text."""
    path = Path(path)
    if path.suffix in (".obj", ".pkl", ".pickle"):
        value = safe_unpickle(path)
        if not isinstance(value, list | tuple | set | frozenset) or not all(
            isinstance(item, str) for item in value
        ):
            raise DataError(f"{path}: expected a pickled list of '<scene>_<obj>' strings")
        return set(value)
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise DataError(f"{path}: unreadable split file: {error}") from error
    return {line.split(",")[0].strip() for line in lines if line.strip()}


def unseen_categories(index: FolderIndex) -> set[str] | None:
    """The Unseen category names a folder declares (our benchmark.json), else None."""
    if index.benchmark and isinstance(index.benchmark.get("unseen_categories"), list):
        return set(index.benchmark["unseen_categories"])
    return None


def hashed_unseen(name: str) -> bool:
    """Category split for folders that declare none: a stable 30% of names are Unseen."""
    return int(hashlib.sha256(name.strip().lower().encode()).hexdigest(), 16) % 10 < 3


if __name__ == "__main__":
    folder_index = index_folder(Path(sys.argv[1]))
    print(f"{len(folder_index.scenes)} scenes, {len(folder_index.samples)} samples")
    for sample in folder_index.samples[:10]:
        print(" ", sample)
