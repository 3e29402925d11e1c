"""bench.compare's accuracy results kept between runs, keyed by everything they depend on.

A model's accuracy on the test sets depends on its checkpoint's bytes, the test sets, the
prompt limit, the calibration and the scoring code, not on how busy the machine is; its
latency does depend on that. So `python -m bench.compare --score-only NAME,...` scores models
while another one trains, and the full run (on a quiet machine, for the latencies) reuses each
score whose inputs are all unchanged and computes the rest.

    cache = AccuracyCache(Path("runs/compare_cache"))
    key = cache.key("maskgrasp", checkpoint=path, test_sets={"seen": seen, "unseen": unseen},
                    limit=None, calibration=calibration)
    accuracy = cache.get("maskgrasp", key)          # None: not scored with these inputs
    cache.put("maskgrasp", key, accuracy)

One JSON file per row name ({"key": ..., "accuracy": ...}); a changed input gives a new key,
so a stale entry is never read, only overwritten.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from maskgrasp.card import sha256_of

REPO = Path(__file__).resolve().parents[1]
# The code a score comes from: a change to any of these makes every cached score stale. Of
# bench/compare.py only its scoring functions count (AccuracyCache's `scoring_source`), so
# editing its tables or timing keeps the scores.
SCORING_CODE = (
    "maskgrasp/evaluate.py",
    "maskgrasp/metrics.py",
    "maskgrasp/geometry.py",
    "maskgrasp/predictors.py",
    "maskgrasp/data/items.py",
    "maskgrasp/baselines/sanity.py",
)


def code_digest(scoring_source: str = "") -> str:
    digest = hashlib.sha256()
    for name in SCORING_CODE:
        digest.update(name.encode() + b"\0" + (REPO / name).read_bytes())
    digest.update(b"\0" + scoring_source.encode())
    return digest.hexdigest()


def _digest(inputs: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def _test_set_digests(test_sets: dict[str, Path]) -> dict[str, str]:
    # benchmark.json names the generator, seed and scene count of each test set.
    return {
        split: sha256_of(folder / "benchmark.json")
        if (folder / "benchmark.json").is_file()
        else str(folder.resolve())
        for split, folder in sorted(test_sets.items())
    }


def scoring_digest(test_sets: dict[str, Path], limit: int | None, scoring_source: str = "") -> str:
    """What every row's accuracy depends on besides its own weights and calibration: the
    scoring code, the test sets and the prompt limit (bench/compare_records.py)."""
    inputs = {"test_sets": _test_set_digests(test_sets), "limit": limit}
    return _digest({**inputs, "code": code_digest(scoring_source)})


class AccuracyCache:
    def __init__(self, folder: Path, scoring_source: str = "") -> None:
        self.folder = folder
        self._code = code_digest(scoring_source)

    def key(
        self,
        variant: str,
        *,
        checkpoint: Path | None,
        test_sets: dict[str, Path],
        limit: int | None,
        calibration: dict[str, Any],
        antialias: float = 0.0,
    ) -> str:
        """A digest of one row's inputs; `variant` says how it is scored (e.g. shuffled),
        `antialias` how its pictures are prefiltered (maskgrasp.preprocess.prefilter)."""
        inputs = {
            "variant": variant,
            "checkpoint": sha256_of(checkpoint) if checkpoint is not None else None,
            "test_sets": _test_set_digests(test_sets),
            "limit": limit,
            "calibration": calibration,
            "antialias": antialias,
            "code": self._code,
        }
        return _digest(inputs)

    def _path(self, name: str) -> Path:
        return self.folder / f"{name}.json"

    def get(self, name: str, key: str) -> dict[str, Any] | None:
        path = self._path(name)
        if not path.is_file():
            return None
        entry = json.loads(path.read_text())
        return entry["accuracy"] if entry.get("key") == key else None

    def put(self, name: str, key: str, accuracy: dict[str, Any]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self._path(name)
        scratch = path.with_suffix(".tmp")
        scratch.write_text(json.dumps({"key": key, "accuracy": accuracy}, indent=1) + "\n")
        scratch.replace(path)
