"""Adversarial audit of the command line and the library: about 600 hostile cases.

Every case is data: a command line (or a few lines of Python), the input files it makes in
its own empty folder, and what must happen. A bad input must end with exit code 2 (3 and a
report on stdout for ``inspect`` on an unusable log), exactly one line on stderr starting
with ``error:``, no traceback, and nothing new in the folder (no output file, no partial
file, no empty folder). A good input must exit 0 and write a result that reads back.
Python cases must raise ``TypeError`` or ``ValueError`` (or a subclass) with a message, or
return a correct result; FMU cases are fmpy callers that must get an FMI error status.
Signal cases send SIGINT or SIGTERM to a real ``mpc-share`` process mid-run and check that
it exits 130 (or by the signal) with one last error line, leaves no ``.tmp`` file, nothing
in its private TMPDIR and no process of its group. ``ulimit -f`` cases check that a refused
write exits 1 or 2, ends in one error line naming the file, and leaves nothing behind (a
sweep's finished run files excepted: it resumes from them). Progress lines may precede the
error line only for signals, ``ulimit -f`` and a Dask address tried for 5 s.

Command-line cases run in processes forked from one interpreter that has already imported
the package (the command itself runs in the child exactly as in ``mpc-share``; the fork
only saves the import time); signal and ``ulimit`` cases run ``python -m mpc_share`` as a
new process group.

    nice python benchmarks/audit.py                 # all families, writes results/audit.md
    python benchmarks/audit.py --families api,files --jobs 2
    python benchmarks/audit.py --list               # the cases, without running them
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "audit.md"
XODR = ROOT / "tests" / "data" / "opendrive" / "curves.xodr"

# Short runs everywhere: the audit is about failure paths, not results.
SIM = ["--duration", "1"]


@dataclass
class Case:
    """One hostile case.

    ``expect``: ``error`` (exit 2, one line, nothing written), ``ok`` (exit 0, ``outputs``
    written and read back), ``clean`` (either of the two, judged by which happened),
    ``raises`` (Python: TypeError/ValueError with a message), ``signal`` and ``limit``
    (run as a real process, see the module docstring).
    """

    family: str
    name: str
    argv: list[str] | None = None
    py: str | None = None
    files: dict[str, Any] = field(default_factory=dict)
    expect: str = "error"
    outputs: list[str] = field(default_factory=list)
    codes: tuple[int, ...] = (2,)
    timeout: float = 120.0
    send: int | None = None          # signal cases: the signal
    after: float = 0.0               # ... sent this many seconds after the start
    fsize: int | None = None         # limit cases: ulimit -f in bytes
    check: str | None = None         # ok cases: extra check, see ``_check_output``
    # Commands that print their plan before a slow check (a Dask scheduler's address is
    # tried for 5 s) may show that one progress line before the error line.
    progress_first: bool = False


# ------------------------------------------------------------------ input files

HEADER = "t,v,theta_near,theta_far,delta_sw,gamma_s,gamma_d"


def _csv(rows: list[list[float]], header: str = HEADER) -> str:
    return header + "\n" + "".join(",".join(repr(float(x)) for x in r) + "\n" for r in rows)


def _rows(n: int = 200, dt: float = 0.01) -> list[list[float]]:
    return [[k * dt, 20.0, 0.01 * math.sin(k / 30), 0.02 * math.sin(k / 40),
             0.05 * math.sin(k / 35), 0.1 * math.sin(k / 33), 0.3 * math.sin(k / 31)]
            for k in range(n)]


def _binary() -> bytes:
    return bytes(range(256)) * 40


GOOD_TRACK = '[[segment]]\nkind = "straight"\nlength = 200.0\n'
GOOD_PLAN = ('drivers = ["paper:S1"]\ntracks = ["meander"]\nspeeds_kmh = [60]\n'
             'modes = ["none"]\nduration = 1.0\n')
GOOD_DRIVER = (ROOT / "mpc_share" / "data" / "drivers" / "S1.toml").read_text()
GOOD_VEHICLE = (ROOT / "mpc_share" / "data" / "vehicles" / "default.toml").read_text()


def _materialise(folder: Path, files: dict[str, Any], shared: Path) -> None:
    for name, content in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if content is None:  # a folder
            path.mkdir(exist_ok=True)
        elif isinstance(content, tuple) and content[0] == "copy":  # a shared fixture
            shutil.copy(shared / content[1], path)
        elif isinstance(content, tuple) and content[0] == "truncate":
            data = (shared / content[1]).read_bytes()
            path.write_bytes(data[: int(len(data) * content[2])])
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")


def _shared_fixtures(folder: Path) -> None:
    """A real simulated log (CSV and Parquet) and an identify result, made once."""
    import mpc_share as ms

    track = ms.load_track("meander")
    result = ms.simulate(track, ms.load_vehicle("default"), ms.load_driver("paper:S1"),
                         16.0, duration=24.0, motor_noise=0.2, seed=3)
    ms.write_log(folder / "log.csv", result.log)
    ms.write_log(folder / "log.parquet", result.log)
    short = ms.simulate(track, ms.load_vehicle("default"), ms.load_driver("paper:S1"),
                        16.0, duration=8.0)
    ms.write_log(folder / "short.csv", short.log)


def _fmu_fixtures(folder: Path) -> None:
    """A driver FMU and a small controller FMU (N = 5), made through ``export``."""
    from mpc_share.codegen import controller_fmu, driver_fmu, export_solver
    from mpc_share.mpc import MPCSettings

    driver_fmu("paper:S1", folder / "driver.fmu", step_size=0.01)
    info = export_solver(folder / "solver", settings=MPCSettings(horizon=5, torque_moves=0),
                         driver="paper:S1", track_for_reference="meander",
                         reference_duration=2.0)
    controller_fmu(info.out_dir, folder / "controller.fmu")


# ------------------------------------------------------------------ the cases

FLOAT_BAD = ["nan", "inf", "-1", "0", "1e308", "abc"]
FLOAT_ODD = ["", "1,5", "١٢", "-inf"]  # tried on a few options only
INT_BAD = ["nan", "-1", "0", "2.5", "99999999999999999999", ""]


def _cli_option_cases() -> list[Case]:
    cases: list[Case] = []

    def add(command: list[str], option: str, values: list[str], base: list[str],
            files: dict | None = None, outputs: list[str] | None = None) -> None:
        for value in values:
            cases.append(Case("cli-options", f"{command[0]} {option} {value!r}",
                              argv=[*command, *base, option, value], files=files or {},
                              expect="clean", outputs=outputs or []))

    out = ["-o", "o.csv"]
    for option in ("--speed", "--duration", "--dt", "--motor-noise", "--assist-max"):
        add(["simulate"], option, FLOAT_BAD, [*SIM, *out], outputs=["o.csv"])
    for option in ("--log-rate", "--far-filter", "--measurement-noise"):
        add(["simulate"], option, ["nan", "-1", "1e308"], [*SIM, *out], outputs=["o.csv"])
    for option in ("--speed-kmh", "--dt"):
        add(["simulate"], option, FLOAT_ODD, [*SIM, *out], outputs=["o.csv"])
    add(["simulate"], "--seed", INT_BAD, [*SIM, *out], outputs=["o.csv"])
    add(["simulate"], "--lane", ["0", "abc", "99"], ["--track", "r.xodr", *SIM, *out],
        files={"r.xodr": ("copy", "curves.xodr")}, outputs=["o.csv"])
    for option, values in (("--far-point", ["", "bogus", "TANGENT", "ü"]),
                           ("--assist", ["", "mpc", "none,mpc-partner"]),
                           ("--forecast", ["", "x"]),
                           ("--mpc-backend", ["", "fortran"]),
                           ("--driver", ["", "paper:S9", "nope.toml", "ü.json"]),
                           ("--vehicle", ["nope", "x.toml"]),
                           ("--track", ["", "nope", ".", "/dev/null"]),
                           ("--distraction", ["1", "a:b", "1:-1", "nan:1", "1e9:1"]),
                           ("--hands-off", ["-1:1", "1:nan"]),
                           ("--gust", ["1:1", "1:1:nan", "1:1:1e12", "1:0:100"])):
        add(["simulate"], option, values, [*SIM, *out], outputs=["o.csv"])
    for option in ("--f-min", "--f-max"):
        add(["analyze"], option, FLOAT_BAD, [])
    add(["analyze"], "--points", INT_BAD, [])
    for option in ("--lane-width", "--min-confidence", "--max-gap", "--rate"):
        add(["prepare", "raw.csv"], option, ["nan", "inf", "-1"],
            ["--from", "lanes", "-o", "p.csv"], files={"raw.csv": ("copy", "log.csv")},
            outputs=["p.csv"])
    add(["prepare", "raw.csv"], "--from", ["", "gps", "LANES"], ["-o", "p.csv"],
        files={"raw.csv": ("copy", "log.csv")}, outputs=["p.csv"])
    add(["prepare", "raw.csv"], "--latency", ["nan", "fast"],
        ["--from", "lanes", "-o", "p.csv"], files={"raw.csv": ("copy", "log.csv")},
        outputs=["p.csv"])
    ident = ["log.csv", "-o", "r.json", "--no-adequacy", "--time-limit", "20"]
    idfiles = {"log.csv": ("copy", "short.csv")}
    for option, values in (("--rate", ["nan", "inf", "0", "1e9"]),
                           ("--max-gap", ["nan", "-1"]),
                           ("--time-limit", ["nan", "0", "inf"]),
                           ("--fix", ["Kp", "Kp=abc", "Kp=nan", "Zz=1", "Kp=-5", "Kp=1e300"]),
                           ("--bounds", ["Kp=1", "Kp=3:1", "Kp=nan:1", "Zz=1:2"]),
                           ("--ident-range", ["5", "5:1", "nan:1", "0:1e9", "a:b"]),
                           ("--valid-range", ["7:2", "-5:-1"]),
                           ("--outputs", ["", "angle"]),
                           ("--method", ["", "ls"]),
                           ("--fill", ["", "zero"]),
                           ("--nuisance", ["bogus"]),
                           ("--profile", ["bogus"]),
                           ("--exclude", ["1", "3:1", "nan:2"]),
                           ("--init", ["nope.toml", "paper:S9"]),
                           ("--vehicle", ["nope"]),
                           ("--jobs", ["0", "-1", "abc"])):
        add(["identify"], option, values, ident, files=idfiles, outputs=["r.json"])
    for option, values in (("--horizon", ["1", "201", "-5", "abc"]),
                           ("--mode", ["", "shared", "none"]),
                           ("--driver", ["paper:S9", "nope.json"]),
                           ("--track", ["nope"])):
        add(["export"], option, values, ["-o", "ex"], outputs=["ex"])
    for option, values in (("--horizon", ["0", "abc"]),
                           ("--steps", ["0", "-1", "nan"]),
                           ("--peer-every", ["0", "-1"]),
                           ("--speed", ["nan", "-1", "0"]),
                           ("--mode", ["x"])):
        add(["bench"], option, values, ["--steps", "20", "--no-sweep"])
    for option, values in (("--tracks", ["", "nope", "meander,nope"]),
                           ("--scenarios", ["bogus"]),
                           ("--modes", ["", "bogus", "none,none"]),
                           ("--assist-max", ["nan", "-1", "1e9"]),
                           ("--lane", ["0"]),
                           ("--driver", ["paper:S9"])):
        add(["compare"], option, values, [])
    add(["demo"], "--seed", ["-1", "abc", "99999999999999999999"], ["-o", "d"],
        outputs=["d"])
    add(["sweep", "plan.toml"], "--jobs", ["0", "-1", "65", "abc"], ["-o", "sw"],
        files={"plan.toml": GOOD_PLAN}, outputs=["sw"])
    add(["sweep", "plan.toml"], "--dask", ["", "tcp://127.0.0.1:1"], ["-o", "sw"],
        files={"plan.toml": GOOD_PLAN}, outputs=["sw"])
    cases[-1].progress_first = True
    add(["sweep", "plan.toml"], "--mpc-backend", ["x"], ["-o", "sw"],
        files={"plan.toml": GOOD_PLAN}, outputs=["sw"])
    for command in (["simulate", "--bogus"], ["frobnicate"], ["identify"],
                    ["inspect"], ["prepare", "x.csv"], ["sweep"], ["simulate", "--speed"]):
        cases.append(Case("cli-options", " ".join(command), argv=command))
    return cases


def _output_path_cases() -> list[Case]:
    cases: list[Case] = []
    targets = [("is a folder", "outdir", {"outdir": None}),
               # /sys refuses new files even to root (chmod does not stop root)
               ("read-only place", "/sys/o", {}),
               ("missing parent", "no/such/dir/o", {}),
               ("no extension", "o", {}),
               ("wrong extension", "o.txt", {})]
    for what, stem, files in targets:
        def path(ext: str, stem: str = stem) -> str:
            return stem + ext if stem and stem not in ("o", "outdir") and "." not in stem \
                else stem
        commands = [
            (["simulate", *SIM, "-o", path(".csv")], "o.csv"),
            (["simulate", *SIM, "--plot", path(".png")], "o.png"),
            (["identify", "log.csv", "--no-adequacy", "-o", path(".json")], "o.json"),
            (["identify", "log.csv", "--no-adequacy", "--plots", stem or ""], None),
            (["prepare", "raw.csv", "--from", "lanes", "-o", path(".csv")], None),
            (["analyze", "--plots", stem], None),
            (["export", "--horizon", "5", "-o", stem], None),
            (["export", "--horizon", "5", "-o", "ex", "--fmu", path(".fmu")], None),
            (["export", "--driver-fmu", path(".fmu")], None),
            (["sweep", "plan.toml", "-o", stem], None),
        ]
        for argv, _ in commands:
            if what == "unicode name":  # a fine name: it must work, or say why not
                expect = "clean"
            else:
                expect = "error"
            # a folder target is fine where the option names a folder
            if what == "is a folder" and any(o in argv for o in ("--plots",)) \
                    or what == "is a folder" and argv[0] in ("sweep",) \
                    or what == "is a folder" and argv[0] == "export" and argv[-2] == "-o":
                expect = "clean"
            if what in ("no extension", "wrong extension") and (
                    argv[0] in ("sweep",) or "--plots" in argv
                    or argv[-2] == "-o" and argv[0] == "export"):  # folders: any name
                expect = "clean"
            if what == "missing parent" and ("--plots" in argv or argv[0] == "sweep"
                                             or argv[0] == "export" and argv[-2] == "-o"):
                expect = "clean"  # folders a command fills are created
            cases.append(Case("outputs", f"{' '.join(argv[:1])} {argv[-2]} → {what}",
                              argv=argv, expect=expect, timeout=240,
                              files={**files, "log.csv": ("copy", "short.csv"),
                                     "raw.csv": ("copy", "log.csv"), "plan.toml": GOOD_PLAN},
                              outputs=[argv[-1]] if argv[-1] else []))
    return cases


def _log_file_cases() -> list[Case]:
    rows = _rows()
    dup = [r[:] for r in rows]
    dup[50][0] = dup[49][0]
    back = [r[:] for r in rows]
    back[60][0] = 0.1
    uneven = [[k * 0.01 * (1 + 0.3 * (k % 2))] + r[1:] for k, r in enumerate(rows)]
    huge = [r[:3] + [1e300] + r[4:] for r in rows]
    nanrows = [r[:] for r in rows]
    for k in range(0, 200, 3):
        nanrows[k][4] = float("nan")
    logs: dict[str, Any] = {
        "empty.csv": "",
        "header-only.csv": HEADER + "\n",
        "one-row.csv": _csv(rows[:1]),
        "two-rows.csv": _csv(rows[:2]),
        "binary.csv": _binary(),
        "nul.csv": b"\0" * 5000,
        "nul-inside.csv": _csv(rows).encode().replace(b"0.0", b"0\0.0", 3),
        "truncated.csv": _csv(rows)[: len(_csv(rows)) // 2 - 3],
        "wrong-columns.csv": _csv(rows, "a,b,c,d,e,f,g"),
        "missing-t.csv": _csv([r[1:] for r in rows], HEADER[2:]),
        "dup-columns.csv": _csv([r + [r[1]] for r in rows], HEADER + ",v"),
        "duplicated-time.csv": _csv(dup),
        "time-backwards.csv": _csv(back),
        "non-uniform.csv": _csv(uneven),
        "huge-values.csv": _csv(huge),
        "text-values.csv": HEADER + "\n" + "a,b,c,d,e,f,g\n" * 50,
        "nan-column.csv": _csv(nanrows),
        "all-nan.csv": _csv([[k * 0.01] + [float("nan")] * 6 for k in range(200)]),
        "semicolon.csv": _csv(rows).replace(",", ";"),
        "ragged.csv": _csv(rows) + "1,2\n",
        "latin1.csv": _csv(rows).replace("gamma_d", "gamma_dé").encode("latin-1"),
        "no-ext": _csv(rows),
        "log.xlsx": _csv(rows),
        "bad.parquet": b"PAR1" + _binary() + b"PAR1",
        "truncated.parquet": ("truncate", "log.parquet", 0.6),
        "empty.parquet": b"",
        "bad.mat": _binary(),
        "bad.mf4": _binary(),
        "folder.csv": None,
        "stationary.csv": _csv([[k * 0.01, 0.0, 0, 0, 0, 0, 0] for k in range(300)]),
    }
    cases: list[Case] = []
    for name, content in logs.items():
        files = {name: content}
        cases.append(Case("files", f"inspect {name}", argv=["inspect", name], files=files,
                          expect="clean", codes=(2, 3)))
        if name in ("empty.csv", "header-only.csv", "two-rows.csv", "binary.csv", "nul.csv",
                    "wrong-columns.csv", "missing-t.csv", "duplicated-time.csv",
                    "time-backwards.csv", "non-uniform.csv", "huge-values.csv",
                    "all-nan.csv", "no-ext", "truncated.parquet", "folder.csv",
                    "stationary.csv", "nan-column.csv"):
            cases.append(Case("files", f"identify {name}",
                              argv=["identify", name, "-o", "r.json", "--no-adequacy",
                                    "--time-limit", "20"], files=files, outputs=["r.json"],
                              expect="clean", timeout=180))
        if name in ("empty.csv", "header-only.csv", "binary.csv", "duplicated-time.csv",
                    "time-backwards.csv", "huge-values.csv", "missing-t.csv",
                    "truncated.parquet", "nan-column.csv"):
            cases.append(Case("files", f"simulate --speed-profile {name}",
                              argv=["simulate", *SIM, "--speed-profile", name, "-o", "o.csv"],
                              files=files, outputs=["o.csv"], expect="clean"))
    cases.append(Case("files", "inspect missing file", argv=["inspect", "nope.csv"]))
    cases.append(Case("files", "inspect /dev/zero", argv=["inspect", "/dev/zero.csv"]))
    for name in ("bad.parquet", "nul.csv"):
        cases.append(Case("files", f"prepare {name}",
                          argv=["prepare", name, "--from", "lanes", "-o", "p.csv"],
                          files={name: logs[name]}, outputs=["p.csv"]))
    cases.append(Case("files", "prepare a log without lane polynomials",
                      argv=["prepare", "raw.csv", "--from", "lanes", "-o", "p.csv"],
                      files={"raw.csv": ("copy", "log.csv")}, outputs=["p.csv"],
                      expect="clean"))
    cases.append(Case("files", "prepare --from pose without x,y",
                      argv=["prepare", "raw.csv", "--from", "pose", "--road", "meander",
                            "-o", "p.csv"],
                      files={"raw.csv": ("copy", "short.csv")}, outputs=["p.csv"],
                      expect="clean"))
    return cases


def _toml_cases() -> list[Case]:
    cases: list[Case] = []
    bad_tomls = {
        "syntax": "Kp = = 3\n",
        "binary": _binary(),
        "empty": "",
        "string": None,  # filled per kind
        "unknown key": None,
        "nan": None,
        "negative": None,
    }
    kinds = {
        "driver": (["simulate", *SIM, "-o", "o.csv", "--driver", "f.toml"], GOOD_DRIVER,
                   "Kp", "o.csv"),
        "vehicle": (["simulate", *SIM, "-o", "o.csv", "--vehicle", "f.toml"], GOOD_VEHICLE,
                    "M", "o.csv"),
        "track": (["simulate", *SIM, "-o", "o.csv", "--track", "f.toml"], GOOD_TRACK,
                  "lane_width", "o.csv"),
        "mpc settings": (["simulate", *SIM, "-o", "o.csv", "--assist", "mpc-partner",
                          "--mpc-backend", "python", "--mpc-settings", "f.toml"],
                         "horizon = 10\n", "horizon", "o.csv"),
        "map": (["inspect", "log.csv", "--map", "f.toml"], '[columns]\nv = "v"\n', None, None),
        "plan": (["sweep", "f.toml", "-o", "sw"], GOOD_PLAN, "duration", "sw"),
    }
    for kind, (argv, good, key, output) in kinds.items():
        for what, content in bad_tomls.items():
            if content is None:
                if key is None:
                    content = {"string": '[columns]\nv = 5\n',
                               "unknown key": '[columns]\nv = "v"\n[bogus]\nx = 1\n',
                               "nan": '[columns]\nv = "nope_column"\n',
                               "negative": '[columns]\nt = "v"\nv = "v"\n',
                               "array": '[columns]\nv = ["v"]\n'}[what]
                else:
                    lines = [ln for ln in good.splitlines() if not ln.startswith(key + " ")]
                    value = {"string": '"abc"', "unknown key": None, "nan": "nan",
                             "negative": "-1.0"}[what]
                    if what == "unknown key":
                        content = good + "\nbogus_key = 1\n"
                    else:
                        content = f"{key} = {value}\n" + "\n".join(lines) + "\n"
            cases.append(Case("tomls", f"{kind} TOML: {what}", argv=argv,
                              files={"f.toml": content, "log.csv": ("copy", "short.csv")},
                              outputs=[output] if output else [],
                              # an empty settings file is every default
                              expect="clean" if what == "empty" else "error"))
        cases.append(Case("tomls", f"{kind} TOML: a folder", argv=argv,
                          files={"f.toml": None, "log.csv": ("copy", "short.csv")},
                          outputs=[output] if output else []))
    # specific table/track content
    specials = {
        "track: zero length": '[[segment]]\nkind = "straight"\nlength = 0.0\n',
        "track: no segments": 'name = "x"\n',
        "track: arc radius 0": '[[segment]]\nkind = "arc"\nlength = 10.0\nradius = 0.0\n',
        "track: unknown kind": '[[segment]]\nkind = "loop"\nlength = 10.0\n',
        "track: lane width 100": 'lane_width = 100.0\n' + GOOD_TRACK,
        "track: huge length": '[[segment]]\nkind = "straight"\nlength = 1e300\n',
        "track: segment not a table": 'segment = [1, 2]\n',
    }
    for name, content in specials.items():
        cases.append(Case("tomls", name, argv=["simulate", *SIM, "-o", "o.csv", "--track",
                                               "t.toml"],
                          files={"t.toml": content}, outputs=["o.csv"]))
    mpc_specials = {
        "mpc: weights not a table": "weights = 3\n",
        "mpc: unknown weight": "[weights]\nq_bogus = 1.0\n",
        "mpc: alpha 1.5": "alpha = 1.5\n",
        "mpc: horizon 2.5": "horizon = 2.5\n",
        "mpc: horizon true": "horizon = true\n",
        "mpc: solver x": '[qp]\nsolver = "x"\n',
        "mpc: sparse daqp": '[qp]\nstructure = "sparse"\n',
        "mpc: v_min > v_max": "v_min = 30.0\nv_max = 10.0\n",
        "mpc: rate_max 0": "[limits]\nrate_max = 0.0\n",
        "mpc: dt nan": "dt = nan\n",
        "mpc: iter_limit -1": "[qp.daqp]\niter_limit = -1\n",
    }
    for name, content in mpc_specials.items():
        cases.append(Case("tomls", name, argv=["simulate", *SIM, "-o", "o.csv", "--assist",
                                               "mpc-partner", "--mpc-backend", "python",
                                               "--mpc-settings", "m.toml"],
                          files={"m.toml": content}, outputs=["o.csv"]))
    xodr = {
        "xodr: not XML": "this is not xml",
        "xodr: empty": "",
        "xodr: binary": _binary(),
        "xodr: no roads": '<?xml version="1.0"?><OpenDRIVE><header/></OpenDRIVE>',
        "xodr: road without geometry": ('<?xml version="1.0"?><OpenDRIVE><header/>'
                                        '<road id="1" length="100"><planView/></road>'
                                        '</OpenDRIVE>'),
        "xodr: truncated": ("truncate", "curves.xodr", 0.5),
        "xodr: geometry NaN": ('<?xml version="1.0"?><OpenDRIVE><header/>'
                               '<road id="1" length="100"><planView><geometry s="0" x="nan"'
                               ' y="0" hdg="0" length="100"><line/></geometry></planView>'
                               '<lanes><laneSection s="0"><right><lane id="-1" '
                               'type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/>'
                               '</lane></right></laneSection></lanes></road></OpenDRIVE>'),
        "xodr: billion laughs": ('<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa">'
                                 '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">'
                                 '<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">'
                                 '<!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">'
                                 '<!ENTITY e "&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;">'
                                 ']><OpenDRIVE>&e;&e;&e;&e;&e;&e;</OpenDRIVE>'),
    }
    for name, content in xodr.items():
        cases.append(Case("tomls", name, argv=["simulate", *SIM, "-o", "o.csv", "--track",
                                               "r.xodr"],
                          files={"r.xodr": content}, outputs=["o.csv"]))
    cases.append(Case("tomls", "xodr: unknown road id",
                      argv=["simulate", *SIM, "-o", "o.csv", "--track", "r.xodr",
                            "--road-id", "zzz"],
                      files={"r.xodr": ("copy", "curves.xodr")}, outputs=["o.csv"]))
    cases.append(Case("tomls", "identify result JSON damaged as --driver",
                      argv=["simulate", *SIM, "-o", "o.csv", "--driver", "d.json"],
                      files={"d.json": '{"params": {"Kp": "x"}}'}, outputs=["o.csv"]))
    cases.append(Case("tomls", "JSON driver: not JSON",
                      argv=["simulate", *SIM, "-o", "o.csv", "--driver", "d.json"],
                      files={"d.json": "{"}, outputs=["o.csv"]))
    return cases


def _sweep_cases() -> list[Case]:
    plans = {
        "no drivers": 'tracks = ["meander"]\nmodes = ["none"]\n',
        "empty drivers": GOOD_PLAN.replace('["paper:S1"]', "[]"),
        "driver not a string": GOOD_PLAN.replace('["paper:S1"]', "[5]"),
        "unknown driver": GOOD_PLAN.replace("paper:S1", "paper:S9"),
        "duplicate drivers": GOOD_PLAN.replace('["paper:S1"]', '["paper:S1", "paper:S1"]'),
        "duplicate speeds": GOOD_PLAN.replace("[60]", "[60, 60]"),
        "duplicate modes": GOOD_PLAN.replace('["none"]', '["none", "none"]'),
        "speed 0": GOOD_PLAN.replace("[60]", "[0]"),
        "speed nan": GOOD_PLAN.replace("[60]", "[nan]"),
        "speed string": GOOD_PLAN.replace("[60]", '["fast"]'),
        "duration -1": GOOD_PLAN.replace("duration = 1.0", "duration = -1.0"),
        "duration inf": GOOD_PLAN.replace("duration = 1.0", "duration = inf"),
        "unknown key": GOOD_PLAN + "bogus = 1\n",
        "unknown mode": GOOD_PLAN.replace('["none"]', '["auto"]'),
        "track missing": GOOD_PLAN.replace("meander", "nope.toml"),
        "track table bad": GOOD_PLAN.replace('["meander"]', '[{file = 5}]'),
        "sample n 2.5": GOOD_PLAN + "[sample]\nn = 2.5\n",
        "sample n -1": GOOD_PLAN + "[sample]\nn = -1\n",
        "sample unknown key": GOOD_PLAN + "[sample]\nn = 2\nbogus = 1\n",
        "sample from missing": GOOD_PLAN + '[sample]\nn = 2\nfrom = "nope.csv"\n',
        "event unknown kind": GOOD_PLAN + '[[events]]\nname = "x"\nkind = "meteor"\n',
        "event negative t0": GOOD_PLAN + ('[[events]]\nname = "x"\nkind = "gust"\n'
                                          't0 = -1.0\nduration = 1.0\nforce = 100.0\n'),
        "event unknown key": GOOD_PLAN + '[[events]]\nname = "x"\nkind = "none"\nzz = 1\n',
        "duplicate event names": GOOD_PLAN + ('[[events]]\nname = "x"\nkind = "none"\n'
                                              '[[events]]\nname = "x"\nkind = "none"\n'),
        "assist_max 1e9": GOOD_PLAN + "assist_max = 1e9\n",
        "mpc_settings missing": GOOD_PLAN + 'mpc_settings = "nope.toml"\n',
        "logs not a bool": GOOD_PLAN + 'logs = "yes"\n',
    }
    cases = [Case("sweep", f"plan: {name}", argv=["sweep", "plan.toml", "-o", "sw", "--no-plot"],
                  files={"plan.toml": content}, outputs=["sw"]) for name, content in plans.items()]
    cases.append(Case("sweep", "plan: a diverging run is a failed row",
                      argv=["sweep", "plan.toml", "-o", "sw", "--no-plot"],
                      files={"plan.toml": GOOD_PLAN.replace("[60]", "[60, 120]").replace(
                          "duration = 1.0", "duration = 8.0") + (
                          '[[events]]\nname = "g"\nkind = "gust"\nt0 = 0.5\nduration = 7.0\n'
                          'force = 20000.0\n')},
                      expect="ok", codes=(0, 4), outputs=["sw/summary.csv"], check="sweep",
                      timeout=300))
    cases.append(Case("sweep", "plan: good, then a damaged run file is recomputed",
                      argv=["sweep", "plan.toml", "-o", "sw", "--no-plot"],
                      files={"plan.toml": GOOD_PLAN}, expect="ok",
                      outputs=["sw/summary.csv"], check="sweep-damaged", timeout=300))
    cases.append(Case("sweep", "plan path is a folder", argv=["sweep", "d", "-o", "sw"],
                      files={"d": None}, outputs=["sw"]))
    cases.append(Case("sweep", "plan .json", argv=["sweep", "p.json", "-o", "sw"],
                      files={"p.json": "{}"}, outputs=["sw"]))
    return cases


def _batch_cases() -> list[Case]:
    ok = ("copy", "log.csv")
    cases = [
        Case("batch", "per-log: empty folder", argv=["identify", "L", "--per-log", "-o", "out"],
             files={"L": None}, outputs=["out"]),
        Case("batch", "per-log: glob matching nothing",
             argv=["identify", "L/*.csv", "--per-log", "-o", "out"], files={"L": None},
             outputs=["out"]),
        Case("batch", "folder without --per-log", argv=["identify", "L", "-o", "r.json"],
             files={"L/a.csv": ok}, outputs=["r.json"]),
        Case("batch", "per-log: a broken log among good ones is a failed row",
             argv=["identify", "L", "--per-log", "--out-dir", "out", "--no-adequacy",
                   "--time-limit", "30"],
             files={"L/a.csv": ok, "L/b.csv": b"\0" * 100}, expect="ok", codes=(0, 4),
             outputs=["out/summary.csv"], check="batch", timeout=300),
        Case("batch", "per-log: A/run.csv and A__run.csv do not collide",
             argv=["identify", "L/A/run.csv", "L/A__run.csv", "--per-log", "--out-dir",
                   "out", "--no-adequacy", "--time-limit", "30"],
             files={"L/A/run.csv": ok, "L/A__run.csv": ok}, expect="ok",
             outputs=["out/summary.csv"], check="batch-distinct", timeout=300),
        Case("batch", "per-log: --out-dir is the logs folder",
             argv=["identify", "L", "--per-log", "--out-dir", "L", "--no-adequacy"],
             files={"L/a.csv": ok}, expect="clean", outputs=[], timeout=300),
        Case("batch", "per-log: --jobs 0", argv=["identify", "L", "--per-log", "--jobs", "0",
                                                 "-o", "out"],
             files={"L/a.csv": ok}, outputs=["out"]),
        Case("batch", "per-log: --dask bad address",
             argv=["identify", "L", "--per-log", "--dask", "tcp://127.0.0.1:1", "-o", "out"],
             files={"L/a.csv": ok}, outputs=["out"], timeout=60, progress_first=True),
        Case("batch", "per-log: out-dir is a file",
             argv=["identify", "L", "--per-log", "--out-dir", "f"],
             files={"L/a.csv": ok, "f": "x"}, outputs=[]),
        Case("batch", "--dask without --per-log", argv=["identify", "a.csv", "--dask",
                                                        "local", "-o", "r.json"],
             files={"a.csv": ok}, outputs=["r.json"]),
        Case("batch", "identify two logs of different rates",
             argv=["identify", "a.csv", "b.csv", "-o", "r.json", "--no-adequacy",
                   "--time-limit", "30"],
             files={"a.csv": ok, "b.csv": _csv(_rows(300, 0.02))}, expect="clean",
             outputs=["r.json"], timeout=200),
        Case("batch", "identify the same log twice",
             argv=["identify", "a.csv", "a.csv", "-o", "r.json"], files={"a.csv": ok},
             expect="clean", outputs=["r.json"], timeout=200),
    ]
    return cases


def _ok_cases() -> list[Case]:
    return [
        Case("results", "simulate -o csv", argv=["simulate", *SIM, "-o", "o.csv"],
             expect="ok", outputs=["o.csv"], check="log:1.0"),
        Case("results", "simulate -o parquet --json", argv=["simulate", *SIM, "-o",
                                                            "o.parquet", "--json"],
             expect="ok", outputs=["o.parquet"], check="log:1.0"),
        Case("results", "simulate mpc-partner python",
             argv=["simulate", *SIM, "--assist", "mpc-partner", "--mpc-backend", "python",
                   "-o", "o.csv"], expect="ok", outputs=["o.csv"], check="log:1.0"),
        Case("results", "simulate xodr", argv=["simulate", *SIM, "--track", "r.xodr",
                                               "-o", "o.csv"],
             files={"r.xodr": ("copy", "curves.xodr")}, expect="ok", outputs=["o.csv"],
             check="log:1.0"),
        Case("results", "analyze --json", argv=["analyze", "--json"], expect="ok",
             check="json-finite"),
        Case("results", "inspect good log", argv=["inspect", "log.csv", "--json"],
             files={"log.csv": ("copy", "log.csv")}, expect="ok", check="json"),
        Case("results", "identify good log", argv=["identify", "log.csv", "-o", "r.json",
                                                   "--no-adequacy"],
             files={"log.csv": ("copy", "log.csv")}, expect="ok", outputs=["r.json"],
             check="ident", timeout=300),
        Case("results", "export + driver FMU",
             argv=["export", "--horizon", "5", "-o", "ex", "--driver-fmu", "d.fmu"],
             expect="ok", outputs=["ex/export.json", "d.fmu"], timeout=400),
    ]


def _api_cases() -> list[Case]:
    setup_mpc = ("import mpc_share as ms\n"
                 "c = ms.SharedControlMPC('partner', track=ms.load_track('meander'), "
                 "vehicle=ms.load_vehicle('default'), driver=ms.load_driver('paper:S1'), "
                 "settings=ms.MPCSettings(horizon=5, torque_moves=0))\n"
                 "m = dict(t=0.0, v=20.0, y_cg=0.0, psi_l=0.0, beta=0.0, r=0.0, "
                 "delta_sw=0.0, ddelta_sw=0.0, gamma_d=0.0, s=0.0)\n"
                 "m = {k: v for k, v in m.items()}\n")
    cases: list[Case] = []
    step_bad = {"t=None": "t=None", "t='1.0'": "t='1.0'",
                "t=inf": "t=float('inf')", "t=complex": "t=1j", "t=array": "t=__import__"
                "('numpy').zeros(3)", "v='20'": "m['v']='20'", "v=nan": "m['v']=float('nan')",
                "v=-20": "m['v']=-20.0", "v=1e9": "m['v']=1e9",
                "y_cg=1e6": "m['y_cg']=1e6", "y_cg=complex": "m['y_cg']=1j",
                "gamma_d=inf": "m['gamma_d']=float('inf')", "missing key": "del m['v']",
                "extra key": "m['zz']=1.0", "measurement list": "m=[1,2,3]",
                "measurement None": "m=None", "bool v": "m['v']=True",
                "array v": "m['v']=__import__('numpy').ones(2)",
                "t backwards": "c.step(1.0, dict(m)); t=0.5"}
    for name, mutation in step_bad.items():
        code = setup_mpc + "t = 0.0\n" + mutation.replace("; ", "\n") + \
            "\ntry:\n    out = c.step(t, m)\nexcept (TypeError, ValueError) as e:\n" \
            "    assert str(e), 'empty message'\nelse:\n" \
            "    import math\n    assert math.isfinite(out[0]), out\n" \
            "    assert abs(out[0]) <= 5.0 + 1e-9, out\n"
        cases.append(Case("api", f"SharedControlMPC.step {name}", py=code, expect="ok",
                          timeout=120))
    options = {
        "SimulationOptions(duration=-1)": "ms.SimulationOptions(duration=-1)",
        "SimulationOptions(duration=nan)": "ms.SimulationOptions(duration=float('nan'))",
        "SimulationOptions(duration='5')": "ms.SimulationOptions(duration='5')",
        "SimulationOptions(dt=0)": "ms.SimulationOptions(dt=0)",
        "SimulationOptions(dt=1)": "ms.SimulationOptions(dt=1.0)",
        "SimulationOptions(log_dt=-1)": "ms.SimulationOptions(log_dt=-1)",
        "SimulationOptions(far_point=3)": "ms.SimulationOptions(far_point=3)",
        "SimulationOptions(far_point='x')": "ms.SimulationOptions(far_point='x')",
        "SimulationOptions(seed=-1)": "ms.SimulationOptions(seed=-1)",
        "SimulationOptions(seed=2.5)": "ms.SimulationOptions(seed=2.5)",
        "SimulationOptions(seed='1')": "ms.SimulationOptions(seed='1')",
        "SimulationOptions(motor_noise=-1)": "ms.SimulationOptions(motor_noise=-1)",
        "SimulationOptions(motor_noise=inf)": "ms.SimulationOptions(motor_noise=float('inf'))",
        "SimulationOptions(gusts=5)": "ms.SimulationOptions(gusts=5)",
        "SimulationOptions(distractions=[(1,)])": "ms.SimulationOptions(distractions=[(1,)])",
        "SimulationOptions(s_start=nan)": "ms.SimulationOptions(s_start=float('nan'))",
        "SimulationOptions(bogus=1)": "ms.SimulationOptions(bogus=1)",
        "SimulationOptions(measurement_noise=-1)":
            "ms.SimulationOptions(measurement_noise=-1)",
        "SimulationOptions(compiled='no')": "ms.SimulationOptions(compiled='no')",
        "IdentifyOptions(outputs='x')": "ms.IdentifyOptions(outputs='x')",
        "IdentifyOptions(fix=(('Kp','a'),))": "ms.IdentifyOptions(fix=(('Kp','a'),))",
        "IdentifyOptions(fix=(('Zz',1.0),))": "ms.IdentifyOptions(fix=(('Zz',1.0),))",
        "IdentifyOptions(fix='Kp=1')": "ms.IdentifyOptions(fix='Kp=1')",
        "IdentifyOptions(bounds=(('Kp',(3,1)),))": "ms.IdentifyOptions(bounds=(('Kp',(3,1)),))",
        "IdentifyOptions(init='paper:S1')": "ms.IdentifyOptions(init=5)",
        "IdentifyOptions(max_iter=0)": "ms.IdentifyOptions(max_iter=0)",
        "IdentifyOptions(max_iter=2.5)": "ms.IdentifyOptions(max_iter=2.5)",
        "IdentifyOptions(rate=-1)": "ms.IdentifyOptions(rate=-1)",
        "IdentifyOptions(rate=nan)": "ms.IdentifyOptions(rate=float('nan'))",
        "IdentifyOptions(max_gap=-1)": "ms.IdentifyOptions(max_gap=-1)",
        "IdentifyOptions(time_limit=0)": "ms.IdentifyOptions(time_limit=0)",
        "IdentifyOptions(time_limit=nan)": "ms.IdentifyOptions(time_limit=float('nan'))",
        "IdentifyOptions(method='ls')": "ms.IdentifyOptions(method='ls')",
        "IdentifyOptions(fill='zero')": "ms.IdentifyOptions(fill='zero')",
        "IdentifyOptions(robust='yes')": "ms.IdentifyOptions(robust='yes')",
        "IdentifyOptions(exclude=((3,1),))": "ms.IdentifyOptions(exclude=((3,1),))",
        "IdentifyOptions(ident_range='5:1')": "ms.IdentifyOptions(ident_range='5:1')",
        "IdentifyOptions(valid_range='nan:3')": "ms.IdentifyOptions(valid_range='nan:3')",
        "IdentifyOptions(nuisance=5)": "ms.IdentifyOptions(nuisance=5)",
        "IdentifyOptions(bogus=1)": "ms.IdentifyOptions(bogus=1)",
        "MPCSettings(horizon=0)": "ms.MPCSettings(horizon=0)",
        "MPCSettings(horizon=2.5)": "ms.MPCSettings(horizon=2.5)",
        "MPCSettings(horizon='10')": "ms.MPCSettings(horizon='10')",
        "MPCSettings(horizon=True)": "ms.MPCSettings(horizon=True)",
        "MPCSettings(dt=0)": "ms.MPCSettings(dt=0)",
        "MPCSettings(dt=nan)": "ms.MPCSettings(dt=float('nan'))",
        "MPCSettings(alpha=1.5)": "ms.MPCSettings(alpha=1.5)",
        "MPCSettings(alpha=-0.1)": "ms.MPCSettings(alpha=-0.1)",
        "MPCSettings(far_preview='x')": "ms.MPCSettings(far_preview='x')",
        "MPCSettings(v_min=30,v_max=10)": "ms.MPCSettings(v_min=30.0, v_max=10.0)",
        "MPCSettings(torque_moves=-1)": "ms.MPCSettings(torque_moves=-1)",
        "MPCSettings(torque_moves=2.5)": "ms.MPCSettings(torque_moves=2.5)",
        "MPCSettings(weights=3)": "ms.MPCSettings(weights=3)",
        "MPCSettings(limits={})": "ms.MPCSettings(limits={})",
        "MPCSettings(speed_tolerance=-1)": "ms.MPCSettings(speed_tolerance=-1)",
        "MPCSettings.from_toml(missing)": "ms.MPCSettings.from_toml('nope.toml')",
        "MPCSettings.from_mapping({'zz':1})": "ms.MPCSettings.from_mapping({'zz': 1})",
        "MPCSettings.from_mapping(weights bad)":
            "ms.MPCSettings.from_mapping({'weights': {'q_y': 'x'}})",
        "simulate(track='meander')": "ms.simulate('meander', V, D, 16.0, duration=1.0)",
        "simulate(vehicle=None)": "ms.simulate(T, None, D, 16.0, duration=1.0)",
        "simulate(driver='S1')": "ms.simulate(T, V, 'S1', 16.0, duration=1.0)",
        "simulate(speed='fast')": "ms.simulate(T, V, D, 'fast', duration=1.0)",
        "simulate(speed=nan)": "ms.simulate(T, V, D, float('nan'), duration=1.0)",
        "simulate(speed=-5)": "ms.simulate(T, V, D, -5.0, duration=1.0)",
        "simulate(speed=([0,1],[10]))": "ms.simulate(T, V, D, ([0, 1], [10]), duration=1.0)",
        "simulate(speed=([1,0],[10,10]))":
            "ms.simulate(T, V, D, ([1, 0], [10, 10]), duration=1.0)",
        "simulate(options=5)": "ms.simulate(T, V, D, 16.0, options=5)",
        "simulate(bogus=1)": "ms.simulate(T, V, D, 16.0, bogus=1)",
        "simulate(assist='mpc')": "ms.simulate(T, V, D, 16.0, duration=1.0, assist='mpc')",
        "identify(5)": "ms.identify(5)",
        "identify([])": "ms.identify([])",
        "identify('nope.csv')": "ms.identify('nope.csv')",
        "identify(vehicle='x')": "ms.identify(LOG, vehicle='x')",
        "identify(options='x')": "ms.identify(LOG, options='x')",
        "identify(bogus=1)": "ms.identify(LOG, bogus=1)",
        "identify(dict)": "ms.identify({'t': [0, 1]})",
        "load_driver(5)": "ms.load_driver(5)",
        "load_driver('paper:S9')": "ms.load_driver('paper:S9')",
        "load_track('')": "ms.load_track('')",
        "load_track(None)": "ms.load_track(None)",
        "DriverParams(Kp=nan)": "ms.DriverParams(**{**D.__dict__, 'Kp': float('nan')})"
        if False else "D.replace(Kp=float('nan')) if hasattr(D, 'replace') else "
                      "ms.DriverParams(**{**vars(D), 'Kp': float('nan')})",
        "analyze(v=0)": "ms.analyze(V, D, 0.0)",
        "analyze(f_max=inf)": "ms.analyze(V, D, 20.0, f_max=float('inf'))",
        "analyze(points=1)": "ms.analyze(V, D, 20.0, points=1)",
        "analyze(f_min>f_max)": "ms.analyze(V, D, 20.0, f_min=5.0, f_max=1.0)",
        "read_log(folder)": "ms.read_log('.')",
        "read_log(5)": "ms.read_log(5)",
        "write_log(bad ext)": "ms.write_log({'t': [0.0]}, 'x.txt')",
        "export_c(mode='x')": "ms.export_c('ex', mode='x')",
        "export_c(bogus=1)": "ms.export_c('ex', bogus=1)",
    }
    prelude = ("import mpc_share as ms\nT = ms.load_track('meander')\n"
               "V = ms.load_vehicle('default')\nD = ms.load_driver('paper:S1')\n"
               "LOG = 'log.csv'\n")
    for name, expr in options.items():
        code = prelude + f"_r = {expr}\n"
        cases.append(Case("api", name, py=code, expect="raises",
                          files={"log.csv": ("copy", "short.csv")}))
    return cases


FMU_PRELUDE = """
import math, shutil
import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
def slave(path):
    d = fmpy.read_model_description(path)
    u = fmpy.extract(path)
    s = FMU2Slave(guid=d.guid, unzipDirectory=u, instanceName="audit",
                  modelIdentifier=d.coSimulation.modelIdentifier)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    return s, {v.name: v.valueReference for v in d.modelVariables}
