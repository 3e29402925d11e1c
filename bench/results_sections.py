"""Sections of docs/results.md written by benches other than bench.compare, between markers.

    <!-- section: sampling -->
    ## Sampling robustness
    ...
    <!-- /section: sampling -->

`write_section(path, name, body)` replaces that section (or appends it at the end);
`kept_sections(path)` returns every such section of a file as text, so bench.compare, which
rewrites the rest of docs/results.md from its own results, keeps them. bench.sampling and
bench.realframes write theirs with ``--markdown docs/results.md``.
"""

from __future__ import annotations

import re
from pathlib import Path

_SECTION = re.compile(
    r"<!-- section: (?P<name>[\w.-]+) -->\n.*?<!-- /section: (?P=name) -->\n?", re.DOTALL
)


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- section: {name} -->", f"<!-- /section: {name} -->"


def write_section(path: Path, name: str, body: str) -> None:
    """Put `body` between `name`'s markers in `path`: in place if there, else at the end."""
    begin, end = _markers(name)
    block = f"{begin}\n{body.strip()}\n{end}\n"
    text = path.read_text() if path.is_file() else ""
    pattern = re.compile(re.escape(begin) + r"\n.*?" + re.escape(end) + r"\n?", re.DOTALL)
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text, count=1)
    else:
        text = f"{text.rstrip()}\n\n{block}" if text.strip() else block
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def kept_sections(path: Path) -> str:
    """Every marked section of `path`, each with its markers, ready to append ('' if none)."""
    if not path.is_file():
        return ""
    blocks = [match.group(0).rstrip("\n") + "\n" for match in _SECTION.finditer(path.read_text())]
    return "\n" + "\n".join(blocks) if blocks else ""
