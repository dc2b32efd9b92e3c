"""Real-time jitter buffer: arrival-anchored and timestamped streams, late and missing samples."""

from __future__ import annotations

import numpy as np
import pytest

from server.bus.codecs import SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC, SetpointFrame
from server.drives.playout import MAX_AHEAD, Playout


def frame(first: int, n: int, t_ns: int = 0, flags: int = 0) -> SetpointFrame:
    samples = np.zeros((n, 3))
    samples[:, 0] = np.arange(first, first + n)  # the position tells the index
    return SetpointFrame(0, first, t_ns, samples, flags)


def test_arrival_anchored_stream() -> None:
    p = Playout(delay=4, idle_after=5)
    p.put(frame(100, 4), clock=10)  # arrives at tick 10: index 100 plays at tick 14
    values, present = p.take(4, 10)
    assert not present.any()
    values, present = p.take(4, 14)
    assert present.all() and list(values[:, 0]) == [100, 101, 102, 103]
    assert p.last_index == 103
    p.put(frame(104, 8), clock=18)  # overlapping copies replace, later ones wait
    p.put(frame(106, 4), clock=18)
    values, present = p.take(8, 18)
    assert present.all() and list(values[:, 0]) == list(range(104, 112))
    p.put(frame(110, 4), clock=26)  # 110, 111 are past their ticks: late
    assert p.late == 2
    values, present = p.take(2, 26)
    assert list(values[:, 0]) == [112, 113]


def test_a_stream_that_stops_is_forgotten_and_the_next_one_anchors_anew() -> None:
    p = Playout(delay=2, idle_after=3)
    p.put(frame(0, 2), clock=0)
    p.take(4, 0)
    _, present = p.take(3, 4)  # three missing ticks: over
    assert not present.any() and p.offset is None
    p.put(frame(5000, 2), clock=100)  # a restarted controller with another numbering
    values, present = p.take(4, 100)
    assert list(present) == [False, False, True, True]
    assert list(values[2:, 0]) == [5000, 5001]


def test_timestamped_frames_play_at_their_due_time() -> None:
    t0 = 1_000_000_000
    p = Playout(delay=4, idle_after=5, t0_ns=t0)
    lead = 8
    # a controller whose sample k is due at t0 + 0.3 ms + k x 0.5 ms, sent 8 samples ahead
    due = t0 + 300_000
    p.put(frame(0, 4, due, SETPOINT_MONOTONIC), clock=0)
    values, present = p.take(1, 0)
    assert not present.any()  # due at 0.3 ms: the first tick at or after it is tick 1
    values, present = p.take(4, 1)
    assert present.all() and list(values[:, 0]) == [0, 1, 2, 3]
    # a late wake-up of the controller (6 ms) is absorbed by its look-ahead
    p.put(frame(4 + lead, 4, due + (4 + lead) * SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC),
          clock=5)
    p.put(frame(4, 8, due + 4 * SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC), clock=5)
    values, present = p.take(12, 5)
    assert present.all() and list(values[:, 0]) == list(range(4, 16))
    # a restarted controller: new indices, its own times, no re-anchoring needed
    p.put(frame(0, 2, t0 + 40 * SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC), clock=17)
    values, present = p.take(25, 17)
    assert list(np.flatnonzero(present)) == [23, 24] and p.last_index == 1
    assert p.late == 0


def test_too_far_ahead_and_bad_arguments() -> None:
    p = Playout(delay=0, idle_after=5, t0_ns=0)
    p.put(frame(0, 1, (MAX_AHEAD + 10) * SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC), clock=0)
    assert p.refused == 1
    with pytest.raises(ValueError, match="delay = -1 must be >= 0"):
        Playout(delay=-1, idle_after=5)


def test_values_and_frames_fill_the_buffer_alike() -> None:
    a, b = Playout(delay=2, idle_after=5), Playout(delay=2, idle_after=5)
    for first, n, clock in ((0, 8, 0), (8, 8, 4), (14, 4, 8), (40, 2, 12)):
        f = frame(first, n)
        a.put(f, clock)
        b.put_values(f.first_sample, f.t_ns, f.flags, tuple(f.samples.ravel()), clock)
    values, present = b.take_values(16, 2)
    assert present is None and list(values[:, 0]) == list(range(16))  # complete: no flags
    ref, ref_present = a.take(16, 2)
    assert ref_present.all() and np.array_equal(values, ref)
    values, present = b.take_values(30, 18)  # 16, 17, five missing: over, 40, 41 forgotten
    ref, ref_present = a.take(30, 18)
    assert present is not None and np.array_equal(present, ref_present)
    assert np.array_equal(values, ref) and list(np.flatnonzero(present)) == [0, 1]
    assert b.offset is None and (a.last_index, a.late) == (b.last_index, b.late)
