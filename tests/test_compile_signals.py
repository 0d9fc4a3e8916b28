"""Interrupted compilations leave nothing behind: no compiler process, no ``.tmp`` file in
the compiled-function cache, no temporary folder beside an export or in the temporary
directory. Each case runs the command line in a child process with a fresh cache (so a
compilation really happens), waits until a compiler of that child runs, signals the
child alone and then looks for survivors by an environment marker that every
descendant inherits (process groups do not find them: the compiler has its own)."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from mpc_share import _compiled
from mpc_share._compiled import c_compiler
from tests import _tiers as tiers

pytestmark = pytest.mark.needs_cc

ROOT = Path(__file__).resolve().parent.parent
needs_cc = tiers.needs_cc(c_compiler() is None or not Path("/proc/self/environ").exists(),
                          "needs a C compiler and /proc")
COMPILER_PROGRAMS = {"cc", "gcc", "cc1", "as", "collect2", "ld"}


def _marked(marker: str) -> dict[int, str]:
    """Live processes whose environment carries ``marker``: pid -> program name."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            name = (entry / "comm").read_text().strip()
        except OSError:
            continue  # gone, or a zombie
        if marker.encode() in environ:
            found[int(entry.name)] = name
    return found


def _child_env(tmp_path: Path, marker: str) -> dict[str, str]:
    (tmp_path / "tmp").mkdir()
    return {**os.environ, "PYTHONPATH": str(ROOT), "MPC_SHARE_CACHE": str(tmp_path / "cache"),
            "TMPDIR": str(tmp_path / "tmp"), "MPC_SHARE_SIGNAL_TEST": marker}


def _signal_during_compile(args: list[str], tmp_path: Path, signum: int
                           ) -> subprocess.CompletedProcess:
    marker = f"MPC_SHARE_SIGNAL_TEST={uuid.uuid4()}"
    env = _child_env(tmp_path, marker.split("=", 1)[1])
    child = subprocess.Popen([sys.executable, "-m", "mpc_share", *args], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while not COMPILER_PROGRAMS & set(_marked(marker).values()):
            assert child.poll() is None, "the command ended before compiling anything"
            assert time.monotonic() < deadline, "no compilation started"
            time.sleep(0.02)
        time.sleep(0.1)  # well inside the compilation
        child.send_signal(signum)
        out, err = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    # Whatever survives the child is an orphan of it; give the kernel a moment.
    for _ in range(100):
        if not _marked(marker):
            break
        time.sleep(0.05)
    assert _marked(marker) == {}, "processes of the interrupted command survive"
    leftovers = [p for p in (tmp_path / "cache").rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    assert list((tmp_path / "tmp").iterdir()) == []  # the command's temporary folders
    return subprocess.CompletedProcess(args, child.returncode, out, err)


@needs_cc
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_simulates_compile_leaves_nothing(tmp_path, signum):
    done = _signal_during_compile(["simulate", "--duration", "2"], tmp_path, signum)
    assert done.returncode == (130 if signum == signal.SIGINT else _compiled.TERMINATED_EXIT)
    assert "Traceback" not in done.stderr


@needs_cc
def test_sigterm_during_export_leaves_nothing(tmp_path):
    target = tmp_path / "out" / "solver"
    done = _signal_during_compile(["export", "-o", str(target), "--horizon", "10"], tmp_path,
                                  signal.SIGTERM)
    assert done.returncode == _compiled.TERMINATED_EXIT
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()  # the parent it created, the .tmp sibling


def _dead_pid() -> int:
    gone = subprocess.Popen(["true"])
    gone.wait()
    return gone.pid


def test_stale_temporary_files_of_dead_processes_are_swept(tmp_path, monkeypatch):
    monkeypatch.setenv("MPC_SHARE_CACHE", str(tmp_path))
    folder = tmp_path / "compiled"
    folder.mkdir(mode=0o700)
    dead, alive = _dead_pid(), os.getppid()
    stale = [folder / f".mpc_sim_k0123.so.{dead}.tmp",
             folder / f".mpc_sim_k0123.so.sha256.{dead}.rx1_y2z3.tmp"]
    kept = [folder / f".mpc_sim_k0123.so.{alive}.tmp", folder / "mpc_sim_k0123.so",
            folder / f"notes.{dead}.tmp"]
    for path in (*stale, *kept):
        path.write_bytes(b"x")
    monkeypatch.setattr(_compiled, "_swept", set())
    assert _compiled.cache_dir() == folder
    assert [p.exists() for p in stale] == [False, False]
    assert [p.exists() for p in kept] == [True, True, True]


def test_a_cache_folder_that_cannot_be_created_falls_back_and_is_removed_at_exit(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code = ("import warnings, mpc_share._compiled as c\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    path = c.cache_dir()\n"
            "print(path); print(path.is_dir()); print(w[0].message)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPC_SHARE_CACHE": str(blocker / "cache"),
           "TMPDIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    path, is_dir, message = done.stdout.splitlines()
    assert Path(path).name.startswith("mpc_share_compiled_") and is_dir == "True"
    assert "cannot be created" in message and str(blocker / "cache") in message
    assert not Path(path).exists()  # removed when the process exited


def test_the_export_names_the_file_a_file_size_limit_stopped(tmp_path):
    limit = 200_000  # bytes: reference.bin is larger

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code = ("from mpc_share.codegen import export_solver\n"
            "from mpc_share.mpc import MPCSettings\n"
            "import sys\n"
            "try:\n"
            "    export_solver(sys.argv[1], settings=MPCSettings(horizon=10),\n"
            "                  reference_duration=40.0)\n"
            "except OSError as exc:\n"
            "    print(exc.filename); print(exc.strerror)\n")
    target = tmp_path / "solver"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPC_SHARE_NO_COMPILE": "1"}
    done = subprocess.run([sys.executable, "-c", code, str(target)], env=env,
                          capture_output=True, text=True, preexec_fn=limited, timeout=600)
    assert done.returncode == 0, done.stderr
    filename, cause = done.stdout.splitlines()
    assert filename == str(target / "reference.bin")
    assert cause == os.strerror(27)  # EFBIG, "File too large"
    assert list(tmp_path.iterdir()) == []  # nothing left behind
