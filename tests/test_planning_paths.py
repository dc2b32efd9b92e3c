"""CP path geometry: lines, circles, NURBS, orientation, blends, and refused input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline
from scipy.spatial.transform import Rotation, Slerp

from agebot_core.errors import PlanningError
from agebot_core.params import DEFAULT_PARAMS
from agebot_core.planning.blend import CompositePath
from agebot_core.planning.paths import (
    circle_by_centre,
    circle_through,
    clamped_uniform_knots,
    line_path,
    nurbs_path,
    tcp_position,
    validate_nurbs,
)
from agebot_core.planning.program import Circ, Dwell, IoEvent, Lin, Nurbs, Ptp

X0 = np.array([-1.2, 0.8, 2.0, math.pi / 2, 0.05, -0.05, 0.1])

coord = st.floats(-0.3, 0.3)


def _x(dx: float, dy: float, dz: float, ori: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
       ) -> np.ndarray:
    return X0 + np.array([dx, dy, dz, *ori])


@settings(max_examples=30, deadline=None)
@given(coord, coord, coord)
def test_line_is_straight_and_arc_length_parametrized(dx: float, dy: float, dz: float) -> None:
    x1 = _x(dx, dy, dz + 0.4, (0.1, 0.05, 0.0, -0.1))
    path = line_path(X0, x1)
    s = np.linspace(0.0, path.length, 101)
    pts = path.tcp(s)
    d = x1[:3] - X0[:3]
    off = np.cross(pts - X0[:3], d / np.linalg.norm(d))
    assert np.abs(off).max() < 1e-12
    assert np.allclose(np.linalg.norm(pts - X0[:3], axis=1), s * path.tcp_length / path.length,
                       atol=1e-12)
    ends = path.evaluate(np.array([0.0, path.length]))
    assert np.array_equal(ends[0], X0) and np.array_equal(ends[1], x1)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.05, 0.4), st.floats(0.3, 5.5), st.floats(-0.9, 0.9))
def test_circle_through_via_point(radius: float, turn: float, tilt: float) -> None:
    centre = X0[:3] + np.array([radius, 0.0, 0.0])
    axis = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    rot = Rotation.from_rotvec(axis * turn)
    start = X0[:3] - centre
    # the start must lie in the plane normal to the axis
    start = start - np.dot(start, axis) * axis
    p0 = centre + start
    x0 = np.concatenate([p0, X0[3:]])
    via = centre + Rotation.from_rotvec(axis * 0.5 * turn).apply(start)
    end = centre + rot.apply(start)
    x1 = np.concatenate([end, X0[3:] + np.array([0.0, 0.1, 0.0, 0.0])])
    arc = circle_through(x0, via, x1)
    assert arc.radius == pytest.approx(np.linalg.norm(start), rel=1e-9)
    assert abs(arc.sweep) == pytest.approx(turn, rel=1e-9)
    s = np.linspace(0, arc.length, 200)
    pts = arc.tcp(s)
    assert np.abs(np.linalg.norm(pts - centre, axis=1) - arc.radius).max() < 1e-9
    assert np.abs((pts - centre) @ axis).max() < 1e-9
    # the via point is on the arc between start and end
    dist = np.linalg.norm(arc.tcp(np.linspace(0, arc.length, 20001)) - via, axis=1)
    assert dist.min() < 1e-4
    assert np.allclose(arc.evaluate(np.array([arc.length]))[0], x1, atol=1e-12)


def test_circle_by_centre_and_angle() -> None:
    centre = X0[:3] + np.array([0.2, 0.0, 0.0])
    arc = circle_by_centre(X0, centre, math.pi / 2)  # about +y
    end = arc.tcp(np.array([arc.length]))[0]
    expected = centre + Rotation.from_rotvec([0.0, math.pi / 2, 0.0]).apply(X0[:3] - centre)
    assert np.allclose(end, expected, atol=1e-12)
    assert arc.tcp_length == pytest.approx(0.2 * math.pi / 2)
    with pytest.raises(PlanningError, match=r"off the plane"):
        circle_by_centre(X0, centre + np.array([0.0, 0.01, 0.0]), 1.0)
    with pytest.raises(PlanningError, match=r"angle = 0 deg"):
        circle_by_centre(X0, centre, 0.0)


def test_circle_through_collinear_points_is_refused() -> None:
    x1 = _x(0.0, 0.0, 0.4)
    with pytest.raises(PlanningError, match=r"via = \(-1200\.000, 800\.000, 2200\.000\) mm is "
                                            r"collinear"):
        circle_through(X0, np.array([-1.2, 0.8, 2.2]), x1)
    with pytest.raises(PlanningError, match=r"via = .* collinear"):
        circle_through(X0, X0[:3], x1)  # coincides with the start


def test_rational_nurbs_is_an_exact_circle() -> None:
    # quarter circle of radius 0.2 as a rational quadratic B-spline
    r = 0.2
    c = X0[:3] + np.array([0.0, 0.0, r])
    pts = np.array([X0[:3], X0[:3] + np.array([r, 0.0, 0.0]), c + np.array([r, 0.0, 0.0])])
    w = np.array([1.0, math.sqrt(0.5), 1.0])
    path = nurbs_path(X0, pts, w, np.array([0, 0, 0, 1, 1, 1.0]), degree=2)
    assert path.tcp_length == pytest.approx(r * math.pi / 2, rel=1e-12)
    s = np.linspace(0, path.length, 500)
    pts_s = path.tcp(s)
    assert np.abs(np.linalg.norm(pts_s - c, axis=1) - r).max() < 1e-12
    # arc length parametrization: equal steps of s give equal chords
    chords = np.linalg.norm(np.diff(pts_s, axis=0), axis=1)
    assert np.ptp(chords) < 1e-12


def test_nurbs_matches_scipy_bspline_when_weights_are_one() -> None:
    rng = np.random.default_rng(3)
    pts = X0[:3] + np.cumsum(rng.uniform(-0.05, 0.1, (7, 3)), axis=0)
    pts[0] = X0[:3]
    path = nurbs_path(X0, pts, degree=3)
    ref = BSpline(clamped_uniform_knots(7, 3), pts, 3)
    u = np.linspace(0, 1, 50)
    assert np.allclose(path.curve(u), ref(u), atol=1e-14)
    # parameter_at inverts the arc length
    sig = np.linspace(0, path.tcp_length, 40)
    assert np.allclose(path.arc_length(path.parameter_at(sig)), sig, atol=1e-11)


def test_nurbs_corners_are_found() -> None:
    pts = X0[:3] + np.array([[0.0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0.1]])
    poly = nurbs_path(X0, pts, degree=1)
    assert len(poly.corner_lengths()) == 2
    smooth = nurbs_path(X0, pts, degree=3)
    assert smooth.corner_lengths() == []


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"knots": (0, 0, 0, 0, 1, 1, 1)}, r"knots has 7 values; 4 control points of degree 3 need 8"),
    ({"weights": (1.0, -2.0, 1.0, 1.0)}, r"weights\[1\] = -2\.0 must be > 0"),
    ({"weights": (1.0, 0.0, 1.0, 1.0)}, r"weights\[1\] = 0\.0 must be > 0"),
    ({"weights": (1.0, 1.0)}, r"weights has 2 values for 4 control points"),
    ({"knots": (0, 0, 0, 0, 1, 0.5, 1, 1)}, r"knots\[5\] = 0\.5 is below knots\[4\] = 1\.0"),
    ({"knots": (0, 0, 0, 0.2, 0.8, 1, 1, 1)}, r"must be clamped"),
    ({"degree": 0}, r"degree = 0 must be an integer >= 1"),
])
def test_bad_nurbs_data_is_refused(kwargs: dict, message: str) -> None:
    pts = ((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.1, 0.1, 0.0), (0.0, 0.1, 0.1))
    with pytest.raises(PlanningError, match=message):
        Nurbs(pts, **kwargs)
    with pytest.raises(PlanningError, match=message):
        validate_nurbs(np.array(pts), kwargs.get("weights"), kwargs.get("knots"),
                       kwargs.get("degree", 3))


def test_nurbs_with_knots_must_start_at_the_robot() -> None:
    pts = X0[:3] + np.array([[0.01, 0, 0], [0.1, 0, 0], [0.2, 0.1, 0]])
    with pytest.raises(PlanningError, match=r"control_points\[0\] = .* is 10\.000 mm from the "
                                            r"start"):
        nurbs_path(X0, pts, knots=np.array([0, 0, 0, 1, 1, 1.0]), degree=2)


@pytest.mark.parametrize(("make", "message"), [
    (lambda: Lin(tuple(X0), speed=0.0), r"speed = 0 mm/s must be > 0"),
    (lambda: Lin(tuple(X0), speed=-0.1), r"speed = -100 mm/s must be > 0"),
    (lambda: Ptp(tuple(X0), speed=0.0), r"speed = 0.0 must be in \(0, 1\]"),
    (lambda: Ptp(tuple(X0), speed=1.5), r"speed = 1.5 must be in \(0, 1\]"),
    (lambda: Lin(tuple(X0), blend=-0.01), r"blend = -10 mm must be >= 0"),
    (lambda: Lin((1.0, 2.0)), r"target has 2 values, expected 7"),
    (lambda: Lin((*X0[:6], math.nan)), r"target\[6\] = nan is not a finite number"),
    (lambda: Lin(tuple(X0), frame="PCS"), r"frame = 'PCS' needs a pcs frame"),
    (lambda: Ptp(tuple(X0), frame="XYZ"), r"frame = 'XYZ' must be one of ACS, MCS, PCS"),
    (lambda: Circ(target=tuple(X0)), r"a circle needs via and target, or centre and angle"),
    (lambda: Dwell(-1.0), r"duration = -1.0 s must be a finite number >= 0"),
    (lambda: IoEvent(""), r"name = '' must be a non-empty string"),
])
def test_segments_refuse_bad_fields(make: object, message: str) -> None:
    with pytest.raises(PlanningError, match=message):
        make()  # type: ignore[operator]


def test_orientation_is_slerped_and_phi_linear() -> None:
    x1 = _x(0.0, 0.0, 0.5, (0.3, 0.2, -0.15, 0.25))
    path = line_path(X0, x1)
    f = np.linspace(0, 1, 11)
    got = path.evaluate(f * path.length)
    ref = Slerp([0, 1], Rotation.from_euler("XYZ", [X0[4:], x1[4:]]))(f)
    assert np.allclose(Rotation.from_euler("XYZ", got[:, 4:]).as_matrix(), ref.as_matrix(),
                       atol=1e-12)
    assert np.allclose(got[:, 3], X0[3] + f * (x1[3] - X0[3]), atol=1e-15)


def test_pure_reorientation_has_a_parameter_length() -> None:
    x1 = X0 + np.array([0, 0, 0, 0, 0.2, 0, 0])
    path = line_path(X0, x1)
    assert path.tcp_length == 0.0
    assert path.length == pytest.approx(0.1 * 0.2)
    with pytest.raises(PlanningError, match=r"the line has no length"):
        line_path(X0, X0)


def test_tool_offset_moves_the_tcp_on_the_geometry() -> None:
    p = DEFAULT_PARAMS.with_tool((0.0, 0.0, 0.15, 0.0, 0.0, 0.0))
    x1 = X0 + np.array([0.0, 0.0, 0.3, 0.0, 0.2, 0.0, 0.0])
    path = line_path(X0, x1, p)
    s = np.linspace(0, path.length, 21)
    tcp = tcp_position(path.evaluate(s), p)
    a, b = tcp_position(X0, p), tcp_position(x1, p)
    d = (b - a) / np.linalg.norm(b - a)
    assert np.abs(np.cross(tcp - a, d)).max() < 1e-12
    # and the wrist centre is not on that line (the wrist turns)
    assert np.abs(np.cross(path.evaluate(s)[:, :3] - X0[:3], d)).max() > 1e-3


def test_blend_is_curvature_continuous_and_inside_the_zone() -> None:
    xa = _x(0.0, 0.0, 0.3)
    xb = _x(0.3, 0.0, 0.3)
    zone = 0.05
    path = CompositePath([line_path(X0, xa), line_path(xa, xb)], [zone], [0, 1], [0.5, 0.5])
    s = np.linspace(0, path.length, 20001)
    _, tcp = path.evaluate(s)
    # closest approach to the programmed corner: inside the zone (and not at it)
    dist = np.linalg.norm(tcp - xa[:3], axis=1)
    assert 0.005 < dist.min() < 0.5 * zone
    h = s[1] - s[0]
    d1 = np.gradient(tcp, h, axis=0)
    d2 = np.gradient(d1, h, axis=0)
    # no jump in the second derivative (curvature) anywhere (d2 changes by d3 * h only)
    assert np.abs(np.diff(d2, axis=0)).max() < 0.5  # a curvature jump here would be ~25
    # the blend leaves the first line exactly zone before the corner
    it = path.items[1]
    assert it.next_piece is not None
    start = path.evaluate(np.array([it.start]))[1][0]
    assert np.linalg.norm(start - xa[:3]) == pytest.approx(zone, rel=1e-9)
