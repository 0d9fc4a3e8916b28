"""The speed a road is driven at: OpenDRIVE speed records on the track and the road's
speed profile (docs/tracks.md).

The expected limits are read from the files here with the standard library's XML
parser and converted by hand, not through the loader.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mpc_share.road import Track, TrackError, load_track
from mpc_share.sim import (
    ROAD_ACCELERATION,
    ROAD_CRUISE_SPEED,
    ROAD_DECELERATION,
    ROAD_LATERAL_ACCELERATION,
    ROAD_PREVIEW,
    default_speed,
    road_speed_profile,
    speed_text,
)
from tests._cli import run_cli as _run

DATA = Path(__file__).parent / "data" / "opendrive"
SIGNS = DATA / "straight_500m_signs.xodr"  # esmini: 50, 30, 50 km/h from s = 0, 100, 200


def _type_records(path: Path) -> list[tuple[float, float]]:
    """The first road's ``<type>`` speed records: (s in m, limit in m/s)."""
    road = ET.parse(path).getroot().find("road")
    out = []
    for record in road.findall("type"):
        speed = record.find("speed")
        assert speed.get("unit") == "km/h"
        out.append((float(record.get("s")), float(speed.get("max")) / 3.6))
    return out


def test_speed_records_of_a_public_road_in_both_directions():
    records = _type_records(SIGNS)
    assert [round(v * 3.6) for _, v in records] == [50, 30, 50]
    right = load_track(SIGNS)  # lane -1, driven along s: the records as written
    np.testing.assert_allclose(right.speed_limits, records, rtol=1e-12)
    # Lane 1 is driven against s from s = 500 m: each span begins where its road s ends.
    left = load_track(SIGNS, lane=1)
    length = left.length
    assert length == pytest.approx(500.0)
    expected = [(0.0, records[2][1]), (length - records[2][0], records[1][1]),
                (length - records[1][0], records[0][1])]
    np.testing.assert_allclose(left.speed_limits, expected, rtol=1e-12, atol=1e-6)
    assert left.speed_limit([0.0, 350.0, 499.0]) == pytest.approx(
        [records[2][1], records[1][1], records[0][1]])


def _road(types: str = "", lane_speed: str = "", second_section: bool = True) -> str:
    lane = ('<lane id="-1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/>'
            '{speed}</lane>')
    sections = (f'<laneSection s="0"><center><lane id="0" type="none"/></center><right>'
                f'{lane.format(speed=lane_speed)}</right></laneSection>')
    if second_section:
        sections += (f'<laneSection s="200"><center><lane id="0" type="none"/></center>'
                     f'<right>{lane.format(speed="")}</right></laneSection>')
    return ('<?xml version="1.0"?><OpenDRIVE><header revMajor="1" revMinor="6"/>'
            f'<road id="1" length="400" junction="-1">{types}<planView>'
            '<geometry s="0" x="0" y="0" hdg="0" length="400"><line/></geometry>'
            f'</planView><lanes>{sections}</lanes></road></OpenDRIVE>')


def test_units_no_limit_and_the_lane_record_before_the_road_type(tmp_path):
    path = tmp_path / "road.xodr"
    path.write_text(_road(
        '<type s="0" type="rural"><speed max="50" unit="mph"/></type>'
        '<type s="300" type="motorway"><speed max="no limit"/></type>',
        '<speed sOffset="100" max="20"/>'))  # no unit: m/s
    track = load_track(path)
    # 0–100: the road's 50 mph; 100–200: the lane's own 20 m/s (its section only);
    # 200–300: the road's again in the next section; from 300: none.
    np.testing.assert_allclose(
        track.speed_limits,
        [(0.0, 50 * 0.44704), (100.0, 20.0), (200.0, 50 * 0.44704), (300.0, math.inf)])


@pytest.mark.parametrize("speed,match", [
    ('<speed max="30" unit="knots"/>', "unit 'knots'"),
    ('<speed max="0" unit="km/h"/>', "not a speed above 0"),
    ('<speed max="fast" unit="km/h"/>', "is not a number"),
])
def test_bad_speed_records_are_refused(tmp_path, speed, match):
    path = tmp_path / "road.xodr"
    path.write_text(_road(f'<type s="0" type="rural">{speed}</type>'))
    with pytest.raises(TrackError, match=match):
        load_track(path)


def test_tracks_not_from_a_map_have_no_limits():
    track = load_track("meander")
    assert track.speed_limits is None and np.all(np.isinf(track.speed_limit([0, 100])))
    assert default_speed(track) == ROAD_CRUISE_SPEED
    with pytest.raises(TrackError, match="speed_limits"):
        Track("bad", track.segments, speed_limits=((10.0, 5.0),))  # not from s = 0


