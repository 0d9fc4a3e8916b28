"""Input checks of the command line and the controller: checked first, one line naming the
option and its range, exit 2, nothing written; a limit shared where two places take the
same quantity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests._cli import run_cli as _run


def _one_line_error(err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.mark.parametrize("value", ["inf", "nan", "1e300", "-1"])
def test_analyze_refuses_a_bode_range_it_cannot_draw(capsys, value):
    code, out, err = _run(capsys, "analyze", "--f-max", value, "--json")
    assert code == 2 and out == ""
    _one_line_error(err, "--f-max")


def test_analyze_bode_values_are_finite_at_the_range_limits(capsys):
    import json

    code, out, err = _run(capsys, "analyze", "--f-min", "1e-6", "--f-max", "1e4", "--points",
                          "20", "--json")
    assert code == 0, err
    bode = json.loads(out)["bode"]
    values = [v for series in bode.values() if isinstance(series, list) for v in series]
    assert values and all(v is not None and math.isfinite(v) for v in values)


def test_a_bad_seed_is_refused_first_and_named(capsys, tmp_path):
    log = tmp_path / "run.csv"
    code, out, err = _run(capsys, "simulate", "--seed", "-1", "--measurement-noise", "0.01",
                          "--duration", "2", "-o", str(log))
    assert code == 2 and out == "" and not log.exists()
    _one_line_error(err, "--seed", "-1")
    demo = tmp_path / "demo"
    code, out, err = _run(capsys, "demo", "--seed", "-1", "--out-dir", str(demo))
    assert code == 2 and not demo.exists()  # refused before the folder is made
    _one_line_error(err, "--seed")
    code, _, err = _run(capsys, "simulate", "--seed", str(2**32), "--duration", "1")
    assert code == 2
    _one_line_error(err, "--seed")


def test_speed_bounds_are_inclusive_and_stated_as_such(capsys):
    code, _, err = _run(capsys, "analyze", "--speed", "0.5", "--json")
    assert code == 0, err
    code, _, err = _run(capsys, "simulate", "--speed", "0.5", "--duration", "1", "--json")
    assert code == 0, err
    code, _, err = _run(capsys, "analyze", "--speed", "80", "--json")
    assert code == 0, err
    for value in ("0.49", "80.01", "nan"):
        code, _, err = _run(capsys, "analyze", "--speed", value)
        assert code == 2
        _one_line_error(err, "--speed", "within 0.5–80 m/s")
    code, _, err = _run(capsys, "analyze", "--speed-kmh", "1")
    assert code == 2
    _one_line_error(err, "--speed-kmh", "within 0.5–80 m/s")


def test_assist_max_has_the_sweep_plan_limit(capsys, tmp_path):
    from mpc_share._modes import ASSIST_MAX_RANGE_NM
    from mpc_share.sweep import PlanError, load_plan

    lo, hi = ASSIST_MAX_RANGE_NM
    plan = tmp_path / "plan.toml"
    for value in (1e9, 0.001, -3.0):
        code, _, err = _run(capsys, "simulate", "--assist", "mpc-partner", "--assist-max",
                            str(value), "--duration", "1")
        assert code == 2
        _one_line_error(err, "--assist-max", f"{lo:g}–{hi:g}")
        plan.write_text(f'drivers = ["paper:S1"]\nmodes = ["mpc-partner"]\n'
                        f"assist_max = {value!r}\n")
        with pytest.raises(PlanError, match=f"{lo:g}–{hi:g}"):
            load_plan(plan)
    plan.write_text(f'drivers = ["paper:S1"]\nmodes = ["mpc-partner"]\nassist_max = {hi!r}\n')
    assert load_plan(plan).assist_max == hi


def test_a_file_of_nul_bytes_is_refused_before_it_is_read_whole(capsys, tmp_path):
    blob = tmp_path / "blob.csv"
    with blob.open("wb") as handle:  # 8 MiB without a line break
        handle.write(b"\0" * (8 << 20))
    code, out, err = _run(capsys, "inspect", str(blob))
    assert code == 2 and out == ""
    _one_line_error(err, "NUL", "blob.csv")


def test_running_out_of_memory_is_one_line(capsys, tmp_path, monkeypatch):
    import mpc_share.logs

    def exhausted(*args, **kwargs):
        raise MemoryError  # what numpy and the readers raise, without a message

    monkeypatch.setattr(mpc_share.logs, "read_log", exhausted)
    log = tmp_path / "log.csv"
    log.write_text("t,v\n0,1\n")
    code, out, err = _run(capsys, "inspect", str(log))
    assert code == 1 and out == ""
    _one_line_error(err, "out of memory")


# --------------------------------------------------------------------------- the controller

@pytest.fixture(scope="module")
def controller():
    from mpc_share.mpc import SharedControlMPC
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.road import load_track

    return SharedControlMPC("partner", track=load_track("meander"), vehicle=load_vehicle(),
                            driver=load_driver("paper:S1"))


def _sample() -> dict:
    from mpc_share.mpc._estimator import MEASUREMENTS

    sample = {name: 0.0 for name in MEASUREMENTS}
    sample.update(v=20.0, s=10.0)
    return sample


@pytest.mark.parametrize(("t", "field", "value", "named"), [
    (0.0, "v", 20 + 0j, "v"),
    (0.0, "v", np.array([20.0]), "v"),
    (0.0, "v", "20", "v"),
    (0.0, "y_cg", True, "y_cg"),
    (0.0, "s", "10", "s"),
    (None, None, None, "t"),
    ("1.0", None, None, "t"),
    (1 + 0j, None, None, "t"),
])
def test_step_refuses_what_is_not_a_real_number(controller, t, field, value, named):
    sample = _sample()
    if field is not None:
        sample[field] = value
    with pytest.raises(TypeError, match=rf"SharedControlMPC: {named} must be a real number"):
        controller.step(t, sample)


def test_step_takes_numpy_scalars_and_rejects_none_as_a_missing_value(controller):
    from mpc_share.mpc import NO_QP

    sample = _sample()
    sample["v"] = np.float32(20.0)
    sample["y_cg"] = np.array(0.0)  # 0-d: a number
    controller.step(np.float64(0.02), sample)
    assert controller.solve(0.04, sample).qp_status != NO_QP
    sample["y_cg"] = None  # a sensor that gave nothing: the sample is rejected
    assert controller.solve(0.06, sample).qp_status == NO_QP
    with pytest.raises(TypeError, match="measurement must be a mapping"):
        controller.step(0.08, [20.0, 0.0])
