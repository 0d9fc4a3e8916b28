"""Write a generated docs file, or check that it is up to date (the docs generators'
common ``--check`` behaviour)."""

from __future__ import annotations

import sys
from pathlib import Path


def write_or_check(path: Path, text: str, argv: list[str], script: str) -> int:
    """Write ``text`` to ``path``; with ``--check`` in ``argv``, only compare (exit code 1
    and a one-line message naming ``script`` when the file differs)."""
    if "--check" in argv:
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            print(f"{path} is out of date: run python {script}", file=sys.stderr)
            return 1
        return 0
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0
