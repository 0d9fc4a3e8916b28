"""Compile CasADi Functions to native code once and reuse them across processes.

CasADi's virtual machine costs a few microseconds per operation graph call; the
closed-loop simulator needs far less than that per 1 ms step. A Function is therefore
generated as C, compiled with the system C compiler into a shared library kept in a
cache folder keyed by the hash of the source, and loaded with :func:`casadi.external`.
Without a compiler the original (interpreted) Function is returned, with a warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca

__all__ = ["compile_function", "compiled_cached", "cache_dir", "c_compiler", "source_digest",
           "set_compile_reporter"]

# Told before and after each real compilation (not cache hits), so that long commands can
# say what the compiler is doing: reporter(message).
_reporter: Callable[[str], None] | None = None


def set_compile_reporter(reporter: Callable[[str], None] | None) -> None:
    """Install (or remove, with ``None``) the callback told about each compilation."""
    global _reporter
    _reporter = reporter


def cache_dir() -> Path:
    """Folder of compiled functions (``$MPC_SHARE_CACHE`` or ``~/.cache/mpc_share``)."""
    root = os.environ.get("MPC_SHARE_CACHE") or Path.home() / ".cache" / "mpc_share"
    path = Path(root) / "compiled"
    path.mkdir(parents=True, exist_ok=True)
    return path


def c_compiler() -> str | None:
    """The C compiler to use (``$CC``, else ``cc``/``gcc``), or ``None`` when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


def source_digest(*modules: object) -> str:
    """Hash of the source files of ``modules``: part of a cache key, so edits recompile."""
    digest = hashlib.sha256()
    for module in modules:
        digest.update(Path(module.__file__).read_bytes())  # type: ignore[attr-defined]
    return digest.hexdigest()[:16]


def compiled_cached(name: str, key: str, build: Callable[[], ca.Function],
                    flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """Load the compiled Function cached under ``key``, else ``build()`` and compile it.

    Use when building the graph itself is costly (tables computed from geometry): the key
    must identify everything the graph depends on.
    """
    library = cache_dir() / f"{name}_k{key}.so"
    if library.exists() and c_compiler() is not None \
            and not os.environ.get("MPC_SHARE_NO_COMPILE"):
        return ca.external(name, str(library))
    return compile_function(build(), flags, library=library)


def compile_function(function: ca.Function, flags: tuple[str, ...] = ("-O2",),
                     library: Path | None = None) -> ca.Function:
    """A natively compiled copy of ``function`` (same name, inputs and outputs).

    The compiled library is cached: a second call with the same graph costs only the
    code generation and a hash.
    """
    compiler = c_compiler()
    if compiler is None or os.environ.get("MPC_SHARE_NO_COMPILE"):
        if compiler is None:
            warnings.warn("no C compiler found: running CasADi functions interpreted (slower)",
                          RuntimeWarning, stacklevel=2)
        return function
    name = function.name()
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(function)
        source = Path(gen.generate(tmp + os.sep))
        code = source.read_bytes()
        if library is None:
            key = hashlib.sha256(code + " ".join(flags).encode()).hexdigest()[:20]
            library = cache_dir() / f"{name}_{key}.so"
        if not library.exists():
            partial = library.with_suffix(f".{os.getpid()}.tmp")
            if _reporter is not None:
                _reporter(f"compiling {name} ({len(code) // 1024} kB of C, {compiler} "
                          f"{' '.join(flags)}; cached for later runs)")
            started = time.perf_counter()
            result = subprocess.run(
                [compiler, *flags, "-shared", "-fPIC", str(source), "-o", str(partial), "-lm"],
                capture_output=True, text=True,
            )
            if _reporter is not None:
                _reporter(f"compiled {name} in {time.perf_counter() - started:.1f} s")
            if result.returncode != 0:
                partial.unlink(missing_ok=True)
                warnings.warn(f"compiling {name} failed, running it interpreted: "
                              f"{result.stderr.strip()[:300]}", RuntimeWarning, stacklevel=2)
                return function
            os.replace(partial, library)  # atomic: concurrent processes never see half a file
    return ca.external(name, str(library))
