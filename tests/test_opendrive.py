"""OpenDRIVE roads as tracks: public sample roads (tests/data/opendrive, MPL-2.0, see its
NOTICE) and small roads written here.

The expected values are computed in this file from the records of each road, by routes
the loader does not take: the reference line by integrating its curvature as an ODE
(scipy's DOP853 at 1e-12), or the polynomials in closed form; the lane centre's length
and curvature by quadrature of the offset curve's own formulas.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from mpc_share.cli import main
from mpc_share.road import TrackError, load_opendrive, load_track, opendrive_spec
from tests._cli import run_cli as _run

DATA = Path(__file__).parent / "data" / "opendrive"


def _records(path: Path) -> list[dict]:
    """The planView records of the file's first road: attributes and the shape's."""
    road = ET.parse(path).getroot().find("road")
    out = []
    for geometry in road.find("planView").findall("geometry"):
        shape = list(geometry)[0]
        record = {k: float(v) for k, v in geometry.attrib.items()}
        record["kind"] = shape.tag
        record.update({k: (v if k == "pRange" else float(v)) for k, v in shape.attrib.items()})
        out.append(record)
    return out


def _curvature(record: dict, ds: float) -> float:
    if record["kind"] == "line":
        return 0.0
    if record["kind"] == "arc":
        return record["curvature"]
    k0, k1 = record["curvStart"], record["curvEnd"]
    return k0 + (k1 - k0) * ds / record["length"]


def _integrate(records: list[dict], samples_per_record: int = 0):
    """The reference line by its curvature from the first record's start pose only.

    Returns the end pose ``(x, y, heading)``, each record's start pose as integrated, and
    samples ``(s, x, y, heading, heading change, curvature)`` inside each record.
    """
    state = np.array([records[0]["x"], records[0]["y"], records[0]["hdg"], 0.0])
    starts, samples = [], []
    for record in records:
        starts.append(state[:3].copy())

        def rhs(ds, z, record=record):
            k = _curvature(record, ds)
            return [math.cos(z[2]), math.sin(z[2]), k, k]

        inner = (np.linspace(0.05, 0.95, samples_per_record) * record["length"]
                 if samples_per_record else None)
        sol = solve_ivp(rhs, (0.0, record["length"]), state, method="DOP853", rtol=1e-12,
                        atol=1e-12, t_eval=inner)
        if samples_per_record:
            for j, ds in enumerate(sol.t):
                x, y, h, turned = sol.y[:, j]
                samples.append((record["s"] + ds, x, y, h, turned, _curvature(record, ds)))
        state = solve_ivp(rhs, (0.0, record["length"]), state, method="DOP853", rtol=1e-12,
                          atol=1e-12).y[:, -1]
    return state[:3], starts, np.array(samples)


def _offset(x, y, heading, t):
    """The point ``t`` m left of (x, y) across ``heading``."""
    return x - t * np.sin(heading), y + t * np.cos(heading)


# -- line, spiral, arc: curves.xodr ---------------------------------------------------------
def test_spirals_and_arcs_length_end_and_curvature():
    path = DATA / "curves.xodr"
    records = _records(path)
    assert {r["kind"] for r in records} == {"line", "spiral", "arc"}
    end, starts, samples = _integrate(records, samples_per_record=7)
    # The file's own records agree with the integration (a check of this test's route).
    for record, pose in zip(records, starts, strict=True):
        assert math.hypot(record["x"] - pose[0], record["y"] - pose[1]) < 1e-3
    track = load_track(path)
    t = -3.07 / 2  # lane -1: its own width, no lane offset
    assert track.name == "curves road 1 lane -1"
    assert track.lane_width == pytest.approx(3.07)
    # Offset at a constant t, dσ/ds = 1 − t·k: the length is L − t·(total heading change).
    road_length = sum(r["length"] for r in records)
    turned = sum(0.5 * (_curvature(r, 0) + _curvature(r, r["length"])) * r["length"]
                 for r in records)
    assert track.length == pytest.approx(road_length - t * turned, abs=1e-6)
    # Start and end of the lane centre.
    assert track.origin == pytest.approx((0.0, t, 0.0), abs=1e-12)
    x, y, h, k = (float(a) for a in track.evaluate(track.length))
    ex, ey = _offset(end[0], end[1], end[2], t)
    assert math.hypot(x - ex, y - ey) < 0.01
    assert math.remainder(h - end[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
    # The curvature profile: k/(1 − t·k) at the lane-centre arc length s − t·(turn so far).
    s, rx, ry, rh, so_far, kref = samples.T
    sigma = s - t * so_far
    cx, cy, ch, ck = track.evaluate(sigma)
    np.testing.assert_allclose(ck, kref / (1 - t * kref), atol=5e-7)
    px, py = _offset(rx, ry, rh, t)
    assert np.max(np.hypot(cx - px, cy - py)) < 0.02
    # A bend to the left is a positive curvature, one to the right negative.
    assert ck.max() > 0.0069 and ck.min() < -0.0098


def test_velodrome_closes_the_loop_once():
    """A road whose successor is itself: one lap, ending where it started."""
    for lane, t in ((None, -1.5), (-3, -7.5)):
        track = load_opendrive(DATA / "velodrome.xodr", lane=lane)
        # 2000 m of reference line turning a full circle to the left.
        assert track.length == pytest.approx(2000.0 - t * 2 * math.pi, abs=1e-3)
        x0, y0, h0, _ = (float(a) for a in track.evaluate(0.0))
        x1, y1, h1, _ = (float(a) for a in track.evaluate(track.length))
        assert (x0, y0) == pytest.approx((0.0, t), abs=1e-9)
        assert math.hypot(x1 - x0, y1 - y0) < 0.02
        assert h1 - h0 == pytest.approx(2 * math.pi, abs=1e-4)
        assert track.markers == {"road_1": 0.0, "start": 0.0, "end": track.length}


# -- paramPoly3: jolengatan.xodr --------------------------------------------------------------
def _cubic(c, p):
    a, b, cc, d = c
    return (a + b * p + cc * p**2 + d * p**3, b + 2 * cc * p + 3 * d * p**2, 2 * cc + 6 * d * p)


def _param_poly(record):
    u = [record[f"{k}U"] for k in "abcd"]
    v = [record[f"{k}V"] for k in "abcd"]
    p_max = record["length"] if record.get("pRange", "normalized") == "arcLength" else 1.0
    return u, v, p_max


def _param_pose(record, p):
    """Closed-form world pose and curvature of a paramPoly3 at parameter p."""
    u, v, _ = _param_poly(record)
    (pu, du, ddu), (pv, dv, ddv) = _cubic(u, p), _cubic(v, p)
    c, s = math.cos(record["hdg"]), math.sin(record["hdg"])
    heading = record["hdg"] + math.atan2(dv, du)
    kappa = (du * ddv - dv * ddu) / (du * du + dv * dv) ** 1.5
    return record["x"] + c * pu - s * pv, record["y"] + s * pu + c * pv, heading, kappa, \
        math.hypot(du, dv)


def test_param_poly3_length_end_and_curvature():
    path = DATA / "jolengatan.xodr"
    records = _records(path)
    assert {r["kind"] for r in records} == {"paramPoly3"}
    track = load_track(path)
    t = -3.57 / 2

    def lane_speed(p, record):  # dσ/dp of the curve offset by t: |r'|·(1 − t·κ)
        *_, kappa, speed = _param_pose(record, p)
        return speed * (1 - t * kappa)

    sigma0, expected_sigma, expected_kappa, points = 0.0, [], [], []
    for record in records:
        _, _, p_max = _param_poly(record)
        for fraction in np.linspace(0.1, 0.9, 5):
            p = fraction * p_max
            x, y, h, kappa, _ = _param_pose(record, p)
            expected_sigma.append(sigma0 + quad(lane_speed, 0, p, args=(record,),
                                                epsabs=1e-10)[0])
            expected_kappa.append(kappa / (1 - t * kappa))
            points.append(_offset(x, y, h, t))
        sigma0 += quad(lane_speed, 0, p_max, args=(record,), epsabs=1e-10)[0]
    assert track.length == pytest.approx(sigma0, abs=1e-6)
    # Start: the first record's pose offset; end: the last record at the end of its range.
    first, last = records[0], records[-1]
    x, y, h, _, _ = _param_pose(first, 0.0)
    assert track.origin[:2] == pytest.approx(_offset(x, y, h, t), abs=1e-9)
    x, y, h, _, _ = _param_pose(last, _param_poly(last)[2])
    ex, ey = _offset(x, y, h, t)
    tx, ty, th, _ = (float(a) for a in track.evaluate(track.length))
    assert math.hypot(tx - ex, ty - ey) < 0.01
    assert math.remainder(th - h, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
    cx, cy, _, ck = track.evaluate(np.array(expected_sigma))
    np.testing.assert_allclose(ck, expected_kappa, atol=5e-7)
    points = np.array(points)
    assert np.max(np.hypot(cx - points[:, 0], cy - points[:, 1])) < 0.02


# -- lane offset, widths and lane links: two_plus_one.xodr ------------------------------------
def test_lane_links_keep_the_right_lane_straight():
    """Lane -1 continues as -2 where a lane opens inside it, and back: the lane offset and
    the opening lane's width cancel, so its centre stays 1.75 m right of the line."""
    track = load_track(DATA / "two_plus_one.xodr")
    assert track.name == "two_plus_one road 1 lane -1"
    assert track.length == pytest.approx(500.0, abs=1e-9)
    x, y, h, k = track.evaluate(np.linspace(0, 500, 101))
    np.testing.assert_allclose(x, np.linspace(0, 500, 101), atol=1e-9)
    np.testing.assert_allclose(y, -1.75, atol=1e-9)
    np.testing.assert_allclose(k, 0.0, atol=1e-12)


