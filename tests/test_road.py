"""Track geometry against closed forms: arcs, clothoids (quadrature), tangent point."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from mpc_share.road import Segment, Track, TrackError, load_track, tangent_angle_on_circle


def test_arc_positions_closed_form():
    R = 80.0
    track = Track("arc", (Segment("arc", 300, 1 / R, 1 / R),))
    s = np.array([0, 10, 100, 250.0])
    x, y, h, k = track.evaluate(s)
    np.testing.assert_allclose(x, R * np.sin(s / R), atol=1e-9)
    np.testing.assert_allclose(y, R * (1 - np.cos(s / R)), atol=1e-9)
    np.testing.assert_allclose(h, s / R, atol=1e-12)
    right = Track("arc", (Segment("arc", 300, -1 / R, -1 / R),))
    assert right.evaluate([100.0])[1][0] == pytest.approx(-R * (1 - math.cos(100 / R)))


@pytest.mark.parametrize("k0,k1", [(0.0, 0.02), (0.01, -0.015), (-0.005, 0.0)])
def test_clothoid_positions_against_quadrature(k0, k1):
    L = 60.0
    track = Track("c", (Segment("straight", 20.0), Segment("clothoid", L, k0, k1)))
    c = (k1 - k0) / L
    for ds in (5.0, 30.0, 60.0):
        def heading(u):
            return k0 * u + 0.5 * c * u**2
        x_ref = 20.0 + quad(lambda u: math.cos(heading(u)), 0, ds, epsabs=1e-13)[0]
        y_ref = quad(lambda u: math.sin(heading(u)), 0, ds, epsabs=1e-13)[0]
        x, y, h, k = track.evaluate([20.0 + ds])
        assert x[0] == pytest.approx(x_ref, abs=1e-8)
        assert y[0] == pytest.approx(y_ref, abs=1e-8)
        assert k[0] == pytest.approx(k0 + c * ds, abs=1e-12)


def test_tangent_point_on_circle():
    R = 100.0
    track = Track("c", (Segment("arc", 600, 1 / R, 1 / R),), lane_width=3.5)
    for offset in (-0.5, 0.0, 0.6):
        inside_edge_radius = R - 1.75
        d = 1.75 - offset
        expected = tangent_angle_on_circle(inside_edge_radius, d)
        got = track.tangent_far_angle(np.array([50.0]), np.array([offset]))[0]
        assert got == pytest.approx(expected, abs=2e-4)
        assert expected == pytest.approx(math.sqrt(2 * d / inside_edge_radius), rel=0.02)
    right = Track("c", (Segment("arc", 600, -1 / R, -1 / R),), lane_width=3.5)
    assert right.tangent_far_angle(np.array([50.0]), np.array([0.0]))[0] == pytest.approx(
        -tangent_angle_on_circle(R - 1.75, 1.75), abs=2e-4)


def test_far_angle_zero_on_straight_and_continuous_at_bend_entry():
    track = Track("b", (Segment("straight", 200), Segment("clothoid", 40, 0, 1 / 80),
                        Segment("arc", 200, 1 / 80, 1 / 80)))
    assert track.tangent_far_angle(np.array([10.0, 50.0]), np.array([0.4, -0.3])) == \
        pytest.approx([0.0, 0.0], abs=1e-12)
    s = np.arange(100.0, 300.0, 0.25)
    angle = track.tangent_far_angle(s, np.zeros_like(s))
    assert np.max(np.abs(np.diff(angle))) < 0.01  # no jumps as the bend comes into view
    assert angle[-1] > 0.15


def test_projection_round_trip():
    track = load_track("meander")
    s = np.array([120.0, 640.0, 1333.0, 2200.0])
    x, y, h, _ = track.evaluate(s)
    offset = np.array([0.4, -0.7, 1.2, 0.0])
    px, py = x - offset * np.sin(h), y + offset * np.cos(h)
    s_back, off_back, psi = track.project(px, py, heading=h + 0.02)
    np.testing.assert_allclose(s_back, s, atol=1e-6)
    np.testing.assert_allclose(off_back, offset, atol=1e-6)
    np.testing.assert_allclose(psi, 0.02, atol=1e-9)


def test_builtin_tracks():
    meander = load_track("meander")
    assert 2400 <= meander.length <= 2600
    radii = [1 / abs(s.curvature_start) for s in meander.segments if s.kind == "arc"]
    assert min(radii) >= 55 and max(radii) <= 120
    assert meander.marker("P1") < meander.marker("P2") < meander.marker("P3")
    highway = load_track("highway")
    assert 1400 <= highway.length <= 1600


@pytest.mark.parametrize("body,match", [
    ('[[segment]]\nkind = "arc"\nlength = 10.0\n', r"segment 1 \(arc\): missing field 'radius'"),
    ('[[segment]]\nkind = "straight"\nlength = 10.0\n[[segment]]\nkind = "spiral"\nlength = 3\n',
     "segment 2: field 'kind'"),
    ('[[segment]]\nkind = "straight"\nlength = -5.0\n', "segment 1 .*'length' must be > 0"),
    ('[[segment]]\nkind = "clothoid"\nlength = 5.0\ncurvature_start = 0\ncurvature_end = 90\n',
     "segment 1 .*curvature_end"),
    ('[[segment]]\nkind = "straight"\nlength = 5.0\nwidth = 3\n', "unknown field.*width"),
    ('name = "x"\n', "at least one"),
    ('[[segment]]\nkind = "straight"\nlength = 5.0\n[markers]\nP1 = 50.0\n', "marker P1"),
    ('[[segment\n', "not valid TOML"),
])
def test_bad_track_files(tmp_path, body, match):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(TrackError, match=match):
        load_track(path)
    with pytest.raises(TrackError, match="unknown track"):
        load_track("nurburgring")


def test_segment_starts_and_first_bend():
    track = Track("t", (Segment("straight", 120.0), Segment("straight", 30.0),
                        Segment("arc", 50.0, 0.01, 0.01)))
    np.testing.assert_allclose(track.segment_starts, [0.0, 120.0, 150.0, 200.0])
    assert track.first_bend_start() == 150.0
    assert Track("s", (Segment("straight", 80.0),)).first_bend_start() == 80.0
