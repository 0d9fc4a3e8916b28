"""CLI conventions: --version, -h everywhere, completion, -q, inspect's exit code, where
identify saves its result and what the result records, batch warnings."""

import dataclasses
import hashlib
import json
from datetime import datetime
from importlib.metadata import version

import pytest

from mpc_share.cli import COMMAND_MODULES
from mpc_share.params import load_driver
from tests._cli import run_cli as run

PNG = b"\x89PNG\r\n\x1a\n"


def test_version(capsys):
    code, out, err = run(capsys, "--version")
    assert code == 0 and err == ""
    assert out.strip() == f"mpc-share {version('mpc-share')}"


@pytest.mark.parametrize("command", [None, *COMMAND_MODULES])
def test_short_help_everywhere_without_bool_metavars(capsys, command):
    args = ([command] if command else []) + ["-h"]
    code, out, _ = run(capsys, *args)
    assert code == 0 and "Usage:" in out
    assert "<bool>" not in out  # flags take no value: the help shows none
    if command:
        assert "--quiet" in out and "-q" in out and "--verbose" in out


def test_completion_is_installable(capsys, monkeypatch):
    code, out, _ = run(capsys, "-h")
    assert "--install-completion" in out
    # The shell is named rather than detected: a run without a parent shell (a detached
    # job) would otherwise find none.
    monkeypatch.setenv("_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION", "1")
    code, out, _ = run(capsys, "--show-completion", "bash")
    assert code == 0 and "_MPC_SHARE_COMPLETE" in out


@pytest.fixture(scope="module")
def constant_speed_log(tmp_path_factory):
    """40 s of paper:S1 at a constant 60 km/h: Kp, Kc and Kr cannot be separated."""
    from mpc_share.logs import write_log
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track
    from mpc_share.sim import simulate

    folder = tmp_path_factory.mktemp("fleet")
    log = simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), 60 / 3.6,
                   duration=40.0, motor_noise=0.5, measurement_noise=0.01, seed=3).log
    path = folder / "constant.csv"
    write_log(path, log)
    return path


def test_inspect_exit_codes(capsys, tmp_path, constant_speed_log):
    code, out, _ = run(capsys, "inspect", constant_speed_log)
    assert code == 0 and "usable" in out
    text = constant_speed_log.read_text().splitlines()
    header = text[0].split(",")
    drop = header.index("gamma_s")
    broken = tmp_path / "no_gamma_s.csv"
    broken.write_text("\n".join(",".join(c for i, c in enumerate(line.split(",")) if i != drop)
                                for line in text[:400]) + "\n")
    code, out, err = run(capsys, "inspect", broken)
    assert code == 3, err  # readable, not usable for identification
    assert "gamma_s" in out
    code, out, err = run(capsys, "inspect", broken, "-q")
    assert code == 3 and out == "" and err == ""
    code, _, err = run(capsys, "inspect", tmp_path / "missing.csv")
    assert code == 2 and err.startswith("error:")


