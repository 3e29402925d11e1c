"""The suite's two phases (scripts/test.sh): every test file that starts a server, a cluster, a
container or a browser runs in the serial phase, alone; the rest share the CPU, each pytest-xdist
worker with its share of the cores (tests/conftest.py).

    python -m pytest -q tests/test_suite_phases.py
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from conftest import ORIGINAL_ENVIRONMENT, REPO_ROOT, SERIAL_FILES, share_the_cores_between_workers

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


def test_each_worker_gets_its_share_of_the_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    cores = len(os.sched_getaffinity(0))
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1 and "OMP_NUM_THREADS" not in ORIGINAL_ENVIRONMENT:  # this very run
        # What torch reads when it loads and subprocesses inherit (a bench's main() may set
        # torch's threads for its own figures later, in-process).
        assert os.environ["OMP_NUM_THREADS"] == str(max(1, cores // workers))
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    share_the_cores_between_workers()
    assert os.environ["OMP_NUM_THREADS"] == str(max(1, cores // 2))
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # one the caller chose is kept
    share_the_cores_between_workers()
    assert os.environ["OMP_NUM_THREADS"] == "7"
