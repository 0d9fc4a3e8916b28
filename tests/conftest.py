"""Session fixtures: simulated logs built once and shared by the test modules.

A simulated log costs seconds (the closed loop at 1 ms); several modules used to build
the same kind of log at module level. These fixtures build each one once per session and
share it, as the module fixtures did: a test that changes a log works on a copy.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpc_share.logs import write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import load_track
from mpc_share.sim import Distraction, simulate, sinusoidal_profile

BATCH_DRIVERS = ("S1", "S3", "S5")
BATCH_DURATION = 80.0  # s


def varying_speed(t):
    """40–90 km/h, period 40 s (m/s)."""
    return (65.0 + 25.0 * np.sin(2 * np.pi * np.asarray(t) / 40.0)) / 3.6


@pytest.fixture(scope="session")
def meander():
    """The built-in ``meander`` track."""
    return load_track("meander")


@pytest.fixture(scope="session")
def varying_log(meander):
    """S2 on meander, 60 s at 40–90 km/h, motor and sensor noise."""
    return simulate(meander, load_vehicle(), load_driver("paper:S2"), varying_speed,
                    duration=60.0, s_start=meander.marker("P1"), motor_noise=0.5,
                    measurement_noise=0.005, seed=11).log


@pytest.fixture(scope="session")
def clean_result(varying_log):
    """``varying_log`` identified with default options, on 0–40 s (validation 40–59.9 s):
    the log of the model's own structure that every adequacy check must pass. Read only;
    one identification for the whole session."""
    from mpc_share.identification import identify

    return identify(varying_log, load_vehicle(), ident_range=(0.0, 40.0),
                    valid_range=(40.0, 59.9))


@pytest.fixture(scope="session")
def constant_log(meander):
    """S4 on meander, 50 s at a constant 60 km/h, motor and sensor noise."""
    return simulate(meander, load_vehicle(), load_driver("paper:S4"), 60 / 3.6, duration=50.0,
                    s_start=meander.marker("P1"), motor_noise=0.5, measurement_noise=0.005,
                    seed=12).log


@pytest.fixture(scope="session")
def _batch_driver_logs(meander):
    profile = sinusoidal_profile(40 / 3.6, 80 / 3.6, 20.0, BATCH_DURATION + 5)
    return {name: simulate(meander, load_vehicle(), load_driver(f"paper:{name}"), profile,
                           duration=BATCH_DURATION, motor_noise=0.3, measurement_noise=0.005,
                           seed=i).log
            for i, name in enumerate(BATCH_DRIVERS)}


@pytest.fixture(scope="session")
def s1_log(_batch_driver_logs):
    """S1 on meander, 80 s at 40–80 km/h, motor and sensor noise (one of the batch logs)."""
    return _batch_driver_logs["S1"]


@pytest.fixture(scope="session")
def batch_logs(tmp_path_factory, _batch_driver_logs):
    """A folder of logs: ``driver_S1/S3/S5.csv``, a ``broken.csv`` and a ``notes.txt``."""
    folder = tmp_path_factory.mktemp("logs")
    for name, log in _batch_driver_logs.items():
        write_log(folder / f"driver_{name}.csv", log)
    (folder / "broken.csv").write_text("t,v\n0,1\n0.01,1\n")
    (folder / "notes.txt").write_text("not a log")
    return folder


@pytest.fixture(scope="session")
def arc_track():
    """The built-in ``distraction`` track: 200 m straight, then a left arc of R = 120 m."""
    return load_track("distraction")


@pytest.fixture(scope="session")
def unassisted(arc_track):
    """Measurements of S4 alone on the arc track with the distraction (30 s), and the run."""
    from mpc_share.experiments import MeasurementRecorder

    recorder = MeasurementRecorder()
    result = simulate(arc_track, load_vehicle(), load_driver("paper:S4"), 60 / 3.6,
                      duration=30.0, assist=recorder, distractions=[Distraction(10.0, 3.0)])
    return recorder.measurements, result
