"""Each command the README (and docs/) quotes runs in a reduced form and prints what the
README says it prints; the README's headline shared-control numbers come back exactly
from the command beside them. The checks are those of ``benchmarks/run_all.py --check``."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("run_all", ROOT / "benchmarks" / "run_all.py")
run_all = importlib.util.module_from_spec(_spec)
sys.modules["run_all"] = run_all  # dataclasses look their module up there
_spec.loader.exec_module(run_all)

# The C-building checks run in tests/test_codegen.py (same reduced commands).
LIGHT = [c for c in run_all.CHECKS if not c.heavy]
# The README commands that run whole scenarios, sweeps or the demo: the slow tier.
SLOW_KEYS = {"mpc-share compare", "mpc-share demo", "mpc-share sweep", "mpc-share analyze",
             "mpc-share identify", "mpc-share simulate", "mpc-share compare --scenarios "
             "engagement", "mpc-share identify --per-log", "mpc-share simulate --assist"}
TIERED = [pytest.param(c, marks=pytest.mark.slow, id=c.key) if c.key in SLOW_KEYS
          else pytest.param(c, id=c.key) for c in LIGHT]


def test_every_quoted_command_has_a_check():
    commands = run_all.quoted_commands(run_all.documented_files())
    assert any(c.startswith("mpc-share demo") for c in commands)  # the extraction works
    keys = {c.key for c in run_all.CHECKS}
    missing = [c for c in commands if run_all.command_key(c) not in keys | {None}]
    assert not missing


def test_command_keys():
    key = run_all.command_key
    assert key("mpc-share identify LOG... --out result.json") == "mpc-share identify"
    assert key("mpc-share identify DIR --per-log") == "mpc-share identify --per-log"
    assert key("mpc-share simulate --assist mpc-partner") == "mpc-share simulate --assist"
    assert key("python benchmarks/mpc_timing.py --no-sweep") == "benchmarks/mpc_timing.py"
    assert key("make -C build/solver check") is None and key("pip install .") is None


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("readme")
    run_all.prepare(tmp)
    return tmp


@pytest.mark.parametrize("check", TIERED)
def test_readme_command(check, scratch):
    if check.key == "mpc-share demo":
        pytest.importorskip("matplotlib")
    run_all.run_check(check, scratch)


def test_prepared_log_varies_its_speed(scratch):
    from mpc_share.logs import read_log

    v = read_log(scratch / "run.csv")["v"]
    assert np.ptp(v) > 4.0  # so identify's check exercises the identifiable case


@pytest.mark.parametrize("check", [c for c in run_all.CHECKS if c.program == "script"],
                         ids=lambda c: c.key)
def test_benchmark_scripts_import_and_have_main(check):
    """What the suite can afford of the reduced benchmark runs (run_all.py --check runs
    them whole): each script imports without running and has a main()."""
    run_all.run_check(run_all.Check(check.key, check.args[:1], program="import"), ROOT)


@pytest.mark.needs_cc
def test_readme_python_example_runs(tmp_path, monkeypatch):
    """The README's Python example runs as printed and recovers the simulated driver."""
    import re

    text = (ROOT / "README.md").read_text()
    code = re.search(r"## The main job in Python\n\n```python\n(.*?)```", text, re.S)
    assert code is not None and len(code.group(1).splitlines()) <= 15
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code.group(1), "README.md", "exec"), namespace)
    from mpc_share import load_driver

    truth = load_driver("paper:S1")
    result = namespace["result"]
    for name in ("Kp", "Kc", "T_L"):  # the well-determined gains of a 35 s stretch
        assert abs(result.params[name].value / getattr(truth, name) - 1) < 0.1, name
    assert namespace["assisted"].metrics["max_abs_y"] < 1.0
    assert (tmp_path / "solver" / "Makefile").is_file()
