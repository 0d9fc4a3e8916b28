"""Compile CasADi Functions to native code once and reuse them across processes.

CasADi's virtual machine costs a few microseconds per operation graph call; the
closed-loop simulator needs far less than that per 1 ms step. A Function is therefore
generated as C, compiled with the system C compiler into a shared library kept in a
cache folder keyed by the hash of the source, and loaded with :func:`casadi.external`.
Without a compiler the original (interpreted) Function is returned, with a warning.

Loading a shared library runs its code, so the cache never loads a file it did not write:
next to every library ``NAME.so`` it writes ``NAME.so.sha256`` (atomically, after the
library), and a library is loaded only if it is a regular file (not a link) owned by this
user, not writable by group or others, in a folder owned by this user and not writable by
others, and its SHA-256 matches the recorded one. Anything else is compiled again. When
the cache folder itself is shared (writable by others, e.g. ``MPC_SHARE_CACHE`` on a
common folder) or cannot be created, the libraries go to a private temporary folder of
this process instead, removed when the process exits.

An interrupted compilation leaves nothing behind: the compiler runs in its own process
group (:func:`run_tool`), which is killed and reaped when Ctrl-C or SIGTERM reaches this
process (:func:`terminate_raises` turns SIGTERM into ``SystemExit`` for that); its
partial output ``.NAME.so.PID.tmp`` is then removed, and such files of processes that no
longer exist (killed with SIGKILL) are swept when the cache folder is first used.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import os
import re
import shutil
import signal
import stat
import subprocess
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import casadi as ca

__all__ = ["compile_function", "compiled_cached", "cached_library", "compiled_c_library",
           "cache_dir", "build_library", "c_compiler", "source_digest", "trusted_library",
           "set_compile_reporter", "run_tool", "terminate_raises", "TERMINATED_EXIT"]

DIGEST_SUFFIX = ".sha256"
_private_dir: Path | None = None
_swept: set[Path] = set()
# Exit code of a process ended by SIGTERM through terminate_raises (128 + the signal, as
# a shell reports it).
TERMINATED_EXIT = 128 + int(signal.SIGTERM)
# Temporary files of this cache: ".NAME.PID.tmp" or ".NAME.PID.rRANDOM.tmp".
_KILL_GRACE = 2.0  # s a compiler gets to remove its temporary files when interrupted
_TEMP_NAME = re.compile(r"^\..+\.(\d+)(\.r[A-Za-z0-9_]+)?\.tmp$")


def _raise_terminated(signum: int, frame: object) -> None:
    raise SystemExit(TERMINATED_EXIT)


@contextlib.contextmanager
def terminate_raises() -> Iterator[None]:
    """Within the block (or the decorated function), SIGTERM raises ``SystemExit(143)``.

    Python's default for SIGTERM ends the process on the spot, skipping ``finally``
    blocks: temporary folders and compiler processes would be left behind. Nothing is
    changed outside the main thread or when SIGTERM already has a handler.
    """
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _kill_group(process: subprocess.Popen) -> None:
    """End ``process`` and every process of its group (cc1, as, ld), and reap it.

    SIGTERM first, so that the compiler driver removes its own temporary files; whatever
    is still there after a grace period gets SIGKILL.
    """
    def signal_group(signum: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if hasattr(os, "killpg"):
                os.killpg(process.pid, signum)
            else:  # pragma: no cover - no process groups (Windows)
                process.kill()

    signal_group(signal.SIGTERM)
    deadline = time.monotonic() + _KILL_GRACE
    while True:
        try:
            process.wait(timeout=max(deadline - time.monotonic(), 0.0))
            break
        except subprocess.TimeoutExpired:
            break
        except BaseException:  # noqa: BLE001 - a second Ctrl-C: finish the clean-up first
            continue
    signal_group(signal.SIGKILL)  # the group's stragglers, and the driver if it hung
    while True:
        try:
            process.wait()
            return
        except BaseException:  # noqa: BLE001
            continue


@terminate_raises()
def run_tool(command: Sequence[str], *, cwd: str | Path | None = None
             ) -> subprocess.CompletedProcess:
    """Run a compiler or ``make`` to the end and capture its output (text).

    The tool runs in its own process group (a new session): when this process is
    interrupted (``KeyboardInterrupt``, SIGTERM, any exception while waiting) the whole
    group is killed and reaped before the exception goes on, so that no ``cc1`` or ``ld``
    keeps running and writing files.
    """
    process = subprocess.Popen(list(command), cwd=cwd, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True,
                               start_new_session=hasattr(os, "killpg"))
    try:
        stdout, stderr = process.communicate()
    except BaseException:
        _kill_group(process)
        raise
    return subprocess.CompletedProcess(list(command), process.returncode, stdout, stderr)

# Told before and after each real compilation (not cache hits), so that long commands can
# say what the compiler is doing: reporter(message).
_reporter: Callable[[str], None] | None = None


def set_compile_reporter(reporter: Callable[[str], None] | None) -> None:
    """Install (or remove, with ``None``) the callback told about each compilation."""
    global _reporter
    _reporter = reporter


def cache_dir() -> Path:
    """Folder of compiled functions (``$MPC_SHARE_CACHE`` or ``~/.cache/mpc_share``).

    A folder that other users could write into is not used: a private temporary folder
    of this process is returned instead (with a warning, once).
    """
    global _private_dir
    root = os.environ.get("MPC_SHARE_CACHE") or Path.home() / ".cache" / "mpc_share"
    path = Path(root) / "compiled"
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        problem = None if _owned_and_private(path, directory=True) else \
            "is writable by others or not owned by this user"
    except OSError as exc:
        problem = f"cannot be created ({exc.strerror or exc})"
    if problem is None:
        if path not in _swept:
            _swept.add(path)
            _sweep_stale(path)
        return path
    if _private_dir is None or not _private_dir.is_dir():
        _private_dir = Path(tempfile.mkdtemp(prefix="mpc_share_compiled_"))
        atexit.register(_remove_private, _private_dir, os.getpid())
        warnings.warn(f"compiled-function cache {path} {problem}: using the private folder "
                      f"{_private_dir} instead (removed at exit)", RuntimeWarning,
                      stacklevel=2)
    return _private_dir


def _remove_private(folder: Path, owner: int) -> None:
    """At exit: remove the private folder, in the process that made it only (a forked
    child that exits normally inherits the handler)."""
    if os.getpid() == owner:
        shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # someone else's process (or not a pid we can judge): keep its file
    return True


def _sweep_stale(folder: Path) -> None:
    """Remove the temporary files of processes that no longer exist (a compilation ended
    by SIGKILL cannot remove its own)."""
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            match = _TEMP_NAME.match(entry.name)
            if match and entry.is_file(follow_symlinks=False) \
                    and int(match.group(1)) != os.getpid() and not _alive(int(match.group(1))):
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)


def _owned_and_private(path: Path, directory: bool = False) -> bool:
    """Owned by this user, not a symbolic link, not writable by group or others."""
    try:
        info = path.lstat()
    except OSError:
        return False
    kind_ok = stat.S_ISDIR(info.st_mode) if directory else stat.S_ISREG(info.st_mode)
    owner_ok = not hasattr(os, "getuid") or info.st_uid == os.getuid()
    return kind_ok and owner_ok and not info.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def trusted_library(library: Path) -> bool:
    """Whether ``library`` is a shared library this cache wrote and nobody changed since.

    Its folder and the file must be this user's and not writable by others, and its
    SHA-256 must equal the one recorded in ``library.sha256`` when it was written.
    """
    library = Path(library)
    record = library.with_name(library.name + DIGEST_SUFFIX)
    if not (_owned_and_private(library.parent, directory=True) and _owned_and_private(library)
            and _owned_and_private(record)):
        return False
    try:
        return record.read_text().strip() == _sha256(library)
    except OSError:
        return False


def _install(partial: Path, library: Path) -> None:
    """Move a freshly compiled ``partial`` to ``library`` and record its SHA-256.

    Both renames are atomic: a concurrent process sees either no library, or a library
    whose record is missing or stale (it then compiles its own), never half a file.
    """
    os.chmod(partial, 0o600)
    digest = _sha256(partial)
    os.replace(partial, library)
    record = library.with_name(library.name + DIGEST_SUFFIX)
    handle, temp = tempfile.mkstemp(prefix=f".{record.name}.{os.getpid()}.r", suffix=".tmp",
                                    dir=library.parent)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(digest + "\n")
        os.replace(temp, record)
    finally:
        Path(temp).unlink(missing_ok=True)


def report_compile(message: str) -> None:
    """Tell the installed compile reporter (if any) about a real compilation."""
    if _reporter is not None:
        _reporter(message)


def c_compiler() -> str | None:
    """The C compiler to use (``$CC``, else ``cc``/``gcc``), or ``None`` when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