def test_identify_saves_next_to_the_log_and_records_provenance(capsys, tmp_path,
                                                                constant_speed_log, monkeypatch):
    import mpc_share._forked as forked
    import mpc_share.plotting as plotting

    # The figures are drawn in this process (a forked child would draw them out of the
    # recorder's sight, depending on whether an earlier test left a thread alive).
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    drawn = []
    original = plotting.figure_png
    monkeypatch.setattr(plotting, "figure_png",
                        lambda fig, *a, **k: drawn.append(fig) or original(fig, *a, **k))
    log = tmp_path / "drive.csv"
    log.write_bytes(constant_speed_log.read_bytes())
    code, out, err = run(capsys, "identify", log, "--fix", "T_N=0.12", "--bounds", "Kt=5:20",
                         "--init", "paper:S2", "--plots", tmp_path / "plots")
    assert code == 0, err
    result = tmp_path / "drive.ident.json"
    assert f"wrote {result}" in err
    data = json.loads(result.read_text())
    for key in ("params", "fit", "identifiability", "solver", "data", "vehicle"):
        assert key in data
    prov = data["provenance"]
    assert prov["version"] == version("mpc-share") and prov["tool"] == "mpc-share"
    assert prov["options"]["fix"] == [["T_N", 0.12]]
    assert prov["options"]["bounds"] == [["Kt", [5.0, 20.0]]]
    assert prov["options"]["init"] == dataclasses.asdict(load_driver("paper:S2"))
    assert prov["inputs"][0]["sha256"] == hashlib.sha256(log.read_bytes()).hexdigest()
    assert prov["command"][:2] == ["mpc-share", "identify"] and "--fix" in prov["command"]
    assert abs((datetime.now().astimezone() - datetime.fromisoformat(prov["date"]))
               .total_seconds()) < 3600
    # The fit table tells good fits apart: 1 − R² in scientific notation, VAF to 5 digits.
    assert "1 − R²" in out and "e-0" in out
    for name in ("drive.ident_fit.png", "drive.ident_residuals.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:8] == PNG
    assert len(drawn) == 2
    for figure in drawn:
        for ax in figure.axes:
            assert "(" in ax.get_ylabel() and "(" in ax.get_xlabel()


def test_identify_quiet_prints_nothing(capsys, tmp_path, constant_speed_log):
    code, out, err = run(capsys, "identify", constant_speed_log, "-q", "--out",
                         tmp_path / "r.json")
    assert code == 0 and out == "" and err == ""  # even the identifiability warning
    assert json.loads((tmp_path / "r.json").read_text())["provenance"]["inputs"]


def test_batch_prints_the_single_run_warnings_and_counts_them(capsys, tmp_path,
                                                             constant_speed_log):
    code, single_out, single_err = run(capsys, "identify", constant_speed_log, "--out",
                                       tmp_path / "single.json")
    assert code == 0
    warnings = [line for line in single_err.splitlines() if line.startswith("warning:")]
    warning = next(line for line in warnings if "Kp, Kc, Kr cannot be separated" in line)
    count = len(warnings)
    code, out, err = run(capsys, "identify", constant_speed_log.parent, "--per-log",
                         "--out-dir", tmp_path / "batch")
    assert code == 0, err
    assert f"warning: constant.csv: {warning.removeprefix('warning: ')}" in err
    assert f"constant.csv: ok, {count} warning(s)" in err
    assert "1 log(s) with warnings, 0 failed" in out
    row = next(line for line in out.splitlines() if line.startswith("constant.csv"))
    assert "*" in row and f"{count} warning(s)" in row  # Kp/Kc/Kr marked, not ordinary numbers
    summary = (tmp_path / "batch" / "summary.csv").read_text()
    assert "cannot be separated" in summary
    batch_json = json.loads((tmp_path / "batch" / "constant.json").read_text())
    assert batch_json["provenance"]["inputs"][0]["sha256"] == hashlib.sha256(
        constant_speed_log.read_bytes()).hexdigest()


def test_messages_name_the_flag_on_the_command_line_and_the_keyword_in_python(
        tmp_path, capsys, s1_log):
    """The library says which option to change; only the command line spells it as a flag."""
    import numpy as np

    from mpc_share.cli import main
    from mpc_share.logs import LogError, read_log, write_log

    jittered = {k: np.asarray(v)[:2000].copy() for k, v in s1_log.items()}
    jittered["t"] = jittered["t"] + 0.3 * np.diff(jittered["t"]).mean() * (
        np.arange(jittered["t"].size) % 2)
    path = tmp_path / "jitter.csv"
    write_log(path, jittered)
    with pytest.raises(LogError, match=r"pass rate=HZ to resample"):
        read_log(path)
    assert main(["identify", str(path), "-q"]) == 2
    err = capsys.readouterr().err
    assert "pass --rate HZ to resample" in err and "rate=HZ" not in err
    with pytest.raises(LogError, match=r"pass rate=HZ"):  # the spelling is per CLI run
        read_log(path)