def test_left_lane_drives_against_s_and_ends_where_it_narrows_to_nothing():
    """Lane 1, driven from s = 500 m back: at s = 375 m the lane offset swings 3.5 m left
    while lane 1 narrows to 0 m by s = 325 m, where it ends (the next lane section's lane 1
    is 1.75 m away)."""
    offset = (3.5, 0.0, -0.0042, 5.6e-05)  # laneOffset from s = 325 m
    width = (0.0, 0.0, 0.0042, -5.6e-05)  # lane 1 from s = 325 m

    def t_of(ds):
        return [o + 0.5 * w for o, w in zip(_cubic(offset, ds), _cubic(width, ds),
                                             strict=True)]

    curve = quad(lambda ds: math.hypot(1.0, t_of(ds)[1]), 0, 50, epsabs=1e-12)[0]
    track = load_opendrive(DATA / "two_plus_one.xodr", lane=1)
    assert track.length == pytest.approx(125.0 + curve, abs=1e-6)
    assert track.origin == pytest.approx((500.0, 1.75, math.pi), abs=1e-12)
    x, y, h, _ = (float(a) for a in track.evaluate(track.length))
    assert (x, y) == pytest.approx((325.0, t_of(0.0)[0]), abs=0.005)
    # Curvature travelling towards −x: −t''/(1 + t'²)^1.5 of y = t(s), at σ = 125 + ∫ …
    for ds in (10.0, 25.0, 40.0):
        _, t1, t2 = t_of(ds)
        sigma = 125.0 + quad(lambda q: math.hypot(1.0, t_of(q)[1]), ds, 50, epsabs=1e-12)[0]
        assert float(track.curvature(sigma)) == pytest.approx(-t2 / (1 + t1 * t1) ** 1.5,
                                                              abs=1e-6)
        assert float(track.evaluate(sigma)[1]) == pytest.approx(t_of(ds)[0], abs=0.005)
    other = load_opendrive(DATA / "two_plus_one.xodr", lane=2)
    assert other.length == pytest.approx(500.0, abs=1e-9)
    assert float(other.evaluate(other.length)[0]) == pytest.approx(0.0, abs=1e-9)


