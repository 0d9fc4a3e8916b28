"""How messages name an option: the library's keyword or the command line's flag.

Library code says which option a user can change (``option("rate")``) without knowing
how the user calls it; the command line (the only layer that knows flags) installs its
spelling once at start-up. In Python a message reads ``rate=HZ``; from ``mpc-share`` it
reads ``--rate HZ``.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["LIBRARY_SPELLING", "option", "set_spelling"]

# Option name -> how a Python caller passes it (a str.format template of its fields).
LIBRARY_SPELLING: dict[str, str] = {
    "rate": "rate=HZ",
    "fill": "fill='{mode}'",
    "max_gap": "max_gap=SECONDS",
    "fix": "fix={{'{name}': {value}}}",
    "bounds": "bounds={{'{name}': (LO, HI)}}",
    "out": "out",
    "out_dir": "out_dir",
    "dask": "dask",
    "ident_range": "ident_range",
    "valid_range": "valid_range",
    "road_id": "road_id=ID",
    "lane": "lane=ID",
}
_spelling: dict[str, str] = dict(LIBRARY_SPELLING)


def set_spelling(spelling: Mapping[str, str]) -> None:
    """Replace the spelling of some options (the command line passes its flags)."""
    _spelling.update(spelling)


def option(key: str, /, **fields: str) -> str:
    """How to write option ``key``, with ``fields`` filled into its template.

    Examples
    --------
    >>> option("fix", name="Kr", value="1.07")
    "fix={'Kr': 1.07}"
    """
    return _spelling.get(key, key).format(**fields)
