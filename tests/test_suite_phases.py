"""The suite's two phases (scripts/test.sh): every test file that starts a server, a cluster, a
container or a browser runs in the serial phase, alone; the rest may share the CPU.

    python -m pytest -q tests/test_suite_phases.py
"""

from __future__ import annotations

import re
from pathlib import Path

from conftest import REPO_ROOT, SERIAL_FILES

# What a test file does when it needs the machine to itself: a service process or an
# in-process uvicorn server, bench.load's spawned server, Ray Serve, podman, Chromium.
NEEDS_THE_MACHINE = re.compile(
    r"start_server\(|live_server|LiveServer|uvicorn\.|bench\.load|serve\.run|import ray"
    r"|podman|chromium|schemathesis"
)


def test_every_file_that_starts_a_server_runs_in_the_serial_phase() -> None:
    files = sorted((REPO_ROOT / "tests").glob("test_*.py"))
    needing = {path.name for path in files if NEEDS_THE_MACHINE.search(path.read_text())}
    needing.discard(Path(__file__).name)
    assert needing, "the pattern no longer finds the server tests"
    assert needing - SERIAL_FILES == set()
    assert not SERIAL_FILES - {path.name for path in files}  # no stale names


def test_ci_runs_both_phases() -> None:
    script = (REPO_ROOT / "scripts" / "test.sh").read_text()
    assert '-m "not serial"' in script and "-m serial" in script
