"""What produced a result file: tool version, options, input checksums, date.

Written as the ``provenance`` object of every identification result, so that a JSON found
on disk says which version computed it, from which exact logs, with which options.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = ["tool_version", "file_sha256", "provenance"]


def tool_version() -> str:
    """The installed ``mpc-share`` version (``"unknown"`` from an uninstalled tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mpc-share")
    except PackageNotFoundError:
        return "unknown"


def file_sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def provenance(inputs: Iterable[str | os.PathLike[str]], options: Mapping[str, Any],
               argv: list[str] | None = None) -> dict[str, Any]:
    """The ``provenance`` object of a result.

    Parameters
    ----------
    inputs : input files (their SHA-256 and size are recorded).
    options : the options the result depends on, JSON-ready (``fix``, ``bounds``, ...).
    argv : the command line (default: this process's ``sys.argv``).

    Returns
    -------
    dict
        ``tool``, ``version``, ``date`` (UTC, ISO 8601), ``command`` (list of str),
        ``options``, ``inputs`` (``[{"file", "sha256", "bytes"}]``), ``python``.
    """
    files = []
    for path in inputs:
        path = Path(path)
        files.append({"file": str(path), "sha256": file_sha256(path),
                      "bytes": path.stat().st_size})
    return {
        "tool": "mpc-share",
        "version": tool_version(),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": list(sys.argv if argv is None else argv),
        "options": dict(options),
        "inputs": files,
        "python": sys.version.split()[0],
    }