def refused(call, *args):
    try:
        call(*args)
    except FMICallException as e:
        return e.status
    return 0
"""


def _fmu_cases() -> list[Case]:
    """Hostile FMI callers (fmpy) of the driver and controller FMUs made by ``export``."""
    cases: list[Case] = []
    for name, value in (("integration_step", "math.inf"), ("integration_step", "1e300"),
                        ("integration_step", "1e-300"), ("integration_step", "math.nan"),
                        ("integration_step", "0.0"), ("integration_step", "-1e-3"),
                        ("Kp", "-5.0"), ("T_N", "0.0"), ("Kc", "math.nan"), ("tau_p", "1e9"),
                        ("Kt", "math.inf")):
        code = FMU_PRELUDE + f"""
s, r = slave("driver.fmu")
before = s.getReal([r["{name}"]])
assert refused(s.setReal, [r["{name}"]], [{value}]) == 3, "accepted"
assert s.getReal([r["{name}"]]) == before, "changed although refused"
s.exitInitializationMode()
s.setReal([r["theta_far"], r["v"]], [0.02, 20.0])
for k in range(10):
    s.doStep(k * 0.01, 0.01)
g = s.getReal([r["gamma_d"]])[0]
assert math.isfinite(g) and abs(g) < 5.0, g
"""
        cases.append(Case("fmu", f"driver FMU {name} = {value}", py=code,
                          files={"driver.fmu": ("copy", "driver.fmu")},
                          expect="ok"))
    for what, step in (("doStep of nan", "(0.0, math.nan)"), ("doStep of -0.01", "(0.0, -0.01)"),
                       ("doStep at t = inf", "(math.inf, 0.01)"),
                       ("doStep of 1e5 s", "(0.0, 1e5)")):
        code = FMU_PRELUDE + f"""