def test_road_profile_keeps_every_limit():
    """On tunnels.xodr (esmini: S-bends of 50 m radius, no speed records) and on the
    signed straight: the speed never exceeds the limit, the cruise speed or the lateral
    acceleration, and changes within the longitudinal limits."""
    for path in (DATA / "tunnels.xodr", SIGNS):
        track = load_track(path)
        s, v = road_speed_profile(track)
        cap = np.where(np.isfinite(track.speed_limit(s)), track.speed_limit(s),
                       ROAD_CRUISE_SPEED)
        assert np.all(v <= cap + 1e-12)
        assert np.all(v**2 * np.abs(track.curvature(s)) <= ROAD_LATERAL_ACCELERATION + 1e-9)
        rate = np.diff(v**2) / (2 * np.diff(s))  # dv/dt
        assert rate.max() <= ROAD_ACCELERATION + 1e-9
        assert rate.min() >= -ROAD_DECELERATION - 1e-9
    tunnels = load_track(DATA / "tunnels.xodr")
    s, v = road_speed_profile(tunnels)
    tightest = np.max(np.abs(tunnels.curvature(s)))
    assert 1 / tightest == pytest.approx(50 - 1.5, rel=0.01)  # lane -1 inside the right arcs
    assert v.min() == pytest.approx(math.sqrt(ROAD_LATERAL_ACCELERATION / tightest), rel=1e-3)
    assert speed_text(default_speed(tunnels)) == "40–60 km/h"
    # The look-ahead: at the bend's speed ROAD_PREVIEW before its tightest point.
    s_tight = s[np.argmax(np.abs(tunnels.curvature(s)) >= 0.999 * tightest)]
    before = np.searchsorted(s, s_tight - ROAD_PREVIEW)
    assert v[before] <= math.sqrt(ROAD_LATERAL_ACCELERATION / tightest) * (1 + 1e-9)
    # The 30 km/h zone of the signed road is driven at 30 km/h, entered at it.
    s, v = road_speed_profile(load_track(SIGNS))
    zone = (s >= 100) & (s < 200)
    assert v[zone] == pytest.approx(30 / 3.6)
    assert v[s <= 20] == pytest.approx(50 / 3.6)


def test_simulate_says_and_drives_the_roads_speed(capsys, tmp_path):
    from mpc_share.logs import read_log

    log_path = tmp_path / "log.csv"
    code, out, err = _run(capsys, "simulate", "--track", SIGNS, "--out", log_path)
    assert code == 0
    assert "speed: 30–50 km/h (the road's" in err
    log = read_log(log_path)
    assert log["v"].max() == pytest.approx(50 / 3.6, abs=1e-6)
    inside = (log["s"] > 105) & (log["s"] < 195)  # the time profile vs the car's s
    assert log["v"][inside] == pytest.approx(30 / 3.6, abs=1e-6)
    # A speed given wins.
    code, out, err = _run(capsys, "simulate", "--track", SIGNS, "--speed-kmh", 70, "--json",
                          "--out", log_path)
    assert code == 0 and json.loads(out)["speed"] == "70 km/h"
    assert read_log(log_path)["v"] == pytest.approx(70 / 3.6)


def test_sweep_drives_each_track_at_its_default(capsys, tmp_path):
    import shutil

    import pandas as pd

    shutil.copy(SIGNS, tmp_path)
    (tmp_path / "plan.toml").write_text(
        'drivers = ["paper:S1"]\ntracks = ["straight_500m_signs.xodr", "meander"]\n'
        'duration = 15.0\nlogs = true\n')
    code, _, err = _run(capsys, "sweep", tmp_path / "plan.toml", "--out", tmp_path / "out")
    assert code == 0, err
    table = pd.read_parquet(tmp_path / "out" / "sweep.parquet")
    assert list(table["status"]) == ["ok", "ok"]
    # The road: its profile (no single speed); the built-in track: 60 km/h, as before.
    assert math.isnan(table["speed_kmh"][0]) and table["speed_kmh"][1] == 60.0
    road_log = pd.read_parquet(tmp_path / "out" / "logs" / f"{table['run_id'][0]}.parquet")
    assert road_log["v"].max() == pytest.approx(50 / 3.6, abs=1e-6)
    assert road_log["v"].min() < 31 / 3.6  # slowed for the 30 km/h zone within 15 s


def test_plan_speeds_take_the_tracks_default(tmp_path):
    from mpc_share.sweep import PlanError, load_plan

    plan = tmp_path / "plan.toml"
    plan.write_text(f'drivers = ["paper:S1"]\ntracks = ["meander", "{SIGNS}"]\n'
                    'speeds_kmh = ["default", 50]\n')
    speeds = [(Path(run.track).name, run.speed_kmh) for run in load_plan(plan).runs()]
    assert speeds[:2] == [("meander", 60.0), ("meander", 50.0)]
    assert math.isnan(speeds[2][1]) and speeds[3] == (SIGNS.name, 50.0)
    plan.write_text('drivers = ["paper:S1"]\ntracks = ["meander"]\nspeeds_kmh = ["fast"]\n')
    with pytest.raises(PlanError, match="takes numbers within 5–300 and 'default'"):
        load_plan(plan)
