"""Command line of maskgrasp.data: ``check`` a folder, or ``import`` a real dataset into one.

    python -m maskgrasp.data check DIR [--json] [--limit N]
    python -m maskgrasp.data import --format cornell|jacquard|multiobject|labels SRC --out DST

Generation and statistics have their own modules: ``python -m maskgrasp.data.synth`` and
``python -m maskgrasp.data.stats``. Importing: docs/own-data.md.
"""

from __future__ import annotations

import sys

USAGE = (
    "usage: python -m maskgrasp.data check DIR [--json] [--limit N]\n"
    "       python -m maskgrasp.data import --format FORMAT SRC --out DST [--names FILE]"
)


def main(argv: list[str] | None = None) -> int:
    arguments = sys.argv[1:] if argv is None else argv
    if not arguments or arguments[0] not in ("check", "import"):
        print(USAGE, file=sys.stderr)
        return 2
    if arguments[0] == "import":
        from maskgrasp.data.importers import main as import_main

        return import_main(arguments[1:])
    from maskgrasp.data.check import main as check_main

    return check_main(arguments[1:])


if __name__ == "__main__":
    sys.exit(main())
