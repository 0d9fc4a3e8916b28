"""Regenerate every table and figure of the README, or check every command it quotes.

    python benchmarks/run_all.py                  # rebuild everything (about an hour on 2 cores)
    python benchmarks/run_all.py --only figures   # some targets: names from --list
    python benchmarks/run_all.py --list           # the targets and what each writes
    python benchmarks/run_all.py --check          # each README command in a reduced form

A rebuild runs each benchmark script and CLI command the README names, then says which
of its output files changed (tables: how many lines), so a reviewer sees what a new run
moved. ``--check`` runs every command quoted in the README (and in ``docs/*.md``) in a
reduced form — short simulations, a small horizon — in a temporary folder and checks
the structure of what it prints; it fails when the README quotes a command it has no
check for. The test suite runs the same checks (``tests/test_readme.py``).
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
DOCS = ROOT / "docs"
BUILD = ROOT / "build" / "run_all"  # git-ignored scratch folder of the figure runs
PY = sys.executable
CLI = (PY, "-m", "mpc_share.cli")


# --------------------------------------------------------------------------- rebuild

@dataclass(frozen=True)
class Target:
    """One rebuild step: a command and the repository files it (re)writes."""

    name: str
    command: tuple[str, ...]
    outputs: tuple[str, ...]
    after: Callable[[], None] | None = None  # e.g. copy a figure into docs/
    minutes: float = 1.0  # rough duration on this project's 2-core machine


def _copy(source: Path, target: Path) -> Callable[[], None]:
    def copy() -> None:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
    return copy


TARGETS = (
    Target("sim_speed", (PY, "benchmarks/sim_speed.py", "--phases"),
           ("benchmarks/results/sim_speed.json",), minutes=1.5),
    Target("assist_speed", (PY, "benchmarks/assist_speed.py", "--repeats", "2"),
           ("benchmarks/results/assist_speed.json",), minutes=3),
    Target("sweep_speed", (PY, "benchmarks/sweep_speed.py"),
           ("benchmarks/results/sweep_speed.json", "benchmarks/results/sweep_speed.md",
            "benchmarks/results/sweep_population.png", "docs/sweep_population.png"),
           after=_copy(RESULTS / "sweep_population.png", DOCS / "sweep_population.png"),
           minutes=10),
    Target("identify_accuracy", (PY, "benchmarks/identify_accuracy.py", "--seeds", "20"),
           ("benchmarks/results/identify_accuracy.json", "benchmarks/results/identify_table1.md",
            "benchmarks/results/identify_coverage.md"), minutes=25),
    Target("identify_speed", (PY, "benchmarks/identify_speed.py", "--full-typical",
                              "--against", "4bab1c1"),
           ("benchmarks/results/identify_speed.json", "benchmarks/results/identify_speed.md"),
           minutes=65),
    Target("batch_identify", (PY, "benchmarks/batch_identify.py"),
           ("benchmarks/results/batch_identify.json", "benchmarks/results/batch_identify.md"),
           minutes=2),
    Target("assist_comparison", (PY, "benchmarks/assist_comparison.py"),
           ("benchmarks/results/assist_comparison.md", "benchmarks/results/assist_comparison.png",
            "docs/online_identification.png"),
           after=_copy(RESULTS / "assist_comparison" / "online_identification.png",
                       DOCS / "online_identification.png"),
           minutes=8),
    Target("mpc_step_timing", (PY, "benchmarks/mpc_step_timing.py", "--out",
                               "benchmarks/results/mpc_step_timing.md"),
           ("benchmarks/results/mpc_step_timing.md",), minutes=2),
    Target("mpc_timing", (PY, "benchmarks/mpc_timing.py", "--no-realtime"),
           ("benchmarks/results/mpc_timing.json", "benchmarks/results/mpc_timing.md",
            "benchmarks/results/mpc_timing.png", "docs/mpc_timing.png"),
           after=_copy(RESULTS / "mpc_timing.png", DOCS / "mpc_timing.png"), minutes=5),
    Target("mpc_timing_torque_moves_0",
           (PY, "benchmarks/mpc_timing.py", "--torque-moves", "0", "--check-interval", "1",
            "--no-sweep"),
           ("benchmarks/results/mpc_timing_torque_moves_0_check_interval_1.json",
            "benchmarks/results/mpc_timing_torque_moves_0_check_interval_1.md",
            "benchmarks/results/mpc_timing_torque_moves_0_check_interval_1.png"), minutes=5),
    Target("qp_solvers", (PY, "benchmarks/qp_solvers.py", "--out",
                          "benchmarks/results/qp_solvers.md"),
           ("benchmarks/results/qp_solvers.md",), minutes=8),
    Target("figure4", (*CLI, "demo", "--out-dir", str(BUILD / "demo")),
           ("docs/figure4_human_vs_model.png",),
           after=_copy(BUILD / "demo" / "figure4_human_vs_model.png",
                       DOCS / "figure4_human_vs_model.png"), minutes=4),
    Target("shared_control_figure",
           (*CLI, "compare", "--scenarios", "distraction-arc", "--plots",
            str(BUILD / "compare")),
           ("docs/shared_control_distraction.png",),
           after=_copy(BUILD / "compare" / "distraction-arc.png",
                       DOCS / "shared_control_distraction.png"), minutes=0.5),
)
GROUPS = {"figures": ("figure4", "shared_control_figure", "mpc_timing"),
          "tables": tuple(t.name for t in TARGETS if t.name not in ("figure4",
                                                                    "shared_control_figure"))}


def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _change(path: Path, before_text: str | None) -> str:
    """What changed in one output, in a few words."""
    if before_text is None:
        return "new"
    if path.suffix in (".md", ".json"):
        diff = difflib.unified_diff(before_text.splitlines(), path.read_text().splitlines(),
                                    lineterm="", n=0)
        changed = sum(1 for line in diff if line[:1] in "+-" and line[:3] not in ("+++", "---"))
        return f"changed ({changed} lines)"
    return "changed"


def rebuild(names: Iterable[str]) -> int:
    """Run the targets; print what changed. Returns the number of failed targets."""
    selected = [t for t in TARGETS if t.name in set(names)]
    failed = 0
    for target in selected:
        paths = [ROOT / p for p in target.outputs]
        before = {p: _digest(p) for p in paths}
        texts = {p: p.read_text() if p.is_file() and p.suffix in (".md", ".json") else
                 ("" if p.is_file() else None) for p in paths}
        print(f"== {target.name} (about {target.minutes:g} min): {' '.join(target.command)}",
              flush=True)
        started = time.perf_counter()
        done = subprocess.run(target.command, cwd=ROOT)
        if done.returncode == 0 and target.after is not None:
            target.after()
        wall = time.perf_counter() - started
        if done.returncode != 0:
            failed += 1
            print(f"   FAILED (exit {done.returncode}) after {wall:.0f} s")
            continue
        for path in paths:
            state = ("unchanged" if _digest(path) == before[path] else
                     _change(path, texts[path]))
            print(f"   {path.relative_to(ROOT)}: {state}")
        print(f"   {wall:.0f} s")
    return failed


# --------------------------------------------------------------------------- check

@dataclass(frozen=True)
class Check:
    """A reduced form of the README commands that share ``key`` and what it must print.

    ``args`` follow the program (``mpc-share`` or ``python``); ``{tmp}`` is the check's
    scratch folder. ``expect`` are regular expressions searched in stdout + stderr.
    ``heavy`` checks build the C solver or run a benchmark script for minutes; the test
    suite leaves them to ``run_all.py --check`` (the C ones also to
    ``tests/test_codegen.py``, which runs the same reduced commands). A ``script`` check
    runs a benchmark script from a copy of ``benchmarks/`` in the scratch folder, with
    ``MPC_SHARE_BENCH_SMOKE=1`` (the scripts shrink their workload), so that the tables
    of ``benchmarks/results`` are not touched; ``files`` are then relative to the copy's
    ``results`` folder.
    """

    key: str
    args: tuple[str, ...]
    expect: tuple[str, ...] = ()
    program: str = "mpc-share"  # mpc-share | script (a benchmark script, reduced) | import
    heavy: bool = False
    code: int = 0
    files: tuple[str, ...] = field(default=())
    env: tuple[tuple[str, str], ...] = ()  # extra environment variables of the command


CHECKS = (
    Check("mpc-share simulate", ("simulate", "--driver", "paper:S1", "--duration", "20",
                                 "--out", "{tmp}/sim.csv", "--plot", "{tmp}/sim.png"),
          (r"max_abs_y\s+[0-9.]+ m", r"conflict_energy", r"log written to .*sim\.csv"),
          files=("sim.csv", "sim.png")),
    # An OpenDRIVE road at the defaults: the road's own speed (docs/tracks.md's table).
    Check("mpc-share simulate --track ROAD.xodr", ("simulate", "--track", "{tmp}/curves.xodr"),
          (r"speed: 56–60 km/h \(the road's", r"max_abs_y\s+0\.639\d? m",
           r"lane_exit_s\s+0\.37 s", r"distance_m\s+1149 m")),
    Check("mpc-share simulate --assist",
          ("simulate", "--driver", "paper:S4", "--track", "distraction", "--distraction",
           "10:3", "--assist", "mpc-partner", "--duration", "30", "--json"),
          (r'"max_abs_y": 0\.52', r'"assist": "mpc-partner"', r'"qp_failures": 0')),
    # Adaptive authority: hands off at a bend entry (the README's figure), short.
    Check("mpc-share simulate --assist mpc-adaptive",
          ("simulate", "--driver", "paper:S1", "--track", "bend150", "--hands-off", "12:4",
           "--assist", "mpc-adaptive", "--duration", "20", "--json"),
          (r'"max_abs_y": 0\.5[0-9]', r'"assist": "mpc-adaptive"', r'"engagement_alarms": 1')),
    Check("mpc-share compare --scenarios engagement",
          ("compare", "--scenarios", "hands-off-bend", "--modes", "none,mpc-adaptive"),
          (r"hands-off-bend: driver paper:S1", r"max_abs_y\s+m\s+[0-9.]+\s+0\.5[0-9]{2}")),
    Check("mpc-share sweep", ("sweep", "{tmp}/plan.toml", "--out", "{tmp}/sweep", "--jobs",
                              "2"),
          (r"lane-exit rate", r"distraction\s+none\s+2\s+0", r"4 run\(s\) computed .* runs/s"),
          files=("sweep/sweep.parquet", "sweep/summary.csv", "sweep/sweep.png")),
    Check("mpc-share analyze", ("analyze", "--plots", "{tmp}/analyze"),
          (r": stable", r"gain margin [0-9.]+ dB", r"phase margin [0-9.]+°"),
          files=("analyze/analyze_bode.png", "analyze/analyze_poles.png",
                 "analyze/analyze_bend.png")),
    Check("mpc-share inspect", ("inspect", "{tmp}/run.csv"),
          (r"usable for identification: yes",)),
    Check("mpc-share identify", ("identify", "{tmp}/run.csv", "--out", "{tmp}/result.json",
                                 "--fix", "Kr=1.07"),
          (r"NRMSE fit %", r"Kp\s+-\s+[0-9.]+", r"Solve_Succeeded", r"wrote .*result\.json"),
          files=("result.json", "result_fit.png", "result_residuals.png")),
    Check("mpc-share identify --per-log", ("identify", "{tmp}/fleet", "--per-log", "--out",
                                           "{tmp}/fleet_results"),
          (r"wrote 1 result\(s\) and .*summary\.csv", r"log\(s\) with warnings, 0 failed"),
          files=("fleet_results/summary.csv",)),
    # The README's shared-control table, as printed (its own precision).
    Check("mpc-share compare", ("compare", "--tracks", "meander", "--scenarios",
                                "distraction-arc,nominal", "--plots", "{tmp}/compare"),
          (r"distraction-arc: driver paper:S4", r"max_abs_y\s+m\s+1\.443\s+1\.439\s+0\.522",
           r"lane_exit_s\s+s\s+2\.50\s+1\.44\s+0\.00",
           r"conflict_energy\s+N²·m²·s\s+0\.0\s+176\.6\s+34\.5",
           r"meander/nominal: driver paper:S1", r"max_abs_y\s+m\s+0\.835\s+0\.569\s+0\.591",
           r"conflict_ratio\s+-\s+0\.000\s+0\.793\s+0\.309",
           r"conflict_energy\s+N²·m²·s\s+0\.0\s+1144\.6\s+55\.8"),
          files=("compare/distraction-arc.png", "compare/meander_nominal.png")),
    Check("mpc-share demo", ("demo", "--no-export", "--out-dir", "{tmp}/demo"),
          (r"Identified driver \(truth: paper:S1\)", r"fit \(NRMSE %\)",
           r"mpc-partner\s+[0-9.]+", r"done in [0-9.]+ s"),
          files=("demo/figure4_human_vs_model.png", "demo/summary.json")),
    Check("mpc-share export", ("export", "--out", "{tmp}/solver", "--horizon", "10"),
          (r"C solver written to", r"make -C .* check"), heavy=True,
          files=("solver/Makefile",)),
    Check("mpc-share bench", ("bench", "--steps", "60", "--peer-every", "20", "--no-sweep",
                              "--json"),
          (r'"median_us"', r'"peer"', r'"c_matches_python"'), heavy=True),
    Check("mpc-share", ("-h",), (r"Usage: mpc-share", r"identify")),
    Check("mpc-share --help", ("identify", "--help"), (r"Usage: mpc-share identify",)),
    Check("mpc-share --version", ("--version",), (r"mpc-share \d+\.\d+",)),
    # Installing would edit the user's shell start-up file: print the script instead. The
    # shell is named, not detected from the process tree (a detached run has no shell).
    Check("mpc-share --install-completion", ("--show-completion", "bash"),
          (r"_MPC_SHARE_COMPLETE|complete",),
          env=(("_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION", "1"),)),
    # The benchmark scripts, each run whole on a reduced workload (MPC_SHARE_BENCH_SMOKE).
    *(Check(f"benchmarks/{name}.py", (f"benchmarks/{name}.py", *args), expect,
            program="script", heavy=True, files=files)
      for name, args, expect, files in (
          ("sim_speed", ("--repeats", "1"), (), ("sim_speed.json",)),
          ("assist_speed", ("--repeats", "1"), (r"C step / Python step",),
           ("assist_speed.json",)),
          ("sweep_speed", ("--repeats", "1", "--drivers", "3"), (), ()),
          ("identify_accuracy", ("--seeds", "1"), (), ("identify_table1.md",
                                                      "identify_coverage.md")),
          ("identify_speed", ("--against", "HEAD"), (r"against revision",),
           ("identify_speed.md",)),
          ("batch_identify", (), (), ("batch_identify.md",)),
          ("assist_comparison", ("--out", "{results}/assist_comparison.md"), (),
           ("assist_comparison.md",)),
          ("mpc_step_timing", ("--quick", "--out", "{results}/mpc_step_timing.md"), (),
           ("mpc_step_timing.md",)),
          ("mpc_timing", ("--steps", "60", "--peer-every", "20", "--no-sweep"), (),
           ("mpc_timing.md", "mpc_timing.png")),
          ("identify_realism", ("--quick", "--cases", "clean,offset_gamma_d", "--tag",
                                "smoke"), (), ("identify_realism_smoke_partial.md",)),
          ("identify_pem", ("--seeds", "1"), (), ("identify_pem_partial.md",)),
          ("qp_solvers", ("--quick", "--out", "{results}/qp_solvers.md"), (), ("qp_solvers.md",)),
          ("identify_checks", ("--seeds", "1", "--defects", "clean", "--tag", "smoke"), (),
           ("identify_checks_smoke.md",)),
          ("identify_excitation", ("--seeds", "1", "--drivers", "paper:S1", "--sources",
                                   "package", "--cache", "{results}/excitation_cache",
                                   "--tag", "smoke"), (r"Clean logs refused: 0 of",),
           ("identify_excitation_smoke.md",)),
          ("identify_misspec", ("--seeds", "1", "--drivers", "paper:S1", "--families",
                                "units", "--magnitudes", "last", "--duration", "30",
                                "--cache", "{results}/misspec_cache", "--tag", "smoke"), (),
           ("identify_misspec_smoke.md",)),
          ("prepare_roundtrip", ("--seeds", "1"), (r"Largest gap to the complete log",),
           ("prepare_roundtrip.md",)),
          ("pose_offset_sensitivity", ("--roads", "curves.xodr", "--tag", "smoke"),
           (r"curves\.xodr shift \+0\.00 cm",), ("pose_offset_sensitivity_smoke.md",)),
          ("mcu_step", ("--horizon", "10", "--duration", "2", "--out",
                        "{results}/mcu_step"), (), ("mcu_step.md",)),
          ("opendrive_lanes", (), (r"curves\.xodr: 56–60 km/h",), ("opendrive_lanes.md",)),
      )),
    Check("mpc-share prepare", ("prepare", "--help"), (r"Usage: mpc-share prepare",
                                                       r"--from")),
    Check("benchmarks/run_all.py", ("benchmarks/run_all.py", "--list"),
          (r"mpc_timing\s+~", r"figure4"), program="script"),
)
# Commands quoted for installation or as a folder name, not run by the checks.
NOT_CHECKED = ("pip install", "pytest", "make")


def command_key(command: str) -> str | None:
    """The :data:`CHECKS` key of a quoted command (None: not checked, see NOT_CHECKED)."""
    words = command.split()
    if not words or words[0] in NOT_CHECKED or command.startswith(NOT_CHECKED):
        return None
    if words[0] == "mpc-share":
        rest = [w for w in words[1:] if not w.isupper() and not w.endswith("...")]
        if not rest:
            return "mpc-share"
        if rest[0] == "identify" and "--per-log" in words:
            return "mpc-share identify --per-log"
        if rest[0] == "simulate" and "mpc-adaptive" in words:
            return "mpc-share simulate --assist mpc-adaptive"
        if rest[0] == "simulate" and "--assist" in words:
            return "mpc-share simulate --assist"
        if rest[0] == "simulate" and any(w.endswith(".xodr") for w in words):
            return "mpc-share simulate --track ROAD.xodr"
        if rest[0] == "compare" and "engagement" in command:
            return "mpc-share compare --scenarios engagement"
        return f"mpc-share {rest[0]}"
    if words[0] == "python" and len(words) > 1 and words[1].startswith("benchmarks/"):
        return words[1]
    return command


def quoted_commands(paths: Iterable[Path]) -> list[str]:
    """Commands quoted in Markdown files: inline code and ``bash`` blocks, split at ``&&``."""
    commands: list[str] = []
    for path in paths:
        text = path.read_text()
        spans = re.findall(r"```(?:bash|sh|console)\n(.*?)```", text, re.S)
        lines = [line for block in spans for line in block.splitlines()]
        lines += re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
        for line in lines:
            for part in line.split("&&"):
                part = part.strip().removeprefix("$ ")
                if part.startswith(("mpc-share", "python benchmarks/", "pip install",
                                    "make ", "pytest")) and part not in commands:
                    commands.append(part)
    return commands


def documented_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.glob("**/*.md"))]


def prepare(tmp: Path) -> None:
    """The inputs the checks share: a 40 s log with speed variation and a fleet folder."""
    import numpy as np

    from mpc_share.logs import write_log
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track
    from mpc_share.sim import simulate

    t = np.linspace(0.0, 40.0, 401)
    speed = 17.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)  # m/s: Kr·v and Kt separate
    log = simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"),
                   (t, speed), duration=40.0, motor_noise=0.5, measurement_noise=0.01,
                   seed=2).log
    write_log(tmp / "run.csv", log)
    (tmp / "fleet").mkdir(exist_ok=True)
    write_log(tmp / "fleet" / "driver_a.csv", log)
    shutil.copy(ROOT / "tests" / "data" / "opendrive" / "curves.xodr", tmp)
    # The README's sweep in small: two drivers, one event, both modes, 10 s each.
    (tmp / "plan.toml").write_text(
        'drivers = ["paper:S1"]\nmodes = ["none", "mpc-partner"]\nduration = 10.0\n'
        '[sample]\nn = 1\nseed = 1\n'
        '[[events]]\nname = "distraction"\nkind = "distraction"\nt0 = 4.0\nduration = 3.0\n')


def run_check(check: Check, tmp: Path) -> str:
    """Run one check in ``tmp``; returns its output, raises AssertionError on a mismatch."""
    args = [a.replace("{tmp}", str(tmp)) for a in check.args]
    if check.program == "script":
        return _run_script(check, args, tmp)
    if check.program == "import":
        path = ROOT / args[0]
        spec = importlib.util.spec_from_file_location(f"_readme_{path.stem}", path)
        assert spec is not None and spec.loader is not None, f"{path} not found"
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up there
        try:
            spec.loader.exec_module(module)  # imports only: main() runs under __main__
        finally:
            sys.modules.pop(spec.name, None)
        assert callable(getattr(module, "main", None)), f"{path} has no main()"
        return ""
    env = {**os.environ, **dict(check.env)}
    done = subprocess.run([*CLI, *args], cwd=tmp, capture_output=True, text=True, env=env)
    return _verified(check, done, f"mpc-share {' '.join(args)}", tmp)


def _verified(check: Check, done: subprocess.CompletedProcess, shown: str,
              folder: Path) -> str:
    """The output of a finished check, after its exit code, patterns and files."""
    output = done.stdout + done.stderr
    assert done.returncode == check.code, f"{shown}: exit {done.returncode}\n{output[-2000:]}"
    for pattern in check.expect:
        assert re.search(pattern, output), f"{shown}: no match for {pattern!r}\n{output[-2000:]}"
    for name in check.files:
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, \
            f"{shown}: {name} not written"
    return output


def _run_script(check: Check, args: list[str], tmp: Path) -> str:
    """A benchmark script run from a copy of ``benchmarks/`` with a reduced workload."""
    copy = tmp / "benchmark_copy" / "benchmarks"
    if not copy.is_dir():
        shutil.copytree(ROOT / "benchmarks", copy,
                        ignore=shutil.ignore_patterns("results", "__pycache__"))
    results = copy / "results"
    results.mkdir(exist_ok=True)
    args = [a.replace("{results}", str(results)) for a in args]
    env = {**os.environ, "MPC_SHARE_BENCH_SMOKE": "1"}
    done = subprocess.run([PY, str(copy.parent / args[0]), *args[1:]], cwd=copy.parent,
                          capture_output=True, text=True, env=env)
    return _verified(check, done, f"python {' '.join(args)}", results)


def check_all(include_heavy: bool = True) -> int:
    """Every check, after confirming each quoted command has one. Returns failures."""
    keys = {c.key for c in CHECKS}
    missing = [(cmd, command_key(cmd)) for cmd in quoted_commands(documented_files())
               if command_key(cmd) is not None and command_key(cmd) not in keys]
    for command, key in missing:
        print(f"MISSING  no check for the quoted command {command!r} (key {key!r})")
    failures = len(missing)
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        prepare(tmp)
        for check in CHECKS:
            if check.heavy and not include_heavy:
                print(f"skip     {check.key} (heavy: a C build or a benchmark run)")
                continue
            started = time.perf_counter()
            try:
                run_check(check, tmp)
            except AssertionError as exc:
                failures += 1
                print(f"FAIL     {check.key}: {exc}")
                continue
            print(f"ok       {check.key} ({time.perf_counter() - started:.1f} s)", flush=True)
    print(f"{len(CHECKS) - failures} of {len(CHECKS)} checks passed"
          + (f", {len(missing)} quoted command(s) without a check" if missing else ""))
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="run each README command in a reduced form instead")
    parser.add_argument("--no-heavy", action="store_true",
                        help="with --check: skip the checks that build the C solver or "
                        "run a benchmark script")
    parser.add_argument("--only", help="comma-separated targets or groups (figures, tables)")
    parser.add_argument("--list", action="store_true", help="list the targets")
    args = parser.parse_args(argv)
    if args.list:
        for target in TARGETS:
            print(f"{target.name:<28} ~{target.minutes:>4g} min  {', '.join(target.outputs)}")
        return 0
    if args.check:
        return 1 if check_all(include_heavy=not args.no_heavy) else 0
    names = [t.name for t in TARGETS]
    if args.only:
        wanted = [w.strip() for w in args.only.split(",") if w.strip()]
        unknown = [w for w in wanted if w not in names and w not in GROUPS]
        if unknown:
            parser.error(f"unknown target(s) {', '.join(unknown)}; see --list")
        names = [n for w in wanted for n in (GROUPS.get(w) or (w,))]
    return 1 if rebuild(names) else 0


if __name__ == "__main__":
    sys.exit(main())
