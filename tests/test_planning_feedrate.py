"""The feed tables: their range minimum (``RangeMin``: every range, short, long and to the
end) and their speed limit U(s) (closed form and bisection)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.kinematics import elbow_of, inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS
from agebot_core.planning import feedrate
from agebot_core.planning.blend import CompositePath
from agebot_core.planning.feedrate import RangeMin, build_table, cubic_root
from agebot_core.planning.paths import nurbs_path


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=700), st.data())
def test_range_min_is_the_minimum_of_every_range(values: list[float], data: st.DataObject
                                                 ) -> None:
    v = np.array(values)
    rm = RangeMin(v)
    n = v.size
    pairs = [tuple(sorted(data.draw(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)))))
             for _ in range(40)]
    pairs += [(0, n - 1), (n - 1, n - 1), (max(n - 40, 0), n - 1), (0, min(33, n - 1))]
    i = np.array([p[0] for p in pairs])
    j = np.array([p[1] for p in pairs])
    want = np.array([v[a:b + 1].min() for a, b in pairs])
    assert np.array_equal(rm.query(i, j), want)
    assert [rm.query1(int(a), int(b)) for a, b in pairs] == want.tolist()
    again = pickle.loads(pickle.dumps(rm))
    assert [again.query1(int(a), int(b)) for a, b in pairs] == want.tolist()


def test_range_min_keeps_about_seven_floats_a_value() -> None:
    """A plain sparse table kept log2(n) floats a value (17 for a 55k-node table)."""
    rm = RangeMin(np.random.default_rng(3).normal(size=55_000))
    floats = sum(a.size for a in (*rm.fine, *rm.coarse, rm.suffix))
    assert floats <= 7.5 * 55_000
    exhaustive = RangeMin(np.arange(100.0)[::-1])
    assert all(exhaustive.query1(a, b) == 99.0 - b for a in range(100) for b in range(a, 100))


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.just(0.0), st.floats(1e-90, 1e6)),
       st.one_of(st.just(0.0), st.floats(1e-100, 1e9)))
def test_cubic_root_solves_its_cubic(p3: float, q: float) -> None:
    x = float(cubic_root(np.array(p3), np.array(q)))
    assert x >= 0.0
    assert abs(x**3 + 3.0 * p3 * x - q) <= 1e-12 * max(q, x**3, 3.0 * p3 * x, 1e-300)


def _nurbs_block() -> CompositePath:
    """The benchmark's tight 3D NURBS (``bench/planning.py``) at 1 m/s."""
    x0 = np.array([-1.2, 0.8, 2.0, math.pi / 2, 0.0, 0.0, 0.0])
    pts = np.array([(-1.1, 0.95, 2.15), (-0.9, 0.85, 2.2), (-1.05, 0.7, 2.35),
                    (-1.25, 0.9, 2.4), (-1.1, 1.05, 2.6), (-0.9, 0.9, 2.55), (-1.0, 0.75, 2.8)])
    piece = nurbs_path(x0, pts, np.array([1, 1.5, 1, 2, 1, 1.5, 1.0]), degree=3,
                       end_orientation=np.array([math.pi / 2, 0.1, 0.1, -0.2]))
    return CompositePath([piece], [], [0], [1.0])


def test_the_speed_limit_in_closed_form_is_the_bisections(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """U(s) comes in closed form and is checked against the limits it stands for; where the
    check fails, a bisection finds it. With the closed form broken (infinite roots: every
    node fails where the jerk binds) the bisection gives the same U within 1e-8."""
    path = _nurbs_block()
    elbow = elbow_of(inverse_kinematics(np.array([-1.2, 0.8, 2.0, math.pi / 2, 0, 0, 0])))
    closed = build_table(path, DEFAULT_PARAMS, elbow)
    monkeypatch.setattr(feedrate, "cubic_root", lambda p3, q: np.full(np.shape(q), np.inf))
    bisected = build_table(path, DEFAULT_PARAMS, elbow)
    assert closed.vel_lim.shape == bisected.vel_lim.shape
    assert np.abs(closed.vel_lim / bisected.vel_lim - 1.0).max() <= 1e-8
    # the curvature holds the speed under the programmed 1 m/s (the limits bind)
    assert closed.vel_lim.min() < 0.6 * closed.vel_lim.max()


def _envelope(u: np.ndarray, acc: np.ndarray, jerk: np.ndarray, ds: float) -> np.ndarray:
    """B of one speed level, stopping at the end."""
    return feedrate.level_brake_envelope([(u, acc, jerk)], [RangeMin(acc)], [RangeMin(jerk)],
                                         (1.0,), ds, 0.0)


def _dip(n1: int = 1001, c: int = 700) -> tuple[np.ndarray, int]:
    u = np.full(n1, 1.0)
    u[c] = 0.3
    return u, c


def test_the_brake_envelope_keeps_under_the_exact_brake_with_constant_limits() -> None:
    # with the same limits everywhere the fastest brake is in closed form: B stays under it
    # (every brake it promises exists) and within 3 % of it; the end brake is exact
    ds, u, (a_max, j_max) = 1e-3, _dip()[0], (2.0, 20.0)
    c = _dip()[1]
    b = _envelope(u, np.full(u.size, a_max), np.full(u.size, j_max), ds)
    before = np.minimum(feedrate.speed_for_distance((c - np.arange(c)) * ds, 0.3, a_max,
                                                    j_max), 1.0)
    assert np.all(b[:c] <= before * (1.0 + 1e-12))
    assert np.all(b[:c] >= 0.97 * before)
    assert b[c] <= 0.3
    after = np.arange(c + 1, u.size - 1)
    end = np.minimum(feedrate.speed_for_distance((u.size - 1 - after) * ds, 0.0, a_max, j_max),
                     1.0)
    np.testing.assert_allclose(b[after], end, rtol=1e-8)
    assert b[-1] == 0.0


def test_low_limits_at_a_corner_hold_only_the_part_of_a_brake_in_it() -> None:
    # a corner whose own limits are low (the axes' y''' v^3 takes most of the jerk there):
    # a brake towards it keeps the high limits until it gets there, so 200 mm before it B is
    # well above a brake with the corner's limits all the way (a constant-limit envelope)
    ds, (u, c) = 1e-3, _dip()
    acc, jerk = np.full(u.size, 2.0), np.full(u.size, 20.0)
    acc[c - 30:c + 5], jerk[c - 30:c + 5] = 0.6, 4.0
    b = _envelope(u, acc, jerk, ds)
    low_all_the_way = float(feedrate.speed_for_distance(0.2, 0.3, 0.6, 4.0))
    high_all_the_way = float(feedrate.speed_for_distance(0.2, 0.3, 2.0, 20.0))
    assert 1.3 * low_all_the_way < b[c - 200] < high_all_the_way
    assert b[c] <= 0.3
