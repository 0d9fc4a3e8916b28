"""CLI: documented outputs, exit codes and error paths (one line, exit 2, no partial file)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests._cli import run_cli as run
from tests.test_models import REFERENCE_POLES, _sorted


@pytest.mark.parametrize("driver,speed", [("paper:default", 18.0), ("paper:S3", 27.0)])
def test_analyze_json_poles(capsys, driver, speed):
    from mpc_share.dynamics import linearize
    from mpc_share.params import load_driver, load_vehicle

    code, out, _ = run(capsys, "analyze", "--driver", driver, "--speed", str(speed), "--json")
    assert code == 0
    report = json.loads(out)
    poles = np.array([complex(re, im) for re, im in report["poles"]])
    expected = linearize(load_vehicle(), load_driver(driver), speed).poles()
    np.testing.assert_allclose(_sorted(poles), _sorted(expected), atol=1e-9)
    if driver == "paper:default":
        np.testing.assert_allclose(_sorted(poles), _sorted(REFERENCE_POLES), atol=1e-4)
    assert report["stable"] is True
    assert len(report["bode"]["frequency_hz"]) == 60
    assert report["margins"]["phase_margin_deg"] > 0


def test_simulate_writes_log_and_json(capsys, tmp_path):
    out_path = tmp_path / "run.csv"
    code, out, _ = run(capsys, "simulate", "--driver", "paper:S1", "--speed-kmh", "60",
                       "--duration", "20", "--out", str(out_path), "--json")
    assert code == 0
    summary = json.loads(out)
    for key in ("max_abs_y", "rms_y", "lane_exit_s", "sd_delta", "rms_gamma_d", "rms_gamma_a",
                "conflict_ratio", "conflict_energy"):
        assert key in summary
    header = out_path.read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "v", "theta_near", "theta_far", "delta_sw", "gamma_s",
                          "gamma_d"]


@pytest.mark.parametrize("args,match", [
    (["simulate", "--driver", "paper:S9"], "unknown driver"),
    (["simulate", "--track", "nowhere.toml"], "track file not found"),
    (["simulate", "--speed", "-3"], "speed"),
    (["simulate", "--speed", "10", "--speed-kmh", "36"], "not both"),
    (["simulate", "--distraction", "10"], "T0:DURATION"),
    (["simulate", "--gust", "1:2"], "T0:DURATION:FORCE"),
    (["simulate", "--far-point", "middle"], "tangent or linear"),
    (["simulate", "--assist", "autopilot"], "--assist"),
    (["simulate", "--nope"], "No such option"),
    (["analyze", "--speed", "fast"], "--speed"),
    (["analyze", "--vehicle", "bus"], "unknown vehicle"),
])
def test_bad_input_is_one_line_exit_2(capsys, tmp_path, args, match):
    out_path = tmp_path / "never.csv"
    code, out, err = run(capsys, *args, *(["--out", str(out_path)] if args[0] == "simulate"
                                          else []))
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("error: ")
    assert match.lower() in err.lower()
    assert "Traceback" not in err
    assert not out_path.exists()


def test_bad_output_extension_leaves_nothing(capsys, tmp_path):
    target = tmp_path / "run.xlsx"
    code, _, err = run(capsys, "simulate", "--duration", "2", "--out", str(target))
    assert code == 2 and "extension" in err
    assert list(tmp_path.iterdir()) == []


def test_console_script_exit_code(tmp_path):
    result = subprocess.run([sys.executable, "-m", "mpc_share.cli", "analyze", "--speed", "x"],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip().startswith("error:")