# Flags of the simulator's step, the hottest loop: -march=native
# makes them about 40 % faster (vector units, fused multiply-add: results move by ~1e-15),
# so their cache keys carry a fingerprint of this CPU (cpu_fingerprint()).
NATIVE_FLAGS = ("-O3", "-march=native")


def cpu_fingerprint() -> str:
    """A short hash of this CPU's model and instruction sets (part of a cache key of
    code compiled with ``-march=native``: a shared cache folder must not hand it to
    another CPU)."""
    import platform

    text = platform.machine() + platform.processor()
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        text += "".join(sorted({line for line in lines
                                if line.startswith(("model name", "flags"))}))
    except OSError:
        pass
    return hashlib.sha256(text.encode()).hexdigest()[:8]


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
    library = cached_library(name, key)
    if c_compiler() is not None and not os.environ.get("MPC_SHARE_NO_COMPILE") \
            and trusted_library(library):
        return ca.external(name, str(library))
    return compile_function(build(), flags, library=library)


def cached_library(name: str, key: str) -> Path:
    """Where :func:`compiled_cached` keeps the library of ``name`` under ``key``."""
    return cache_dir() / f"{name}_k{key}.so"


@terminate_raises()
def compiled_c_library(name: str, source: str,
                       flags: tuple[str, ...] = ("-O2",)) -> Path | None:
    """A shared library of hand-written C ``source``, compiled once and cached.

    The cache key is the source and the flags, so the library is shared by every caller
    whose data differ (it is loaded with :mod:`ctypes`). Returns ``None`` without a C
    compiler, with ``MPC_SHARE_NO_COMPILE`` set, or when compiling fails (with a warning).
    """
    compiler = c_compiler()
    if compiler is None or os.environ.get("MPC_SHARE_NO_COMPILE"):
        return None
    key = hashlib.sha256((source + " ".join(flags)).encode()).hexdigest()[:20]
    library = cache_dir() / f"{name}_{key}.so"
    if trusted_library(library):
        return library
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.c"
        path.write_text(source)
        if not build_library(library, [*flags, "-shared", "-fPIC", str(path)], name,
                             f"compiling {name} ({compiler} {' '.join(flags)}; cached for "
                             "later runs)"):
            return None
    return library