s, r = slave("driver.fmu")
s.exitInitializationMode()
s.setReal([r["theta_far"], r["v"]], [0.02, 20.0])
status = refused(s.doStep, *{step})
assert status in (2, 3), "accepted: status %d" % status
g = s.getReal([r["gamma_d"]])[0]
assert math.isfinite(g), g
"""
        cases.append(Case("fmu", f"driver FMU {what}", py=code,
                          files={"driver.fmu": ("copy", "driver.fmu")}, expect="ok",
                          timeout=60))
    control = {"controller.fmu": ("copy", "controller.fmu")}
    for name, value in (("lane_width", "math.nan"), ("lane_width", "100.0"),
                        ("lane_width", "0.5"), ("gamma_a_limit", "-1.0"),
                        ("gamma_a_limit", "1e9")):
        code = FMU_PRELUDE + f"""
s, r = slave("controller.fmu")
before = s.getReal([r["{name}"]])
assert refused(s.setReal, [r["{name}"]], [{value}]) == 3, "accepted"
assert s.getReal([r["{name}"]]) == before, "changed although refused"
"""
        cases.append(Case("fmu", f"controller FMU {name} = {value}", py=code, files=control,
                          expect="ok"))
    for what, t_bad in (("t + 1e6", "t + 1e6"), ("t - 100", "t - 100.0"), ("t = 1e300", "1e300")):
        code = FMU_PRELUDE + f"""
