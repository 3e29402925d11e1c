"""Schemathesis against the live server's openapi.json: no 5xx, every answer as documented.

Runs the schemathesis CLI (a dev dependency; this test fails when it is missing) on every
operation with a fixed seed and a bounded number of examples, phases examples + coverage +
fuzzing, positive and negative data, every check. `positive_data_acceptance` holds the
documented request schema to what the server validates: a schema-valid body may still be
refused for what no schema can say (the bytes are not a decodable image: 400/415, too many
pixels: 413, busy: 503), but never with 422 or any other status. Takes about a minute here.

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
# Besides schemathesis's defaults (2xx, 3xx, 401, 403, 404, 409, 429, 5xx, the last failing
# not_a_server_error anyway): what a schema-valid request may still get, see the docstring.
CONFIG = """\
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "400", "401", "404", "413", "415", "503"]
"""


def schemathesis_cli() -> Path:
    cli = Path(sys.executable).parent / "schemathesis"
    assert cli.is_file(), "schemathesis is not installed: pip install -e '.[dev]'"
    return cli


def test_schemathesis_finds_no_5xx_and_no_schema_violation(
    live_server: LiveServer, tmp_path: Path
) -> None:
    schema = httpx.get(live_server.base_url + "/openapi.json", timeout=10).json()
    assert {"/grasp", "/healthz", "/readyz", "/v1/model"} <= set(schema["paths"])
    config_file = tmp_path / "schemathesis.toml"
    config_file.write_text(CONFIG)
    command = [
        str(schemathesis_cli()),
        "--config-file",
        str(config_file),
        "run",
        f"{live_server.base_url}/openapi.json",
        "--checks",
        "all",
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
