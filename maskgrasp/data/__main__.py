"""Command line of maskgrasp.data: ``python -m maskgrasp.data check DIR [--json] [--limit N]``.

Generation and statistics have their own modules: ``python -m maskgrasp.data.synth`` and
``python -m maskgrasp.data.stats``.
"""

from __future__ import annotations

import sys

USAGE = "usage: python -m maskgrasp.data check DIR [--json] [--limit N]"


def main(argv: list[str] | None = None) -> int:
    arguments = sys.argv[1:] if argv is None else argv
    if not arguments or arguments[0] != "check":
        print(USAGE, file=sys.stderr)
        return 2
    from maskgrasp.data.check import main as check_main

    return check_main(arguments[1:])


if __name__ == "__main__":
    sys.exit(main())