s, r = slave("controller.fmu")
s.exitInitializationMode()
names = ["v", "theta_near", "theta_far", "delta", "delta_dot", "gamma_s", "r", "gamma_d",
         "y_cg", "psi_l"]
values = [20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0]
s.setReal([r[n] for n in names], values)
status = []
for k in range(40):
    t = k * 0.04
    s.doStep({t_bad} if k == 10 else t, 0.04)
    status.append(s.getInteger([r["qp_status"]])[0])
solved = [k for k in range(11, 40) if status[k] == 1]
assert status[9] == 1, status
assert solved and solved[0] <= 20, status  # solved again within 10 steps
assert all(x == 1 for x in status[21:]), status
"""
        cases.append(Case("fmu", f"controller FMU one doStep at {what}", py=code,
                          files=control, expect="ok", timeout=60))
    return cases


def _cache_cases() -> list[Case]:
    sim = ["simulate", *SIM, "-o", "o.csv"]
    return [
        Case("cache", "cache folder is a file", argv=sim, expect="ok", outputs=["o.csv"],
             files={"cachefile": "x"}, check="log:1.0", timeout=300),
        Case("cache", "cache folder cannot be created (/sys)", argv=sim, expect="ok",
             outputs=["o.csv"], files={"syscache": None}, check="log:1.0", timeout=300),
        Case("cache", "cache under a missing parent", argv=sim, expect="ok",
             outputs=["o.csv"], check="log:1.0", timeout=300),
        Case("cache", "cache holds truncated and foreign libraries", argv=sim, expect="ok",
             outputs=["o.csv"], check="log:1.0", timeout=400),
    ]


def _signal_cases() -> list[Case]:
    cases = []
    runs = {
        "simulate": (["simulate", "--duration", "60", "-o", "o.csv"], {}),
        "simulate mpc": (["simulate", "--duration", "30", "--assist", "mpc-partner",
                          "--mpc-backend", "python", "-o", "o.csv"], {}),
        "identify": (["identify", "log.csv", "-o", "r.json"],
                     {"log.csv": ("copy", "log.csv")}),
        "sweep": (["sweep", "plan.toml", "-o", "sw", "--no-plot"],
                  {"plan.toml": GOOD_PLAN.replace("[60]", "[40, 50, 60, 70, 80, 90]")
                   .replace("duration = 1.0", "duration = 20.0")}),
        "export": (["export", "--horizon", "10", "-o", "ex", "--fmu", "c.fmu"], {}),
        "compile (fresh cache)": (["simulate", "--duration", "1", "-o", "o.csv"],
                                  {"freshcache": None}),
    }
    for name, (argv, files) in runs.items():
        for sig in (signal.SIGINT, signal.SIGTERM):
            for after in ((0.4,) if name in ("sweep", "identify") else (3.0,)):
                cases.append(Case("signals", f"{name} {sig.name} at {after} s", argv=argv,
                                  files=files, expect="signal", send=sig, after=after,
                                  timeout=120))
    return cases


def _limit_cases() -> list[Case]:
    runs = {
        "simulate -o csv": ["simulate", "--duration", "20", "-o", "o.csv"],
        "simulate -o parquet": ["simulate", "--duration", "20", "-o", "o.parquet"],
        "simulate --plot": ["simulate", *SIM, "--plot", "o.png"],
        "identify -o": ["identify", "log.csv", "-o", "r.json", "--no-adequacy"],
        "export": ["export", "--horizon", "5", "-o", "ex"],
        "export --driver-fmu": ["export", "--driver-fmu", "d.fmu"],
        "sweep": ["sweep", "plan.toml", "-o", "sw"],
        "prepare": ["prepare", "raw.csv", "--from", "pose", "--road", "meander", "-o",
                    "p.csv"],
    }
    cases = []
    for name, argv in runs.items():
        for size in ((0, 4096) if name.startswith("simulate -o") else (4096,)):
            cases.append(Case("limits", f"ulimit -f {size} B: {name}", argv=argv,
                              expect="limit", fsize=size, timeout=300, codes=(1, 2),
                              files={"log.csv": ("copy", "log.csv"), "plan.toml": GOOD_PLAN,
                                     "raw.csv": ("copy", "log.csv")}))
    return cases


FAMILIES = {
    "cli-options": _cli_option_cases,
    "outputs": _output_path_cases,
    "files": _log_file_cases,
    "tomls": _toml_cases,
    "sweep": _sweep_cases,
    "batch": _batch_cases,
    "results": _ok_cases,
    "api": _api_cases,
    "fmu": _fmu_cases,
    "cache": _cache_cases,
    "signals": _signal_cases,
    "limits": _limit_cases,
}


# ------------------------------------------------------------------ running a case

def _snapshot(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def _child(case: Case, folder: Path) -> None:
    """In the forked child: run the case with stdout/stderr to files, then _exit."""
    os.chdir(folder)
    out = os.open(folder.parent / (folder.name + ".out"), os.O_WRONLY | os.O_CREAT, 0o644)
    err = os.open(folder.parent / (folder.name + ".err"), os.O_WRONLY | os.O_CREAT, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(out, 1)
    os.dup2(err, 2)
    os.setpgid(0, 0)
    code = 1
    try:
        if case.argv is not None:
            from mpc_share.cli import main

            code = main(list(case.argv))
        else:
            namespace: dict[str, Any] = {}
            try:
                exec(compile(case.py, case.name, "exec"), namespace)  # noqa: S102
            except (TypeError, ValueError) as exc:
                print(f"RAISED {type(exc).__name__}: {exc}")
                code = 10 if str(exc).strip() else 11
            except BaseException as exc:  # noqa: BLE001 - reported as the case's failure
                import traceback

                traceback.print_exc()
                print(f"OTHER {type(exc).__name__}: {exc}")
                code = 12
            else:
                code = 0
    except BaseException:  # noqa: BLE001
        import traceback

        traceback.print_exc()
        code = 99
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:  # noqa: BLE001, S110
            pass
    os._exit(int(code) if isinstance(code, int) else 1)


def _prepare(case: Case, folder: Path, shared: Path) -> dict[str, str]:
    folder.mkdir(parents=True)
    _materialise(folder, case.files, shared)
    env = {}
    if case.family == "cache":
        if "cachefile" in case.files:
            env["MPC_SHARE_CACHE"] = str(folder / "cachefile")
        elif "syscache" in case.files:
            env["MPC_SHARE_CACHE"] = "/sys/mpc_share_cache"
        elif "missing parent" in case.name:
            env["MPC_SHARE_CACHE"] = str(folder / "no" / "such" / "cache")
        else:  # a cache holding damaged copies of the real libraries
            real = Path(os.environ.get("MPC_SHARE_CACHE")
                        or Path.home() / ".cache" / "mpc_share")
            fake = folder / "cache"
            fake.mkdir()
            for library in sorted(real.glob("*.so"))[:40]:
                data = library.read_bytes()
                (fake / library.name).write_bytes(data[: len(data) // 3])
            (fake / "foreign.so").write_bytes(_binary())
            env["MPC_SHARE_CACHE"] = str(fake)
    if "freshcache" in case.files:
        env["MPC_SHARE_CACHE"] = str(folder / "freshcache")
    return env


def _start(case: Case, folder: Path, shared: Path) -> tuple[int, float]:
    env = _prepare(case, folder, shared)
    before = _snapshot(folder)
    (folder.parent / (folder.name + ".before")).write_text(json.dumps(sorted(before)))
    pid = os.fork()
    if pid == 0:
        try:
            os.environ.update(env)
            _child(case, folder)
        finally:
            os._exit(98)
    return pid, time.monotonic()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _run_process(case: Case, folder: Path, shared: Path) -> dict[str, Any]:
    """Signal and ulimit cases: ``python -m mpc_share`` as its own process group."""
    env = {**os.environ, **_prepare(case, folder, shared)}
    before = _snapshot(folder)
    # A private temporary folder: what the command leaves in it is its own (other
    # programs on the machine use /tmp at the same time).
    private_tmp = folder.parent / (folder.name + ".tmp")
    private_tmp.mkdir()
    env["TMPDIR"] = str(private_tmp)

    def limit() -> None:
        if case.fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (case.fsize, case.fsize))
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a kill

    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "mpc_share", *case.argv], cwd=folder,
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True, preexec_fn=limit)
    if case.send is not None:
        time.sleep(case.after)
        if proc.poll() is None:
            os.kill(proc.pid, case.send)
    try:
        stdout, stderr = proc.communicate(timeout=case.timeout)
        timed_out = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        timed_out = True
    time.sleep(0.5)  # children of a dying group get their signal
    alive = _group_alive(proc.pid)
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    return {"code": proc.returncode, "stdout": stdout.decode(errors="replace"),
            "stderr": stderr.decode(errors="replace"), "before": before,
            "after": _snapshot(folder), "seconds": time.monotonic() - start,
            "timed_out": timed_out, "alive": alive,
            "tmp_new": sorted(os.listdir(private_tmp))}


def _check_output(case: Case, folder: Path, stdout: str) -> str | None:
    """Why a successful run's result is wrong, or None."""
    import numpy as np

    for name in case.outputs:
        path = folder / name
        if not path.exists():
            return f"claimed success but {name} is missing"
        if path.is_file() and path.stat().st_size == 0:
            return f"{name} is empty"
    if "--json" in (case.argv or []) and case.check != "sweep":
        try:
            json.loads(stdout)
        except ValueError:
            return "--json printed no JSON"
    check = case.check or ""
    if check.startswith("log:") or (case.expect == "clean" and case.argv
                                    and case.argv[0] == "simulate" and case.outputs):
        import mpc_share as ms

        for name in case.outputs:
            if name.endswith((".csv", ".parquet")):
                log = ms.read_log(folder / name, required=("t", "v", "delta_sw"))
                t = np.asarray(log["t"])
                if t.size < 2 or not np.all(np.isfinite(np.asarray(log["delta_sw"]))):
                    return f"{name}: {t.size} rows or non-finite steering"
                if check.startswith("log:") and abs(t[-1] - float(check[4:])) > 0.05:
                    return f"{name} ends at {t[-1]} s, not {check[4:]} s"
    if check == "json-finite":
        text = json.dumps(json.loads(stdout))
        if "NaN" in text or "Infinity" in text or "null" in text:
            return "non-finite or null values in the JSON"
    if check == "ident":
        result = json.loads((folder / "r.json").read_text())
        kp = result["params"]["Kp"]["value"]
        if not abs(float(kp) - 3.32) < 0.5:  # the log is S1's (Kp 3.32) with motor noise
            return f"identified Kp {kp!r} is not near S1's 3.32"
    if check in ("sweep", "sweep-damaged"):
        import pandas as pd

        table = pd.read_parquet(folder / "sw" / "sweep.parquet")
        expected = 2 if check == "sweep" else 1
        if len(table) != expected:
            return f"sweep.parquet has {len(table)} runs instead of {expected}"
        failed = table[table["status"] != "ok"]
        if (failed["error"].astype(str).str.strip() == "").any():
            return "a failed run without its reason"
        if not set(table["status"]) <= {"ok", "failed"}:
            return f"statuses {sorted(set(table['status']))}"
        if check == "sweep-damaged":
            runs = sorted((folder / "sw" / "runs").glob("*.json"))
            if not runs:
                return "no run files"
            runs[0].write_text('{"run_id": "x"}')  # parses, but is not a result
            code = _rerun(folder, ["sweep", "plan.toml", "-o", "sw", "--no-plot", "-q"])
            if code != 0:
                return f"the rerun over a damaged run file exited {code}"
            again = json.loads(runs[0].read_text())
            if len(again) < 3:
                return "the damaged run file was not recomputed"
    if check in ("batch", "batch-distinct"):
        import csv

        rows = list(csv.DictReader((folder / "out" / "summary.csv").open()))
        if len(rows) != 2:
            return f"summary.csv has {len(rows)} rows, not 2"
        results = sorted((folder / "out").rglob("*.json"))
        if check == "batch-distinct" and len(results) < 2:
            return f"two logs, {len(results)} result files"
        if check == "batch":
            statuses = sorted(r.get("status", "") for r in rows)
            if not any("fail" in s or "error" in s for s in statuses):
                return f"the broken log is not a failed row: {statuses}"
    return None