def build_library(library: Path, arguments: Sequence[str], what: str, message: str,
                  cwd: Path | None = None) -> bool:
    """Compile into the cache's ``library`` (atomically, with its SHA-256 record).

    Parameters
    ----------
    library : the library's path in :func:`cache_dir`.
    arguments : the compiler's flags and sources (not the compiler, the output or ``-lm``).
    what : what is compiled, for the warning when it fails.
    message : told to the compile reporter before compiling.
    cwd : folder the compiler runs in (relative sources and include paths).

    Returns
    -------
    bool
        ``False`` (with a warning) when there is no compiler or it failed.
    """
    compiler = c_compiler()
    if compiler is None:
        return False
    partial = library.with_name(f".{library.name}.{os.getpid()}.tmp")
    report_compile(message)
    try:
        result = run_tool([compiler, *arguments, "-o", str(partial), "-lm"], cwd=cwd)
        if result.returncode != 0:
            warnings.warn(f"compiling {what} failed: {result.stderr.strip()[:300]}",
                          RuntimeWarning, stacklevel=3)
            return False
        _install(partial, library)
        return True
    finally:
        partial.unlink(missing_ok=True)


@terminate_raises()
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
        if not trusted_library(library):
            partial = library.with_name(f".{library.name}.{os.getpid()}.tmp")
            if _reporter is not None:
                _reporter(f"compiling {name} ({len(code) // 1024} kB of C, {compiler} "
                          f"{' '.join(flags)}; cached for later runs)")
            started = time.perf_counter()
            try:
                result = run_tool([compiler, *flags, "-shared", "-fPIC", str(source), "-o",
                                   str(partial), "-lm"])
                if _reporter is not None:
                    _reporter(f"compiled {name} in {time.perf_counter() - started:.1f} s")
                if result.returncode != 0:
                    warnings.warn(f"compiling {name} failed, running it interpreted: "
                                  f"{result.stderr.strip()[:300]}", RuntimeWarning,
                                  stacklevel=2)
                    return function
                _install(partial, library)
            finally:
                partial.unlink(missing_ok=True)
    return ca.external(name, str(library))
