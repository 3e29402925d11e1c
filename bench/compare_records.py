"""bench.compare's rows as records that outlast the machine: a row measured in an earlier run is
carried into a table whose machine no longer has that row's checkpoint.

The comparison takes more CPU than one session here, and a session does not always find the
previous one's `runs/`. So every row bench.compare writes (`results/<name>.json`) is stamped
with when, at which commit and on which CPU it was measured, its checkpoint's sha256, and the
digest of what its accuracy depends on besides its own weights (the scoring code, the test
sets, the prompt limit: `bench.accuracy_cache.scoring_digest`). A later full run takes the
accuracy of a manifest row whose checkpoint is missing from that record, if the record's digest
is the current one (bench.compare times the architecture again on its own machine), and the
tables mark the row with the date it was measured; a record scored another way is an error that
says to retrain the row (scripts/comparison.sh). Rows whose checkpoint is on disk are always
measured.

    row = stamp(row, scoring=digest, checkpoint=path)       # before writing results/<name>.json
    row = carried(Path("results"), "ggcnn_text", digest)    # None: no record; raises if stale
"""

from __future__ import annotations

import json
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

from maskgrasp.card import sha256_of

REPO = Path(__file__).resolve().parents[1]


class StaleRecord(ValueError):
    """A row's record was scored with other code, test sets or prompt limit than this run's."""


def _git(*args: str) -> str:
    completed = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True)
    return completed.stdout.strip()


def _commit() -> str:
    """The commit the measurement ran at, `+dirty` when the tree had uncommitted changes."""
    try:
        head = _git("rev-parse", "--short=12", "HEAD")
        changed = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if changed else "")


def machine() -> str:
    """The CPU a measurement ran on, e.g. "AMD EPYC (AVX2)": latencies depend on it, and bf16
    speed on whether it computes bf16 natively (maskgrasp.fastpath.native_bf16: AMX,
    AVX512-BF16); torch's capability names AVX512 / AVX2."""
    import torch

    from maskgrasp.fastpath import native_bf16

    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    capability = torch.backends.cpu.get_cpu_capability()
    native = " with native bf16" if native_bf16(torch.device("cpu")) else ""
    return f"{model} ({capability}{native})"


def stamp(row: dict[str, Any], *, scoring: str, checkpoint: Path | None) -> dict[str, Any]:
    """The row with its `measured` stamp (a carried row keeps the one it was measured with)."""
    if row.get("carried"):
        return row
    measured = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "commit": _commit(),
        "machine": machine(),
        "checkpoint_sha256": sha256_of(checkpoint) if checkpoint is not None else None,
        "scoring": scoring,
    }
    return {**row, "measured": measured}


def carried(results_dir: Path, name: str, scoring: str) -> dict[str, Any] | None:
    """Row `name` as an earlier run recorded it in `results_dir`, marked carried; None if there
    is no record of it; StaleRecord if it was scored another way."""
    path = results_dir / f"{name}.json"
    if not path.is_file():
        return None
    row: dict[str, Any] = json.loads(path.read_text())
    measured = row.get("measured") or {}
    if row.get("accuracy") is None or measured.get("scoring") != scoring:
        when = measured.get("date", "at an unknown date")
        raise StaleRecord(
            f"{path} (measured {when}) was not scored with this run's scoring code, test sets "
            f"and prompt limit, and {name}'s checkpoint is not here: retrain it "
            "(scripts/comparison.sh)"
        )
    return {**row, "carried": True}


def carried_note(models: list[dict[str, Any]]) -> list[str]:
    """The tables' footnote naming each carried row's measurement (markdown lines)."""
    rows = [row for row in models if row.get("carried")]
    if not rows:
        return []
    by_run: dict[str, list[str]] = {}
    for row in rows:
        measured = row["measured"]
        run = (
            f"{measured['date']} at {measured['commit']} on "
            f"{measured.get('machine', 'an unrecorded machine')}"
        )
        by_run.setdefault(run, []).append(row["label"])
    where = "; ".join(f"{run}: {', '.join(labels)}" for run, labels in by_run.items())
    timed_there = [
        row["label"] for row in rows if "latency_ms" in row and not row.get("timed_here")
    ]
    timing = (
        "sizes and latencies are this run's, each architecture timed with fresh weights"
        if not timed_there
        else "sizes and latencies are this run's (fresh weights), except for "
        f"{', '.join(timed_there)}, whose recipe no longer builds the recorded architecture: "
        "that run's, on that machine"
    )
    return [
        "† accuracy carried from the row's record in results/ (bench/compare_records.py): its"
        f" checkpoint was not on the machine of this run. Measured {where}; {timing}.",
        "",
    ]
