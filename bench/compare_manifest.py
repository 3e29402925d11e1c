"""bench.compare's manifest (configs/compare.toml): the test sets and one entry per model row.

data, entries = load_manifest(Path("configs/compare.toml"))
checkpoint = resolve(data["base"], entries[0].checkpoint)
name, config = recipe_model(entries[0].checkpoint) or (entries[0].name, {})
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_MANIFEST = Path("configs/compare.toml")
RECIPES = Path(__file__).resolve().parents[1] / "configs"


@dataclass
class Entry:
    name: str
    label: str
    group: str  # main | ablation | baseline
    checkpoint: str
    exported: str = ""
    paper_row: str = ""
    shuffle_prompts: bool = False
    # Why a model has no trained checkpoint (e.g. out of CPU budget): it is then measured for
    # size and speed with fresh weights and its accuracy cells say this instead of a number.
    not_trained: str = ""


def load_manifest(path: Path) -> tuple[dict[str, Any], list[Entry]]:
    with path.open("rb") as handle:
        manifest = tomllib.load(handle)
    root = path.resolve().parent
    entries = []
    for row in manifest.get("model", []):
        entry = Entry(**row)
        if entry.group not in ("main", "ablation", "baseline"):
            raise ValueError(f"{entry.name}: group must be main, ablation or baseline")
        entries.append(entry)
    data = dict(manifest.get("data", {}))
    for key in ("seen", "unseen"):
        if key not in data:
            raise ValueError(f"{path}: [data] needs `{key}` (a test folder)")
    data["base"] = str(root)
    return data, entries


def resolve(base: str, value: str) -> Path:
    """Manifest paths are relative to the working directory, else to the manifest's folder."""
    path = Path(value)
    if path.is_absolute() or path.exists():
        return path
    return Path(base) / path


def recipe_model(checkpoint: str, recipes: Path | None = None) -> tuple[str, dict[str, Any]] | None:
    """The model (registry name, config) of the recipe in `recipes` whose run.out_dir holds
    `checkpoint`, the architecture a row without its trained weights is timed as; None when
    no recipe writes there."""
    from maskgrasp.recipe import load_recipe

    folder = Path(checkpoint).parent
    for path in sorted((recipes or RECIPES).glob("*.toml")):
        with path.open("rb") as handle:
            out_dir = tomllib.load(handle).get("run", {}).get("out_dir")
        if out_dir is not None and Path(out_dir) == folder:
            model = load_recipe(path)["model"]
            return str(model["name"]), dict(model.get("config", {}))
    return None
