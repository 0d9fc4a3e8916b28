"""Atomic file output: a failed command leaves no partial file behind (docs/cli.md).

Everything is written to a temporary sibling of the target and moved into place with
:func:`os.replace`, which is atomic on one file system. Files get the permissions a
plain ``open(..., "w")`` would give (``0o666`` less the umask), not ``mkstemp``'s 0600.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

__all__ = ["temporary_sibling", "write_files", "naming", "naming_errors"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def naming(exc: BaseException, target: str | os.PathLike[str]) -> BaseException:
    """``exc``, or for an OSError that names no file (a full disk seen by Arrow's or
    zipfile's writers) the same error naming ``target``: the message says which output
    could not be written."""
    if isinstance(exc, OSError) and not exc.filename:
        named = OSError(exc.errno, " ".join((exc.strerror or str(exc)).split()), str(target))
        named.__cause__ = exc
        return named
    return exc


@contextmanager
def naming_errors(target: str | os.PathLike[str]) -> Iterator[None]:
    """Within the block, an OSError that names no file is re-raised naming ``target``
    (the output the block makes, e.g. from its temporary build files)."""
    try:
        yield
    except OSError as exc:
        named = naming(exc, target)
        if named is exc:
            raise
        raise named from exc


@contextmanager
def temporary_sibling(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success it replaces ``target``.

    On an exception the temporary file is removed and ``target`` is left as it was.
    """
    target = Path(target)
    handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(handle)
    temp = Path(name)
    try:
        with naming_errors(target):
            yield temp
            os.chmod(temp, 0o666 & ~_umask())
            os.replace(temp, target)
    finally:
        temp.unlink(missing_ok=True)


def write_files(files: Mapping[Path, bytes | str]) -> None:
    """Write every file to a temporary sibling first, then move them all into place.

    On any failure (a full disk in the middle of a file included) no temporary file is
    left and no target is touched, unless the failure came while moving them into place.
    """
    temps: list[tuple[Path, Path]] = []
    try:
        for target, content in files.items():
            handle, name = tempfile.mkstemp(prefix=f".{Path(target).name}.", suffix=".tmp",
                                            dir=Path(target).parent)
            # Tracked before the first byte is written: a failed write must not leave it.
            temps.append((Path(name), Path(target)))
            data = content.encode() if isinstance(content, str) else content
            try:
                with os.fdopen(handle, "wb") as stream:
                    stream.write(data)
            except OSError as exc:
                raise naming(exc, target) from exc
            os.chmod(name, 0o666 & ~_umask())
        for temp, target in temps:
            os.replace(temp, target)
    finally:
        for temp, _ in temps:
            temp.unlink(missing_ok=True)
