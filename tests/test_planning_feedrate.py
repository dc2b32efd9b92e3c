"""The feed tables' range minimum (``RangeMin``): every range, short, long and to the end."""

from __future__ import annotations

import pickle

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.planning.feedrate import RangeMin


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