# -- poly3, normalized paramPoly3, the lane choice: roads written here --------------------------
def _road(geometry: str, lanes: str = "", offset: str = "", length: float = 100.0) -> str:
    lanes = lanes or ('<lane id="-1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" '
                      'd="0"/></lane>')
    return (f'<?xml version="1.0"?><OpenDRIVE><header revMajor="1" revMinor="7"/>'
            f'<road id="r1" length="{length}" junction="-1"><planView>{geometry}</planView>'
            f'<lanes>{offset}<laneSection s="0"><center><lane id="0" type="none"/></center>'
            f'<right>{lanes}</right></laneSection></lanes></road></OpenDRIVE>')


def test_poly3_through_its_arc_length(tmp_path):
    c, d, length = 2e-3, -1e-5, 100.0
    path = tmp_path / "poly3.xodr"
    path.write_text(_road(f'<geometry s="0" x="10" y="20" hdg="0.3" length="{length}">'
                          f'<poly3 a="0" b="0" c="{c}" d="{d}"/></geometry>'))

    def speed(u):
        return math.hypot(1.0, 2 * c * u + 3 * d * u * u)

    u_end = brentq(lambda u: quad(speed, 0, u, epsabs=1e-12)[0] - length, 1.0, length)
    v, dv, ddv = _cubic((0, 0, c, d), u_end)
    h = 0.3 + math.atan(dv)
    ex = 10 + math.cos(0.3) * u_end - math.sin(0.3) * v
    ey = 20 + math.sin(0.3) * u_end + math.cos(0.3) * v
    track = load_opendrive(path)
    x, y, th, _ = (float(a) for a in track.evaluate(track.length))
    px, py = _offset(ex, ey, h, -1.75)
    assert math.hypot(x - px, y - py) < 0.005
    assert th == pytest.approx(h, abs=1e-5)

    def kappa(u):
        _, dv, ddv = _cubic((0, 0, c, d), u)
        return ddv / (1 + dv * dv) ** 1.5

    def lane_speed(u):
        return speed(u) * (1 + 1.75 * kappa(u))

    assert track.length == pytest.approx(quad(lane_speed, 0, u_end, epsabs=1e-12)[0],
                                         abs=1e-4)
    for u in (20.0, 50.0, 80.0):
        sigma = quad(lane_speed, 0, u, epsabs=1e-12)[0]
        assert float(track.curvature(sigma)) == pytest.approx(
            kappa(u) / (1 + 1.75 * kappa(u)), abs=1e-6)


