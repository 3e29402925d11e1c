"""Importers of real grasp datasets into our Grasp-Anything layout (docs/own-data.md).

    python -m maskgrasp.data import --format cornell|jacquard|multiobject|labels SRC --out DST
        [--names FILE] [--overwrite]

One module per format (cornell, jacquard, multiobject, labels) yields scenes with grasps in our
convention; common.LayoutWriter writes them into a staging folder that becomes DST only when the
import finishes. Each problem (a malformed or missing file, dropped rectangles) is one line on
stderr and in DST/benchmark.json; that file or rectangle is skipped, nothing else. Exit status:
0 clean, 1 problems (the rest imported), 2 nothing imported. ``python -m maskgrasp.data check
DST`` then passes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from maskgrasp.data.importers import cornell, jacquard, labels, multiobject
from maskgrasp.data.importers.common import ImportedScene, LayoutWriter, Names, Problems

FORMATS: dict[str, Callable[[Path, Names, Problems], Iterator[ImportedScene]]] = {
    "cornell": cornell.scenes,
    "jacquard": jacquard.scenes,
    "multiobject": multiobject.scenes,
    "labels": labels.scenes,
}
MASK_NOTE = (
    "objects without a mask in the source get the union of their grasp rectangles; "
    "segmentation pre-training should not use them (configs/finetune.toml skips it)"
)


def import_folder(
    source_format: str,
    source: Path,
    out: Path,
    names_file: Path | None = None,
    overwrite: bool = False,
    command: str = "",
) -> tuple[dict, Problems]:
    """Import `source` into `out`; returns (the benchmark.json written, the problems)."""
    if source_format not in FORMATS:
        raise ValueError(f"unknown format {source_format!r}; one of {sorted(FORMATS)}")
    source, out = Path(source), Path(out)
    if not source.exists():
        raise FileNotFoundError(f"{source}: no such file or folder")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (--overwrite replaces it)")
    names = Names(names_file)
    problems = Problems()
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-import-", dir=out.parent))
    try:
        writer = LayoutWriter(staging)
        for scene in FORMATS[source_format](source, names, problems):
            writer.write(scene, problems)
        info = {
            "import": {
                "format": source_format,
                "source": str(source),
                "names": str(names_file) if names_file else None,
                "command": command,
                "mask_note": MASK_NOTE,
            },
            "counts": dataclasses.asdict(writer.counts),
            # Imported data has no Seen/Unseen split: every category is Seen for evaluation.
            "seen_categories": sorted(writer.categories),
            "unseen_categories": [],
            "problems": list(problems),
        }
        (staging / "benchmark.json").write_text(json.dumps(info, indent=2) + "\n")
        (staging / "sources.json").write_text(json.dumps(writer.sources, indent=1) + "\n")
        if writer.counts.scenes:
            if out.exists():
                shutil.rmtree(out)
            staging.rename(out)
        return info, problems
    finally:
        if staging.exists():
            shutil.rmtree(staging)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m maskgrasp.data import", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--format", required=True, choices=sorted(FORMATS))
    parser.add_argument("source", type=Path, help="dataset folder (labels: the JSON/CSV file)")
    parser.add_argument("--out", type=Path, required=True, help="folder to write (the layout)")
    parser.add_argument("--names", type=Path, help="image -> object name (JSON or 'image,name')")
    parser.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    args = parser.parse_args(argv)
    command = "python -m maskgrasp.data import " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        info, problems = import_folder(
            args.format, args.source, args.out, args.names, args.overwrite, command
        )
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        print(f"import refused: {error}", file=sys.stderr)
        return 2
    for line in problems:
        print(f"problem: {line}", file=sys.stderr)
    counts = info["counts"]
    if not counts["scenes"]:
        print(f"nothing imported from {args.source} ({len(problems)} problems)", file=sys.stderr)
        return 2
    print(
        f"imported {counts['scenes']} images, {counts['objects']} objects, "
        f"{counts['grasps']} grasps ({counts['negative_grasps']} negative) into {args.out}; "
        f"{len(problems)} problems"
    )
    return 1 if problems else 0
