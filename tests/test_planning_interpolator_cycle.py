"""The interpolator's cycle shortcuts give the same setpoints as the plain computations."""

from __future__ import annotations

import gc
import math
import weakref

import numpy as np

from agebot_core.kinematics import inverse_kinematics, inverse_kinematics_codes
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import Circ, Interpolator, InterpStatus, Lin, Setpoint
from agebot_core.planning.feedrate import FeedrateGenerator, FeedStatus
from agebot_core.planning.interpolator import _cp_state, _CpBlock

DT = 0.0005
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])
PROGRAM = [Lin((-1.0, 0.85, 2.7, math.pi / 2, 0.1, 0.0, 0.1), speed=0.5, blend=0.03),
           Circ((-1.2, 0.85, 2.9, math.pi / 2, 0.0, 0.0, 0.0), via=(-0.95, 0.85, 2.85),
                speed=0.5)]


def _loaded(program: list) -> Interpolator:
    ip = Interpolator(P, DT, inverse_kinematics(X0))
    ip.load(program)
    return ip


def test_folded_cp_state_matches_the_table_and_the_chain_rule() -> None:
    ip = _loaded(PROGRAM)
    blk = ip._blocks[0]
    assert isinstance(blk, _CpBlock)
    tab = blk.table
    rng = np.random.default_rng(3)
    for s in [0.0, tab.length, *rng.uniform(0.0, tab.length, 200)]:
        v, a = rng.uniform(0.0, 1.0), rng.uniform(-4.0, 4.0)
        x, q, qd, qdd = _cp_state(tab, float(s), v, a)
        x_t, q_t, q1, q2 = tab.evaluate(float(s))
        np.testing.assert_allclose(x, x_t, rtol=0, atol=1e-13)
        np.testing.assert_allclose(q, q_t, rtol=0, atol=1e-13)
        np.testing.assert_allclose(qd, q1 * v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qdd, q2 * v * v + q1 * a, rtol=1e-11, atol=1e-9)


def test_cp_setpoints_are_the_ik_of_the_path_and_name_the_segment() -> None:
    ip = _loaded(PROGRAM)
    segments = set()
    while ip.busy:
        sp = ip.step()
        assert isinstance(sp, Setpoint) and sp.status in (InterpStatus.MOVING,
                                                          InterpStatus.IDLE)
        theta, code = inverse_kinematics_codes(ip.x, P, 1)
        assert int(code) == 0
        np.testing.assert_array_equal(sp.position, theta)
        segments.add(sp.segment)
    assert segments == {0, 1}
    # a block of one piece reports its segment without a look-up, the same one
    ip = _loaded([PROGRAM[1]])
    blk = ip._blocks[0]
    assert isinstance(blk, _CpBlock) and blk.fixed_segment == 0
    assert blk.path.segment_at(0.5 * blk.table.length)[0] == 0


def test_setpoint_fast_constructor_equals_the_dataclass() -> None:
    q = np.arange(7.0)
    fast = Setpoint._of(q, 2 * q, 3 * q, InterpStatus.MOVING, 4)
    slow = Setpoint(q, 2 * q, 3 * q, InterpStatus.MOVING, 4)
    assert vars(fast).keys() == vars(slow).keys()
    for name in vars(slow):
        assert np.all(getattr(fast, name) == getattr(slow, name))
    try:
        fast.segment = 5  # type: ignore[misc]
    except AttributeError:
        pass
    else:  # pragma: no cover
        raise AssertionError("a Setpoint must stay frozen")


def test_a_finished_block_goes_to_the_free_hook_not_freed_in_a_cycle() -> None:
    freed: list[object] = []
    ip = Interpolator(P, DT, inverse_kinematics(X0), free=freed.append)
    ip.load([PROGRAM[1]])
    ref = weakref.ref(ip._blocks[0].table)
    assert ip._blocks[0].gen is not None  # made at load, not in the first cycle
    while ip.busy:
        ip.step()
    ip.load([Lin(tuple(X0), speed=0.5)])
    gc.collect()
    assert ref() is not None  # held by what the hook took
    freed.clear()
    gc.collect()
    assert ref() is None  # and by nothing else


def _feed_pair(program: list) -> tuple[FeedrateGenerator, FeedrateGenerator, float]:
    blk = _loaded(program)._blocks[0]
    assert isinstance(blk, _CpBlock)
    return FeedrateGenerator(blk.table, DT), FeedrateGenerator(blk.table, DT), blk.table.length


def test_run_gives_the_very_cycles_that_step_gives() -> None:
    """A long line at 0.3 m/s, cycle by cycle and in runs of 1-300 cycles: the same states
    bit for bit, across an override change, a hold at override 0 and the landing on the
    end."""
    plain, fast, _ = _feed_pair([Lin((-0.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0),
                                     speed=0.3)])
    rng = np.random.default_rng(7)
    cycles = 0
    while fast.status != FeedStatus.DONE:
        if cycles >= 3000:
            plain.override = fast.override = 0.55 if cycles < 6000 else (
                0.0 if cycles < 8000 else 1.0)
        out = np.empty((3, int(rng.integers(1, 300))))
        m = fast.run(out[0], out[1], out[2])
        assert m >= 1
        for k in range(m):
            plain.step()
            assert (plain.s, plain.v, plain.a) == tuple(out[:, k])
        assert (plain.s, plain.v, plain.a, plain.status, plain.jerk) == (
            fast.s, fast.v, fast.a, fast.status, fast.jerk)
        # a run ends early only on a cycle that leaves the feed held or done
        assert m == out.shape[1] or fast.status != FeedStatus.MOVING
        cycles += m
        if fast.status == FeedStatus.HOLD:
            assert fast.override == 0.0 and fast.v == 0.0
            plain.override = fast.override = 1.0
            cycles = max(cycles, 8000)
    assert plain.status == FeedStatus.DONE and cycles > 8000


def test_run_stops_after_the_cycle_that_passes_a_mark() -> None:
    gen, _, length = _feed_pair([Lin((-0.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0),
                                     speed=0.3)])
    out = np.empty((3, 240))
    gen.run(out[0], out[1], out[2])
    mark = gen.s + 0.01
    m = gen.run(out[0], out[1], out[2], mark)
    assert 0 < m < 240 and out[0, m - 2] < mark <= out[0, m - 1] == gen.s
    gen.stopping = True
    while gen.status == FeedStatus.MOVING:
        gen.run(out[0], out[1], out[2])
    assert gen.status == FeedStatus.HOLD and gen.s < length and gen.v == 0.0
    assert gen.run(out[0], out[1], out[2]) == 1 and gen.status == FeedStatus.HOLD


def test_segments_at_names_the_segments_that_segment_at_names() -> None:
    ip = _loaded(PROGRAM)
    blk = ip._blocks[0]
    assert isinstance(blk, _CpBlock) and blk.fixed_segment is None
    s = np.linspace(-0.01, blk.path.length + 0.01, 4001)
    expect = [blk.path.segment_at(float(x))[0] for x in s]
    np.testing.assert_array_equal(blk.path.segments_at(s), expect)
    assert set(expect) == {0, 1}
