"""How messages name an option: the library's keyword or the command line's flag.

Library code says which option a user can change (``option("rate")``) without knowing
how the user calls it; the command line (the only layer that knows flags) runs each
command inside :func:`spelled_as` with its flags. In Python a message reads ``rate=HZ``;
from ``mpc-share`` it reads ``--rate HZ``. The spelling is a context variable, not a
module dict rewritten in place: it is reset when the command ends, even on an error.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar

__all__ = ["LIBRARY_SPELLING", "option", "spelled_as"]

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
_SPELLING: ContextVar[Mapping[str, str]] = ContextVar("mpc_share_option_spelling",
                                                      default=LIBRARY_SPELLING)


@contextmanager
def spelled_as(spelling: Mapping[str, str]) -> Iterator[None]:
    """Within the block, :func:`option` spells the options of ``spelling`` its way (the
    command line passes its flags); the others keep the library's spelling."""
    token = _SPELLING.set({**LIBRARY_SPELLING, **spelling})
    try:
        yield
    finally:
        _SPELLING.reset(token)


def option(key: str, /, **fields: str) -> str:
    """How to write option ``key``, with ``fields`` filled into its template.

    Examples
    --------
    >>> option("fix", name="Kr", value="1.07")
    "fix={'Kr': 1.07}"
    """
    return _SPELLING.get().get(key, key).format(**fields)