def test_param_poly3_normalized_is_the_arc_length_curve(tmp_path):
    u = (0.0, 1.0, -2e-4, 1e-6)
    v = (0.0, 0.0, 3e-3, -1.5e-5)
    length = 80.0
    tracks = []
    for name, p_range, scale in (("arc", "arcLength", 1.0), ("normal", "normalized", length)):
        coeffs = " ".join(f'{k}U="{u[i] * scale**i}" {k}V="{v[i] * scale**i}"'
                          for i, k in enumerate("abcd"))
        path = tmp_path / f"{name}.xodr"
        path.write_text(_road(f'<geometry s="0" x="0" y="0" hdg="0" length="{length}">'
                              f'<paramPoly3 {coeffs} pRange="{p_range}"/></geometry>',
                              length=length))
        tracks.append(load_opendrive(path))
    (pu, du, _), (pv, dv, _) = _cubic(u, length), _cubic(v, length)
    ex, ey = _offset(pu, pv, math.atan2(dv, du), -1.75)
    for track in tracks:
        x, y, _, _ = (float(a) for a in track.evaluate(track.length))
        assert math.hypot(x - ex, y - ey) < 0.005
    grid = np.linspace(0, tracks[0].length, 50)
    for a, b in zip(tracks[0].evaluate(grid), tracks[1].evaluate(grid), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_default_lane_is_the_first_driving_lane_on_the_right(tmp_path):
    lanes = ('<lane id="-1" type="shoulder"><width sOffset="0" a="1.0" b="0" c="0" d="0"/>'
             '</lane><lane id="-2" type="driving"><width sOffset="0" a="3.0" b="0" c="0" '
             'd="0"/></lane>')
    offset = '<laneOffset s="0" a="0.5" b="0" c="0" d="0"/>'
    path = tmp_path / "shoulder.xodr"
    path.write_text(_road('<geometry s="0" x="0" y="0" hdg="1.0" length="50"><line/>'
                          '</geometry>', lanes, offset))
    track = load_track(path)
    assert track.name == "shoulder road r1 lane -2"
    t = 0.5 - 1.0 - 1.5  # lane offset, the shoulder, half the lane
    assert track.origin == pytest.approx((-t * math.sin(1.0), t * math.cos(1.0), 1.0))
    assert track.lane_width == 3.0
    assert load_track(f"{path}#lane=-1").lane_width == 1.0
    # One object per file, road and lane, however they are written.
    assert load_track(str(path), lane=-2) is load_track(f"{path}#lane=-2")


def test_namespaced_file_reads_alike(tmp_path):
    """OpenDRIVE 1.8 files may declare the ASAM namespace on the root element."""
    text = _road('<geometry s="0" x="0" y="0" hdg="0" length="60"><arc curvature="0.01"/>'
                 '</geometry>')
    plain, spaced = tmp_path / "plain.xodr", tmp_path / "spaced.xodr"
    plain.write_text(text)
    spaced.write_text(text.replace("<OpenDRIVE>", '<OpenDRIVE xmlns="http://code.asam.net/'
                                   'simulation/standard/opendrive_schema">'))
    a, b = load_opendrive(plain), load_opendrive(spaced)
    assert a.length == b.length == pytest.approx(60 * (1 + 1.75 * 0.01))
    assert a.segments == b.segments and a.origin == b.origin


@pytest.mark.parametrize("geometry,lanes,match", [
    ('<geometry s="0" x="0" y="0" hdg="0" length="50"><arc curvature="0.5"/></geometry>',
     "", "a radius under 5 m"),
    ('<geometry s="0" x="0" y="0" hdg="0" length="50"><clothoid/></geometry>', "",
     "expected one of line, arc, spiral, poly3, paramPoly3, found clothoid"),
    ('<geometry s="0" x="0" y="0" hdg="0" length="50"><line/></geometry>',
     '<lane id="-1" type="driving"><border sOffset="0" a="3" b="0" c="0" d="0"/></lane>',
     "<border> records instead of <width>"),
    ('<geometry s="0" x="0" y="0" hdg="0" length="50"><line/></geometry>',
     '<lane id="-1" type="sidewalk"><width sOffset="0" a="2" b="0" c="0" d="0"/></lane>',
     "no driving lane right of the reference line \\(right lanes: -1 \\(sidewalk\\)\\)"),
    ('<geometry s="0" x="0" y="0" hdg="0" length="50"><arc curvature="x"/></geometry>', "",
     "curvature='x' is not a number"),
])
def test_refused_records(tmp_path, geometry, lanes, match):
    path = tmp_path / "road.xodr"
    path.write_text(_road(geometry, lanes))
    with pytest.raises(TrackError, match=match):
        load_opendrive(path)


def test_plan_view_gap_is_reported(tmp_path):
    path = tmp_path / "gap.xodr"
    path.write_text(_road('<geometry s="0" x="0" y="0" hdg="0" length="50"><line/></geometry>'
                          '<geometry s="50" x="50" y="0.4" hdg="0" length="50"><line/>'
                          '</geometry>'))
    with pytest.warns(UserWarning, match="the planView jumps 0.4 m and 0 rad at s = 50 m"):
        track = load_opendrive(path)
    assert track.length == pytest.approx(100.0)  # the curvature is followed, not the jump


@pytest.mark.parametrize("spec,match", [
    ("curves.xodr#lane=-9", "no lane -9"),
    ("curves.xodr#lane=0", "lane 0 is the reference line"),
    ("curves.xodr#road=7", "no road '7' \\(roads: 1\\)"),
    ("curves.xodr#lane=x", "a lane is a whole number"),
    ("curves.xodr#speed=3", "expected ROAD.xodr#road=ID:lane=N"),
])
def test_unknown_road_or_lane(spec, match):
    with pytest.raises(TrackError, match=match):
        load_track(str(DATA / spec))


def test_road_and_lane_given_twice_must_agree():
    assert opendrive_spec("a.xodr#lane=-1", road_id="2") == "a.xodr#road=2:lane=-1"
    with pytest.raises(TrackError, match="names lane -1, and -2"):
        load_track(str(DATA / "curves.xodr#lane=-1"), lane=-2)
    with pytest.raises(TrackError, match="OpenDRIVE"):
        load_track("meander", lane=-1)


# -- the command line -------------------------------------------------------------------------
def test_simulate_drives_the_lane_to_its_end(capsys, tmp_path):
    """The default driver on curves.xodr's first right-hand driving lane at 50 km/h."""
    path = DATA / "curves.xodr"
    log_path = tmp_path / "log.csv"
    code, out, _ = _run(capsys, "simulate", "--track", path, "--speed-kmh", 50, "--json",
                        "--out", log_path)
    assert code == 0
    summary = json.loads(out)
    assert summary["track"] == "curves road 1 lane -1"
    assert summary["completed"] is True
    assert summary["lane_exit_s"] == 0.0  # kept the lane all the way
    from mpc_share.logs import read_log

    log = read_log(log_path)
    end, _, _ = _integrate(_records(path))
    ex, ey = _offset(end[0], end[1], end[2], -3.07 / 2)
    assert math.hypot(log["x"][-1] - ex, log["y"][-1] - ey) < 3.0


def test_simulate_at_the_defaults_judges_the_lane_by_the_files_width(capsys, tmp_path):
    """At the command's defaults (the road's speed, 56–60 km/h) on curves.xodr: the lane
    exit is measured against the file's 3.07 m lane (less the vehicle's width), the car
    ends at the lane's end; entering its first bend it cuts 4 mm past the margin."""
    from mpc_share.logs import read_log
    from mpc_share.params import load_vehicle

    path = DATA / "curves.xodr"
    log_path = tmp_path / "log.csv"
    code, out, _ = _run(capsys, "simulate", "--track", path, "--json", "--out", log_path)
    assert code == 0
    summary = json.loads(out)
    log = read_log(log_path)
    margin = 0.5 * (3.07 - load_vehicle().width)
    step = np.diff(log["t"], append=2 * log["t"][-1] - log["t"][-2])
    assert summary["lane_exit_s"] == pytest.approx(float(np.sum(step[np.abs(log["y_cg"])
                                                                       > margin])), abs=1e-9)
    # The curves' largest offset leaves the file's lane but not a 3.5 m one: the width
    # judged is the file's.
    assert margin < np.max(np.abs(log["y_cg"])) < 0.5 * (3.5 - load_vehicle().width)
    end, _, _ = _integrate(_records(path))
    ex, ey = _offset(end[0], end[1], end[2], -3.07 / 2)
    assert math.hypot(log["x"][-1] - ex, log["y"][-1] - ey) < 3.0


# esmini's sample roads with spirals and arcs: (file, lane -1's offset from the reference
# line in m, the speed the command reports).
SAMPLE_ROADS = [("curves.xodr", -3.07 / 2, "56–60 km/h"), ("velodrome.xodr", -1.5, "60 km/h"),
                ("tunnels.xodr", -1.5, "40–60 km/h")]


@pytest.fixture(scope="module")
def default_runs(tmp_path_factory):
    """``mpc-share simulate --track ROAD.xodr`` with nothing else, on each sample road:
    ``{file: log}``."""
    from mpc_share.logs import read_log

    folder = tmp_path_factory.mktemp("default_runs")
    runs = {}
    for name, _, _ in SAMPLE_ROADS:
        log_path = folder / f"{name}.csv"
        code = main(["simulate", "--track", str(DATA / name), "--json", "--out",
                     str(log_path)])
        assert code == 0
        runs[name] = log_path
    return {name: read_log(path) for name, path in runs.items()}


@pytest.mark.parametrize("name,offset,speed", SAMPLE_ROADS)
def test_the_defaults_drive_each_sample_road_to_the_lanes_end(default_runs, name, offset,
                                                               speed):
    from mpc_share.sim import default_speed, speed_text

    log = default_runs[name]
    track = load_track(DATA / name)
    assert speed_text(default_speed(track)) == speed
    assert log["s"][-1] > track.length - 1.5  # the run went on to its end (1 m before)
    # Its last position against the lane's end integrated here from the file.
    end, _, _ = _integrate(_records(DATA / name))
    ex, ey = _offset(end[0], end[1], end[2], offset)
    assert math.hypot(log["x"][-1] - ex, log["y"][-1] - ey) < 3.0


CUT_BY_THE_DRIVER = pytest.mark.xfail(
    strict=True, reason="entering these bends the paper's default driver cuts in by the "
    "whole margin of a 1.8 m car in a 3.0–3.07 m lane, 0.600–0.635 m, at 60 km/h and by "
    "0.53–0.55 m still at 30 km/h: only 1.0 m/s² across keeps it inside (docs/tracks.md)")


@pytest.mark.parametrize("name", [
    pytest.param("curves.xodr", marks=CUT_BY_THE_DRIVER),
    pytest.param("velodrome.xodr", marks=CUT_BY_THE_DRIVER),
    "tunnels.xodr",  # 50 m bends, kept at the road's speed (40 km/h), not at 60 km/h
])
def test_the_defaults_keep_each_sample_roads_lane(default_runs, name):
    from mpc_share.params import load_vehicle

    log = default_runs[name]
    margin = 0.5 * (load_track(DATA / name).lane_width - load_vehicle().width)
    assert np.max(np.abs(log["y_cg"])) <= margin


@pytest.mark.parametrize("content,match", [
    ("this is not XML", "not an OpenDRIVE file \\(XML error"),
    ("<OpenDRIVE><header revMajor='1' revMinor='6'/><road id='4' length='5'><lanes>"
     "<laneSection s='0'/></lanes></road></OpenDRIVE>", "road '4' has no planView"),
    ("<Scenario/>", "root element <Scenario>"),
    ("<OpenDRIVE><header revMajor='1' revMinor='6'/></OpenDRIVE>", "has no <road>"),
])
def test_bad_files_exit_2_with_one_line(capsys, tmp_path, content, match):
    import re

    path = tmp_path / "bad.xodr"
    path.write_text(content)
    out_path = tmp_path / "log.csv"
    code, out, err = _run(capsys, "simulate", "--track", path, "--out", out_path)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and re.search(match, err), err
    assert "Traceback" not in err and not out_path.exists()


@pytest.mark.parametrize("args,match", [
    (["--road-id", "9"], "no road '9'"),
    (["--lane", "-7"], "no lane -7"),
])
def test_unknown_road_or_lane_exit_2(capsys, args, match):
    code, _, err = _run(capsys, "simulate", "--track", DATA / "velodrome.xodr", *args)
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1


def test_compare_on_an_opendrive_lane(capsys):
    code, out, _ = _run(capsys, "compare", "--tracks", DATA / "velodrome.xodr", "--lane",
                        -2, "--scenarios", "nominal", "--modes", "none", "--json")
    assert code == 0
    scenario = json.loads(out)["scenarios"][0]
    assert scenario["track"] == f"{DATA / 'velodrome.xodr'}#lane=-2"
    # paper:S1 cuts the bends of the 3 m lane by about 0.66 m but follows it round.
    metrics = scenario["results"]["none"]
    assert 0.3 < metrics["max_abs_y"] < 1.0


def test_sweep_plan_with_opendrive_tracks(capsys, tmp_path):
    import shutil

    import pandas as pd

    shutil.copy(DATA / "velodrome.xodr", tmp_path)
    (tmp_path / "plan.toml").write_text(
        'drivers = ["paper:S1"]\n'
        'tracks = ["velodrome.xodr", {file = "velodrome.xodr", road_id = 1, lane = -3}]\n'
        'speeds_kmh = [60]\nduration = 5.0\n')
    code, _, err = _run(capsys, "sweep", tmp_path / "plan.toml", "--out", tmp_path / "out")
    assert code == 0, err
    table = pd.read_parquet(tmp_path / "out" / "sweep.parquet")
    assert list(table["track"]) == ["velodrome.xodr", "velodrome.xodr#road=1:lane=-3"]
    assert list(table["status"]) == ["ok", "ok"]
    # 5 s at 60 km/h on the first straight of either lane.
    assert np.all(table["max_abs_y"] < 0.1)


def _two_roads(contact: str) -> str:
    """Road A, 50 m east, then road B, a left arc of radius 100 m (40 m) entered at its
    ``contact`` end: laid so that either way it continues A's lane."""
    lane = ('<lane id="{id}" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/>'
            '</lane>')
    sides = (f'<left>{lane.format(id=1)}</left><center><lane id="0" type="none"/></center>'
             f'<right>{lane.format(id=-1)}</right>')
    road_a = ('<road id="A" length="50" junction="-1"><link><successor elementType="road" '
              f'elementId="B" contactPoint="{contact}"/></link><planView><geometry s="0" '
              'x="0" y="0" hdg="0" length="50"><line/></geometry></planView><lanes>'
              f'<laneSection s="0">{sides}</laneSection></lanes></road>')
    if contact == "start":
        geometry = '<geometry s="0" x="50" y="0" hdg="0" length="40"><arc curvature="0.01"/>'
    else:  # B runs from the arc's far end back to (50, 0), curving right
        x, y = 50 + 100 * math.sin(0.4), 100 * (1 - math.cos(0.4))
        geometry = (f'<geometry s="0" x="{x!r}" y="{y!r}" hdg="{0.4 + math.pi!r}" '
                    'length="40"><arc curvature="-0.01"/>')
    road_b = (f'<road id="B" length="40" junction="-1"><planView>{geometry}</geometry>'
              f'</planView><lanes><laneSection s="0">{sides}</laneSection></lanes></road>')
    return (f'<?xml version="1.0"?><OpenDRIVE><header revMajor="1" revMinor="8"/>{road_a}'
            f'{road_b}</OpenDRIVE>')


@pytest.mark.parametrize("contact", ["start", "end"])
def test_road_links_are_followed(tmp_path, contact):
    """The lane continues onto the successor road, driven backward (its lane 1) when the
    link meets the successor's end; the track is the same either way."""
    path = tmp_path / f"{contact}.xodr"
    path.write_text(_two_roads(contact))
    track = load_track(path)
    t = -1.75
    # 50 m straight, then 40 m of road arc at radius 100 m: the lane's radius 101.75 m.
    assert track.length == pytest.approx(50 + 40 * (1 - t * 0.01), abs=1e-6)
    assert track.markers["road_B"] == pytest.approx(50.0, abs=1e-9)
    x, y, h, k = (float(a) for a in track.evaluate(track.length))
    assert (x, y) == pytest.approx((50 + (100 - t) * math.sin(0.4),
                                    100 - (100 - t) * math.cos(0.4)), abs=1e-6)
    assert h == pytest.approx(0.4, abs=1e-9) and k == pytest.approx(1 / (100 - t), abs=1e-9)
    assert load_opendrive(path, follow_links=False).length == pytest.approx(50.0)


def test_markers_give_identification_ranges(tmp_path):
    from mpc_share.identification import resolve_range
    from mpc_share.params import load_driver, load_vehicle
    from mpc_share.sim import simulate

    path = tmp_path / "two.xodr"
    path.write_text(_two_roads("start"))
    track = load_track(path)
    log = simulate(track, load_vehicle(), load_driver("paper:S1"), 10.0).log
    start, end = resolve_range("start:road_B", log, track, "--ident-range")
    # 10 m/s: road B starts 50 m in.
    assert start == 0.0 and end == pytest.approx(5.0, abs=0.05)
