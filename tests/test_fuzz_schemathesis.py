"""Schemathesis against the live server's openapi.json: no 5xx, every answer as documented.

Runs the schemathesis CLI (a dev dependency; this test fails when it is missing) on every
operation with a fixed seed and a bounded number of examples, phases examples + coverage +
fuzzing, positive and negative data, every check but one: `positive_data_acceptance` expects
every schema-valid body to be accepted, which no image API can promise (a schema cannot say
"the bytes are a decodable PNG"), so it is excluded. Takes well under a minute here.

Run: ``python -m pytest -q tests/test_fuzz_schemathesis.py``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
from conftest import LiveServer

MAX_EXAMPLES = 25
SEED = 20261213


def schemathesis_cli() -> Path:
    cli = Path(sys.executable).parent / "schemathesis"
    assert cli.is_file(), "schemathesis is not installed: pip install -e '.[dev]'"
    return cli


def test_schemathesis_finds_no_5xx_and_no_schema_violation(
    live_server: LiveServer, tmp_path: Path
) -> None:
    schema = httpx.get(live_server.base_url + "/openapi.json", timeout=10).json()
    assert {"/grasp", "/healthz", "/readyz", "/v1/model"} <= set(schema["paths"])
    command = [
        str(schemathesis_cli()),
        "run",
        f"{live_server.base_url}/openapi.json",
        "--checks",
        "all",
        "--exclude-checks",
        "positive_data_acceptance",
        "--max-examples",
        str(MAX_EXAMPLES),
        "--seed",
        str(SEED),
        "--workers",
        "1",
        "--phases",
        "examples,coverage,fuzzing",
        "--request-timeout",
        "30",
        "--report",
        "junit",
        "--report-dir",
        str(tmp_path),
    ]
    # cwd: schemathesis keeps a .schemathesis/ cache folder where it runs.
    run = subprocess.run(command, capture_output=True, text=True, timeout=240, cwd=tmp_path)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output[-6000:]
    assert "passed" in output and "generated" in output, output[-2000:]
    assert httpx.get(live_server.base_url + "/readyz", timeout=10).status_code == 200
