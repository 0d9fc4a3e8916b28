"""A package's public names imported on first use (module ``__getattr__``, PEP 562)."""

from __future__ import annotations

import importlib
import sys

TYPE_CHECKING = False  # not ``typing``: the bare package stays a few milliseconds
if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Mapping
    from typing import Any


def exports_of(names: Mapping[str, Iterable[str]]) -> dict[str, tuple[str, str]]:
    """``{name: (module, name)}`` from ``{module: names it exports}``."""
    return {name: (module, name) for module, module_names in names.items()
            for name in module_names}


def lazy_getattr(package: str, exports: dict[str, tuple[str, str]]) -> Callable[[str], Any]:
    """The ``__getattr__`` of ``package``, whose names ``exports`` maps to
    ``(module, attribute)``: the module is imported when the name is first used, and the
    value kept in the package so that later look-ups do not come here."""

    def __getattr__(name: str) -> Any:
        try:
            module, attribute = exports[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(module), attribute)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__


def lazy_dir(namespace: dict[str, Any], public: Iterable[str]) -> Callable[[], list[str]]:
    """The ``__dir__`` of a lazy package: what it holds already and its public names."""

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __dir__
