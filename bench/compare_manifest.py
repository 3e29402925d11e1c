"""bench.compare's manifest (configs/compare.toml): the test sets and one entry per model row.

data, entries = load_manifest(Path("configs/compare.toml"))
checkpoint = resolve(data["base"], entries[0].checkpoint)
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_MANIFEST = Path("configs/compare.toml")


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