def _rerun(folder: Path, argv: list[str]) -> int:
    """Run ``mpc-share ARGV`` again in ``folder`` (a forked child, stderr discarded)."""
    pid = os.fork()
    if pid == 0:
        try:
            os.chdir(folder)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            from mpc_share.cli import main

            os._exit(main(argv))
        finally:
            os._exit(99)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def _judge(case: Case, code: int, stdout: str, stderr: str, before: set[str],
           after: set[str], folder: Path, extra: dict | None = None) -> str | None:
    """Why the case failed, or None."""
    new = sorted(after - before)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if "Traceback" in stderr:
        return "traceback: " + " | ".join(lines[-2:])[:300]
    if "internal error" in stderr:
        return " ".join(lines)[:300]
    if case.expect == "raises":
        if code == 10:
            return None
        return {0: "accepted without an error", 11: "raised with an empty message"}.get(
            code, " ".join((stdout + stderr).split())[-300:])
    if case.expect == "signal":
        if extra["timed_out"]:
            return "did not end after the signal"
        if extra["alive"]:
            return "a process of its group survived"
        leftovers = [n for n in after if ".tmp" in n or n.endswith(".partial")]
        if leftovers or extra["tmp_new"]:
            return f"left {leftovers + extra['tmp_new']}"
        if code == 0:  # finished before the signal: must be complete
            return _check_output(case, folder, stdout) if case.outputs else None
        if code not in (130, -signal.SIGTERM, 143, 2):
            return f"exit code {code}: {' '.join(lines)[:200]}"
        errors = [ln for ln in lines if ln.startswith("error")]
        if code in (130, 2) and (len(errors) != 1 or errors[0] != lines[-1]):
            return f"not one last error line: {lines[-2:]}"  # progress lines may precede
        outputs = [n for n in new if n.split("/")[0] in ("o.csv", "r.json", "c.fmu", "ex")]
        if outputs and code != 0:
            return f"interrupted but left {outputs}"
        return None
    if case.expect == "limit":
        if code == 0:
            return _check_output(case, folder, stdout)
        if code not in case.codes:
            return f"exit code {code}"
        errors = [ln for ln in lines if ln.startswith("error")]
        if len(errors) != 1 or errors[0] != lines[-1]:  # progress and warnings may precede
            return f"stderr does not end in one error line: {lines[-2:]}"
        if "(" not in errors[0]:
            return f"the error names no file: {errors[0][:160]}"
        # a sweep keeps its finished runs (runs/*.json) to resume from: not partial output
        left = [n for n in new if not (n in ("sw", "sw/runs") or n.startswith("sw/runs/")
                                        and n.endswith(".json"))]
        if left:
            return f"left {left[:4]}"
        return None
    if code == 0 and case.expect in ("ok", "clean"):
        return _check_output(case, folder, stdout)
    if code == 0:
        return "exit 0 for a bad input" + (f" (stderr: {lines[-1][:120]})" if lines else "")
    if case.expect == "ok" and code not in case.codes:
        return f"exit {code} for a good input: {' '.join(lines)[:200]}"
    if case.expect == "ok":
        return _check_output(case, folder, stdout)
    if code not in case.codes:
        return f"exit code {code}: {' '.join(lines)[:200]}"
    if code == 3:  # inspect: the log read, and the report says why it cannot be used
        if not stdout.strip() or lines:
            return "exit 3 without a report on stdout, or with stderr"
        return f"nothing may be written, found {new[:4]}" if new else None
    shown = lines[-1:] if case.progress_first and len(lines) == 2 else lines
    if len(shown) != 1 or not shown[0].startswith("error:"):
        return f"stderr is not one error line: {lines[:3]}"
    if new:
        return f"nothing may be written, found {new[:4]}"
    return None


