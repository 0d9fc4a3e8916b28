"""``inspect`` and ``identify`` give the same verdict on whether a log is usable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpc_share.cli import main
from mpc_share.identification import identify
from mpc_share.logs import LogError, finite_stretches, no_stretch_problem, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import simulate


@pytest.fixture(scope="module")
def drive():
    """20 s of paper:S1 on meander with noise (a fit of it takes seconds)."""
    t = np.arange(0.0, 26.0, 0.5)
    profile = (t, (60.0 + 20.0 * np.sin(2 * np.pi * t / 20.0)) / 3.6)
    return simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), profile,
                    duration=20.0, motor_noise=0.3, measurement_noise=0.005, seed=4).log


def _with_nan(log, column, *spans):
    out = {name: values.copy() for name, values in log.items()}
    for start, end in spans:
        out[column][(out["t"] >= start) & (out["t"] < end)] = np.nan
    return out


def _kinds(log):
    states = {name: values for name, values in log.items() if name != "gamma_s"}
    states["beta"] = 0.002 * np.sin(log["t"])
    states["r"] = log["v"] * log["rho"]
    return {
        # Two dropouts inside the identification range: identify splits at them.
        "dropouts": (_with_nan(log, "theta_near", (3.0, 3.4), (6.0, 6.5)), True),
        # Dropouts every 1.5 s over the first half: no stretch of 2 s to fit.
        "dropouts everywhere": (_with_nan(log, "gamma_d", *[(a, a + 0.2) for a in
                                                             np.arange(0.5, 10.5, 1.5)]),
                                False),
        "too short": ({name: values[:150] for name, values in log.items()}, False),
        "missing column": ({name: values for name, values in log.items()
                            if name != "theta_far"}, False),
        "beta and r instead of gamma_s": (states, True),
    }


@pytest.mark.parametrize("kind", ["dropouts", "dropouts everywhere", "too short",
                                  "missing column", "beta and r instead of gamma_s"])
def test_inspect_and_identify_agree(kind, drive, tmp_path, capsys):
    log, usable = _kinds(drive)[kind]
    path = tmp_path / "drive.csv"
    write_log(path, log)
    code = main(["inspect", str(path), "--json"])
    out, _ = capsys.readouterr()
    description = json.loads(out)
    assert description["usable_for_identification"] is usable, description["reasons"]
    assert code == (0 if usable else 3)
    vehicle = load_vehicle()
    if usable:
        result = identify(str(path), vehicle, max_iter=30)
        assert np.isfinite(result.params["Kc"].value)
    else:
        with pytest.raises(LogError) as caught:
            identify(str(path), vehicle, max_iter=30)
        # The same reason, word for word, where both name it.
        if kind == "dropouts everywhere":
            assert str(caught.value).endswith(description["reasons"][0])


def test_finite_stretches_against_counted_rows():
    t = np.arange(0.0, 10.0, 0.01)
    column = np.ones(t.size)
    column[300:320] = np.nan  # 2.99–3.2 s missing: 0–2.99 s and 3.2–9.99 s remain
    column[700] = np.inf
    stretches, dropped = finite_stretches({"t": t, "a": column}, ["a", "gamma_a"])
    assert stretches == [(0, 300), (320, 700), (701, 1000)]
    assert dropped == []
    stretches, dropped = finite_stretches({"t": t, "a": column}, ["a"], span=(2.0, 6.0))
    assert stretches == [(320, 601)]  # 3.2–6.0 s; 2.0–2.99 s is shorter than 2 s
    assert dropped == [(2.0, pytest.approx(2.99))]
    assert no_stretch_problem({"t": t, "a": column}, ["a"], span=(2.0, 4.0)) is not None
    assert no_stretch_problem({"t": t, "a": column}, ["a"]) is None
