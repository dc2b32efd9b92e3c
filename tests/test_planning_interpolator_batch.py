"""Interpolator.step_many gives the setpoints of as many Interpolator.step calls.

Each case runs one program twice from the same start: cycle by cycle, and in batches of
random sizes (cut at the cycles where a command is given: pause, resume, override, stop).
Positions, rates, statuses, segments, fired events and the end state must agree.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import numpy as np
import pytest

from agebot_core.frames import Frame
from agebot_core.kinematics import inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import (
    Circ,
    Dwell,
    Interpolator,
    InterpStatus,
    IoEvent,
    Lin,
    Nurbs,
    Ptp,
)

DT = 0.0005
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])
FRAME = Frame("washing", (-1.3, 0.9, 1.7))
Action = Callable[[Interpolator], None]


def _recipe_like() -> list[object]:
    down = (0.0, -0.15, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    return [
        Ptp((0.0, 0.1, 0.0, math.pi / 2, 0.0, 0.0, 0.0), "PCS", FRAME, speed=0.8, blend=0.05),
        Lin(down, "PCS", FRAME, speed=0.4, blend=0.02),
        IoEvent("spray", True),
        Lin((0.2, -0.15, 0.2, math.pi / 2, 0.15, 0.0, 0.0), "PCS", FRAME, speed=0.6, blend=0.02),
        Circ((0.0, -0.15, 0.4, math.pi / 2, 0.0, 0.0, 0.0), via=(-0.1, -0.15, 0.2), frame="PCS",
             pcs=FRAME, speed=0.5),
        Dwell(0.05),
        IoEvent("spray", False),
        Nurbs(((0.0, -0.15, 0.4), (0.1, -0.1, 0.5), (0.2, -0.15, 0.6), (0.1, -0.2, 0.7)),
              degree=3, frame="PCS", pcs=FRAME, speed=0.3),
        Lin((0.0, 0.1, 0.4, math.pi / 2, 0.0, 0.0, 0.0), "PCS", FRAME, speed=0.8),
    ]


def _ptp_dwell() -> list[object]:
    """PTPs around a long dwell: the batched PTP and dwell cycles, with commands inside."""
    return [
        Ptp((0.0, 0.1, 0.0, math.pi / 2, 0.0, 0.0, 0.0), "PCS", FRAME, speed=0.6),
        Dwell(0.4),
        Ptp((0.15, 0.05, 0.2, math.pi / 2, 0.1, 0.0, 0.0), "PCS", FRAME, speed=0.9),
        Dwell(0.2),
    ]


def _run(program: list[object], actions: dict[int, Action], batch: random.Random | None
         ) -> tuple[Interpolator, dict[str, np.ndarray], list[tuple[int, object, float]]]:
    ip = Interpolator(P, DT, inverse_kinematics(X0))
    ip.load(program)  # type: ignore[arg-type]
    rows: dict[str, list[np.ndarray]] = {"pos": [], "vel": [], "acc": [], "status": [], "seg": []}
    last_action = max(actions, default=-1)
    k = 0
    while k < 400_000:
        if k in actions:
            actions[k](ip)
        if batch is None:
            sp = ip.step()
            rows["pos"].append(sp.position[None])
            rows["vel"].append(sp.velocity[None])
            rows["acc"].append(sp.acceleration[None])
            rows["status"].append(np.array([int(sp.status)]))
            rows["seg"].append(np.array([sp.segment]))
            k += 1
        else:
            n = batch.choice([1, 2, 7, 8, 64, 240])
            n = min(n, *(a - k for a in actions if a > k)) if any(a > k for a in actions) else n
            out = ip.step_many(n)
            assert 1 <= out.cycles <= n
            rows["pos"].append(out.position)
            rows["vel"].append(out.velocity)
            rows["acc"].append(out.acceleration)
            rows["status"].append(out.status)
            rows["seg"].append(out.segment)
            k += out.cycles
        if not ip.busy and k > last_action:
            break
    events = [(e.segment, e.event.value, e.time) for e in ip.pop_events()]
    return ip, {key: np.concatenate(v) for key, v in rows.items()}, events


CASES: dict[str, dict[int, Action]] = {
    "plain": {},
    "pause_resume": {900: Interpolator.pause, 2600: Interpolator.resume},
    "override": {700: lambda ip: ip.set_override(0.35), 3000: lambda ip: ip.set_override(1.0)},
    "override_0": {1500: lambda ip: ip.set_override(0.0), 4000: lambda ip: ip.set_override(0.8)},
    "stop": {2200: Interpolator.stop},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_step_many_gives_the_setpoints_of_single_steps(case: str) -> None:
    actions = CASES[case]
    ip1, one, ev1 = _run(_recipe_like(), actions, None)
    ip2, many, ev2 = _run(_recipe_like(), actions, random.Random(case))
    assert one["pos"].shape == many["pos"].shape and one["pos"].shape[0] > 2000
    for key in ("pos", "vel", "acc"):
        assert np.abs(one[key] - many[key]).max() <= 1e-12, key
    assert np.array_equal(one["status"], many["status"])
    assert np.array_equal(one["seg"], many["seg"])
    assert [(s, v) for s, v, _ in ev1] == [(s, v) for s, v, _ in ev2]
    assert np.allclose([t for *_, t in ev1], [t for *_, t in ev2], rtol=0.0, atol=1e-12)
    assert ip1.status == ip2.status == InterpStatus.IDLE
    assert np.abs(ip1.q - ip2.q).max() <= 1e-12 and abs(ip1.time - ip2.time) < 1e-9


PTP_DWELL_CASES: dict[str, dict[int, Action]] = {
    "plain": {},
    "pause_in_ptp_resume_in_dwell": {1200: Interpolator.pause, 2500: Interpolator.resume},
    "override_in_ptp_and_dwell": {900: lambda ip: ip.set_override(0.4),
                                  4300: lambda ip: ip.set_override(1.0)},
    "override_0_in_dwell": {4000: lambda ip: ip.set_override(0.0),
                            4600: lambda ip: ip.set_override(0.7)},
    "pause_in_dwell": {6100: Interpolator.pause, 6400: Interpolator.resume},
    "stop_in_dwell": {4100: Interpolator.stop},
}


@pytest.mark.parametrize("case", sorted(PTP_DWELL_CASES))
def test_step_many_gives_the_ptp_and_dwell_cycles_of_single_steps_bit_for_bit(case: str
                                                                              ) -> None:
    actions = PTP_DWELL_CASES[case]
    ip1, one, _ = _run(_ptp_dwell(), actions, None)
    ip2, many, _ = _run(_ptp_dwell(), actions, random.Random(case))
    assert one["pos"].shape == many["pos"].shape and one["pos"].shape[0] > 3000
    for key in one:
        assert np.array_equal(one[key], many[key]), key
    assert ip1.status == ip2.status and ip1.time == ip2.time
    assert np.array_equal(ip1.q, ip2.q)


def test_step_many_stops_after_the_cycle_that_fires_an_event() -> None:
    ip = Interpolator(P, DT, inverse_kinematics(X0))
    ip.load(_recipe_like())  # type: ignore[arg-type]
    fired: list[int] = []
    k = 0
    while ip.busy and k < 400_000:
        out = ip.step_many(240)
        k += out.cycles
        events = ip.pop_events()
        if events:
            fired.append(k)
            assert len(events) == 1
            # the event belongs to the batch's last cycle
            assert abs(events[0].time - ip.time) < 1e-12
    assert len(fired) == 2


def test_step_many_reports_a_failure_as_step_does(broken_envelope: None) -> None:
    from agebot_core.planning.feedrate import STALL_TIME

    end = X0 + np.array([0.0, 0.0, 0.2, 0, 0, 0, 0])
    results = []
    for batch in (None, random.Random(1)):
        after_stall = int(2 * STALL_TIME / DT)
        ip, rows, _ = _run([Lin(tuple(end), speed=0.5)], {after_stall: lambda ip: None}, batch)
        results.append((ip, rows))
    (ip1, one), (ip2, many) = results
    assert ip1.status == ip2.status == InterpStatus.ERROR
    assert ip1.error == ip2.error and "the feed stalls" in ip1.error
    assert np.array_equal(one["status"], many["status"])
    assert np.abs(one["pos"] - many["pos"]).max() <= 1e-12
