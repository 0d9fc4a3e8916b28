"""One compiled simulator step for every track: a new track compiles nothing and writes
nothing to the cache, results equal the earlier per-track build, logs stream to disk."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mpc_share import _compiled
from mpc_share.logs import LogStream, read_log, write_log
from mpc_share.params import load_driver, load_vehicle
from mpc_share.road import Track, load_track
from mpc_share.road._tangent import tangent_table
from mpc_share.road._track import FAR_SEARCH
from mpc_share.sim import Distraction, simulate
from mpc_share.sim._simulate import _chunk_end

# Metrics of the simulator as it was built per track (geometry baked into the C),
# recorded before the geometry became data; the new build must reproduce them.
BEFORE = {
    ("meander", "paper:S1"): {"max_abs_y": 0.8348927419056472, "rms_y": 0.4164757974618428,
                              "sd_delta": 0.514146324489883,
                              "rms_gamma_d": 4.3168889126034244},
    ("distraction", "paper:S4"): {"max_abs_y": 1.4430123278892584, "lane_exit_s": 2.51,
                                  "rms_y": 0.5709574869452408,
                                  "sd_delta": 0.2960975613083664},
}


def _random_track(seed: int, bends: int = 6) -> Track:
    rng = np.random.default_rng(seed)
    segments = [{"kind": "straight", "length": 60.0}]
    for _ in range(bends):
        k = float(rng.choice([-1, 1]) / rng.uniform(60, 250))
        segments += [{"kind": "clothoid", "length": 30.0, "curvature_start": 0.0,
                      "curvature_end": k},
                     {"kind": "arc", "length": float(rng.uniform(30, 120)), "radius": 1 / k},
                     {"kind": "clothoid", "length": 30.0, "curvature_start": k,
                      "curvature_end": 0.0},
                     {"kind": "straight", "length": float(rng.uniform(10, 60))}]
    return Track.from_dict({"name": f"random{seed}", "segment": segments}, source="random")


@pytest.mark.parametrize("key", list(BEFORE))
def test_results_equal_the_per_track_build(key):
    track, driver = key
    extra = {"distractions": [Distraction(10.0, 3.0)]} if track == "distraction" else {}
    # The per-track build looked the far angle up in rows every 0.5 m; the default table
    # is finer now (Track.far_angle_table), so the comparison uses the rows it had, on a
    # copy of the track (the loaded one is shared by the process: its tables, and the
    # simulator's data made of them, stay as they are).
    road = copy.copy(load_track(track))
    half = 0.5 * road.lane_width
    road.__dict__["_default_far_table"] = road.far_angle_table(
        np.linspace(-half - 1.5, half + 1.5, 27), s_step=0.5)
    result = simulate(road, load_vehicle(), load_driver(driver), 60 / 3.6, **extra)
    for name, value in BEFORE[key].items():
        assert result.metrics[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name


def test_new_track_compiles_nothing_and_writes_no_cache(tmp_path):
    vehicle, driver = load_vehicle(), load_driver("paper:default")
    simulate(load_track("meander"), vehicle, driver, 60 / 3.6, duration=1.0)  # the step
    folder = _compiled.cache_dir()
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    compiled: list[str] = []
    _compiled.set_compile_reporter(compiled.append)
    try:
        track = _random_track(int(np.random.default_rng().integers(2**31)))
        result = simulate(track, vehicle, driver, 20.0)
    finally:
        _compiled.set_compile_reporter(None)
    assert compiled == []
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
    assert result.info["completed"] and result.metrics["max_abs_y"] < 1.0


def test_tangent_kernel_equals_the_definition():
    for track in (_random_track(3, bends=3), _random_track(4, bends=2)):
        half = 0.5 * track.lane_width
        offsets = np.linspace(-half - 1.5, half + 1.5, 27)
        fast = tangent_table(track, offsets, 0.5, FAR_SEARCH)
        if fast is None:
            pytest.skip("no C compiler")
        s_grid, angle = fast
        reference = track._tangent_angles(s_grid, offsets[None, :], FAR_SEARCH, 0.25)
        assert np.max(np.abs(angle - reference)) < 1e-12
        assert np.max(np.abs(reference)) > 0.01  # bends were seen


def test_compiled_equals_interpreted_on_a_new_track():
    track, vehicle, driver = _random_track(5, bends=2), load_vehicle(), load_driver("paper:S2")
    a = simulate(track, vehicle, driver, 25.0, duration=4.0)
    b = simulate(track, vehicle, driver, 25.0, duration=4.0, compiled=False)
    for column in ("y_cg", "theta_far", "delta_sw"):
        np.testing.assert_allclose(a.log[column], b.log[column], rtol=0, atol=1e-10)


def test_chunks_stop_where_the_window_ends():
    travelled = np.arange(0, 1001) * 1.0  # 1 m a sample
    assert _chunk_end(0, 100, travelled, 0.0, 1e9, 2000.0) == 100
    assert _chunk_end(0, 100, travelled, 0.0, 40.0, 2000.0) == 20  # half the window
    assert _chunk_end(0, 100, travelled, 0.0, float("inf"), 2000.0) == 100
    assert _chunk_end(5, 100, travelled, 5.0, 5.5, 2000.0) == 6  # at least one sample


def test_streamed_log_equals_the_log_written_at_once(tmp_path):
    result = simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"),
                      60 / 3.6, duration=50.0, on_rows=(parts := []).append)
    assert len(parts) > 1
    for suffix in (".csv", ".parquet"):
        with LogStream(tmp_path / f"stream{suffix}", list(parts[0])) as stream:
            for rows in parts:
                stream.append(rows)
        write_log(tmp_path / f"once{suffix}", result.log)
        streamed = read_log(tmp_path / f"stream{suffix}")
        once = read_log(tmp_path / f"once{suffix}")
        assert list(streamed) == list(once)
        for name in once:
            np.testing.assert_array_equal(streamed[name], once[name])
            np.testing.assert_array_equal(once[name], result.log[name])


def test_aborted_stream_leaves_nothing(tmp_path):
    target = tmp_path / "run.csv"
    stream = LogStream(target, ["t", "v"])
    stream.append({"t": np.arange(3.0), "v": np.ones(3)})
    stream.abort()
    assert list(tmp_path.iterdir()) == []


def test_on_rows_refuses_measurement_noise():
    with pytest.raises(ValueError, match="measurement_noise"):
        simulate(load_track("meander"), load_vehicle(), load_driver("paper:S1"), 16.0,
                 duration=1.0, measurement_noise=0.01, on_rows=lambda rows: None)
