"""The command line in a core install: no click, do-mpc, Dask, asammdf or fmpy.

Each case runs the CLI in a child interpreter where importing one of those packages fails
(``sys.modules[name] = None``), as in ``pip install .`` without extras (Typer vendors its
own click there). ``.ci/core_smoke.sh`` runs the same checks in a real core install.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpc_share._compiled import c_compiler

REPO = Path(__file__).resolve().parents[1]
OPTIONAL = ("click", "do_mpc", "dask", "distributed", "asammdf", "fmpy")
LAUNCH = ("import sys\n"
          f"for name in {OPTIONAL!r}:\n"
          "    sys.modules[name] = None\n"
          "from mpc_share.cli import main\n"
          "main()\n")


def _core_cli(*args: str, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-c", LAUNCH, *args], capture_output=True,
                          text=True, env=env, timeout=600, **kwargs)


def test_the_child_really_lacks_the_optional_packages():
    result = subprocess.run([sys.executable, "-c", LAUNCH.split("from")[0]
                             + "import click\n"], capture_output=True, text=True)
    assert result.returncode == 1 and "import of click halted" in result.stderr


@pytest.mark.parametrize("args", [["simulate", "--track", "nope"], ["inspect", "EMPTY"],
                                  ["simulate", "--seed", "-1"], ["bench", "--horizon", "1"],
                                  ["simulate", "--no-such-option"]])
def test_bad_input_is_one_line_exit_2_without_click(tmp_path, args):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    result = _core_cli(*[str(empty) if a == "EMPTY" else a for a in args])
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and result.stdout == ""


def test_help_into_a_closed_pipe_is_quiet():
    env = {**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "80"}
    child = subprocess.Popen([sys.executable, "-c", LAUNCH, "--help"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, env=env)
    first = child.stdout.readline()  # what `| head -1` reads, then it closes the pipe
    child.stdout.close()
    err = child.stderr.read().decode()
    child.wait(timeout=60)
    assert first and err == ""


@pytest.mark.parametrize("args", [["--help"], ["simulate", "--duration", "2", "--json"]])
def test_output_into_a_pipe_closed_before_it_is_written_is_quiet(args):
    env = {**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "80"}
    child = subprocess.Popen([sys.executable, "-c", LAUNCH, *args], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, env=env)
    child.stdout.close()  # long before the child has imported Typer: its write must fail
    err = child.stderr.read().decode()
    assert child.wait(timeout=120) == 1 and err == ""


def test_version_and_help_exit_0_without_click():
    assert _core_cli("--version").returncode == 0
    result = _core_cli("simulate", "--help")
    assert result.returncode == 0 and "--track" in result.stdout and result.stderr == ""


@pytest.mark.slow
@pytest.mark.skipif(c_compiler() is None, reason="needs a C compiler")
def test_bench_without_do_mpc_times_python_and_c_and_names_the_skipped_peer():
    result = _core_cli("bench", "--steps", "60", "--peer-every", "20", "--no-sweep", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["peer"] is None and "do-mpc is not installed" in report[
        "skipped_peers"]["do-mpc"]
    assert report["python"]["steps"] == 59 and report["c"]["steps"] == 60
    assert report["peer_ipopt"]["steps"] == 3 and report["c_matches_python"]["passed"]
    assert "peer_over_c_median" not in report["ratios"]
    assert len(report["load_average"]["start"]) == 3 and report["cpu"]
    # The text report says so too.
    from mpc_share.experiments import format_report

    text = format_report(report)
    assert "skipped peer do-mpc" in text and "Load average" in text
