"""Write the service's OpenAPI schema to openapi.json at the repository root.

    python scripts/dump_openapi.py           # rewrite openapi.json
    python scripts/dump_openapi.py --check   # exit 1 when openapi.json is stale

The schema comes from ``create_app(settings).openapi()`` with default settings; building the app
loads no model, so this needs neither the model folder nor torch.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from service.app import create_app  # noqa: E402
from service.settings import Settings  # noqa: E402

OPENAPI_PATH = REPO_ROOT / "openapi.json"


def render() -> str:
    schema = create_app(Settings()).openapi()
    return json.dumps(schema, indent=2, sort_keys=False) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="fail when openapi.json is stale")
    args = parser.parse_args()
    text = render()
    if args.check:
        current = OPENAPI_PATH.read_text() if OPENAPI_PATH.exists() else ""
        if current != text:
            print("openapi.json is stale: run python scripts/dump_openapi.py", file=sys.stderr)
            return 1
        return 0
    OPENAPI_PATH.write_text(text)
    print(f"wrote {OPENAPI_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
