"""The test tiers (pyproject.toml registers them; docs/getting-started.md lists them).

The README's ``pytest`` runs the fast tier; ``pytest -m "slow or notebooks or needs_cc"``
the heavier ones, which CI runs too:

- ``slow``: long runs (many identifications, whole benchmarks in small);
- ``notebooks``: the notebooks executed top to bottom;
- ``needs_cc``: builds C (exports, FMUs, the C step): skipped where no compiler exists.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import pytest

Test = TypeVar("Test", bound=Callable)


def needs_cc(missing: bool, reason: str = "needs a C compiler") -> Callable[[Test], Test]:
    """Mark a test of the ``needs_cc`` tier, skipped when ``missing`` (no compiler here)."""
    skip = pytest.mark.skipif(missing, reason=reason)

    def mark(test: Test) -> Test:
        return pytest.mark.needs_cc(skip(test))

    return mark