# ------------------------------------------------------------------ driver

def _all_cases(families: list[str]) -> list[Case]:
    return [case for family in families for case in FAMILIES[family]()]


def main() -> int:
    """Run the audit and write ``benchmarks/results/audit.md``; exit 1 if a case failed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--families", default=",".join(FAMILIES),
                        help=f"comma-separated, of: {', '.join(FAMILIES)}")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--match", default="", help="only cases whose name contains this")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--keep", action="store_true", help="keep the case folders")
    parser.add_argument("--no-report", action="store_true")
    args = parser.parse_args()
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown:
        parser.error(f"unknown families {unknown}")
    cases = [c for c in _all_cases(families) if args.match in c.name]
    if args.list:
        for case in cases:
            print(f"{case.family:12} {case.expect:7} {case.name}")
        print(f"{len(cases)} cases")
        return 0
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    work = Path(tempfile.mkdtemp(prefix="audit_"))
    shared = work / "_shared"
    shared.mkdir()
    started = time.monotonic()
    _shared_fixtures(shared)
    shutil.copy(XODR, shared / "curves.xodr")
    if "fmu" in families:
        _fmu_fixtures(shared)
    import mpc_share.cli as cli  # the children inherit the imports
    import mpc_share.identification  # noqa: F401
    import mpc_share.mpc  # noqa: F401
    import mpc_share.sim  # noqa: F401
    import mpc_share.sweep  # noqa: F401

    cli._register_commands()
    results: list[tuple[Case, str | None, float]] = []
    forked = [(i, c) for i, c in enumerate(cases) if c.expect not in ("signal", "limit")]
    procs = [(i, c) for i, c in enumerate(cases) if c.expect in ("signal", "limit")]
    running: dict[int, tuple[int, Case, Path, float]] = {}
    queue = list(forked)
    while queue or running:
        while queue and len(running) < args.jobs:
            index, case = queue.pop(0)
            folder = work / f"c{index:04d}"
            pid, t0 = _start(case, folder, shared)
            running[pid] = (index, case, folder, t0)
        time.sleep(0.02)
        for pid, (index, case, folder, t0) in list(running.items()):
            done, status = os.waitpid(pid, os.WNOHANG)
            if not done:
                if time.monotonic() - t0 > case.timeout:
                    os.killpg(pid, signal.SIGKILL)
                continue
            del running[pid]
            seconds = time.monotonic() - t0
            code = os.waitstatus_to_exitcode(status)
            stdout = (work / f"c{index:04d}.out").read_text(errors="replace")
            stderr = (work / f"c{index:04d}.err").read_text(errors="replace")
            before = set(json.loads((work / f"c{index:04d}.before").read_text()))
            try:
                reason = _judge(case, code, stdout, stderr, before, _snapshot(folder),
                                folder)
            except Exception as exc:  # noqa: BLE001 - a result that does not read back
                reason = f"result does not read back: {type(exc).__name__}: {exc}"
            if code == -signal.SIGKILL and seconds > case.timeout:
                reason = f"timed out after {case.timeout:.0f} s"
            results.append((case, reason, seconds))
            _progress(case, reason, seconds, len(results), len(cases))
    for index, case in procs:
        folder = work / f"c{index:04d}"
        outcome = _run_process(case, folder, shared)
        try:
            reason = _judge(case, outcome["code"], outcome["stdout"], outcome["stderr"],
                            outcome["before"], outcome["after"], folder, outcome)
        except Exception as exc:  # noqa: BLE001
            reason = f"result does not read back: {type(exc).__name__}: {exc}"
        results.append((case, reason, outcome["seconds"]))
        _progress(case, reason, outcome["seconds"], len(results), len(cases))
    total = time.monotonic() - started
    for path in work.rglob("*"):  # read-only folders made by the cases
        if path.is_dir():
            path.chmod(0o755)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    failures = [(c, r) for c, r, _ in results if r]
    if not args.no_report:
        _report(results, total, families, args)
    print(f"{len(results)} cases, {len(failures)} failed, {total:.0f} s")
    return 1 if failures else 0


def _progress(case: Case, reason: str | None, seconds: float, done: int, total: int) -> None:
    mark = "ok  " if reason is None else "FAIL"
    line = f"[{done:3}/{total}] {mark} {case.family:11} {case.name} ({seconds:.1f} s)"
    if reason:
        line += f"\n        {reason}"
    print(line, flush=True)


def _report(results: list, total: float, families: list[str], args: argparse.Namespace) -> None:
    by_family: dict[str, Counter] = defaultdict(Counter)
    for case, reason, _ in results:
        by_family[case.family]["fail" if reason else "pass"] += 1
    load = os.getloadavg()
    lines = ["# Adversarial audit", "",
             f"`nice python benchmarks/audit.py --jobs {args.jobs}"
             + (f" --families {','.join(families)}" if families != list(FAMILIES) else "")
             + "` — every case is a hostile input or a fault (see the script's docstring"
               " for what each must do).", "",
             f"{len(results)} cases in {total:.0f} s on {os.cpu_count()} cores "
             f"(load average {load[0]:.1f} at the end).", "",
             "| family | cases | pass | fail |", "|---|---|---|---|"]
    for family in families:
        c = by_family[family]
        lines.append(f"| {family} | {c['pass'] + c['fail']} | {c['pass']} | {c['fail']} |")
    n_fail = sum(c["fail"] for c in by_family.values())
    lines.append(f"| **all** | {len(results)} | {len(results) - n_fail} | {n_fail} |")
    lines += ["", "## Failures", ""]
    failed = [(c, r) for c, r, _ in results if r]
    lines += [f"- `{c.family}` {c.name}: {r}" for c, r in failed] or ["None."]
    RESULTS.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
