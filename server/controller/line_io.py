"""The controller's side of the simulated line: recipe outputs, waits, forcing, ``io`` events.

Runs in the controller's loop thread, on its sample clock. The recipe's ``io`` markers set
the active chamber's outputs (``spray=on`` in chamber ``washing`` is ``spray.washing``; the
gripper is one for the cell), a ``wait`` marker starts a :class:`WaitHold` that the controller
polls every cycle while the motion stands at the wait. Every change of a signal is published
as an ``io`` event with ``signal``, ``state`` and ``source`` (docs/api.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from server.controller.line import CHAMBER_OUTPUTS, Change, Line

GRIPPER_STATES = {"close": True, "open": False, "on": True, "off": False}
"""A recipe's gripper value -> the ``gripper`` output (on = closed)."""


@dataclass
class WaitHold:
    """A ``wait`` the motion stands at."""

    signal: str
    """The line's signal (``chamber_ready.washing`` for ``chamber_ready`` in a chamber)."""
    state: bool
    timeout: float
    """[s]"""
    where: str
    """``steps[3] (line 12)``: the recipe step and its line."""
    waited: float = 0.0
    """Time waited, pauses not counted [s]."""

    def timeout_message(self) -> str:
        return (f"wait at {self.where} timed out: {self.signal} did not become "
                f"{'on' if self.state else 'off'} within timeout = {self.timeout:g} s")


def _pairs(value: str) -> list[tuple[str, str]]:
    """``"spray=on air=off"`` -> ``[("spray", "on"), ("air", "off")]``."""
    return [(k, v) for k, _, v in (pair.partition("=") for pair in value.split())]


class LineIo:
    """Connects the line to the running program and publishes its changes."""

    def __init__(self, line: Line, emit: Callable[..., None]) -> None:
        """Args:
            line: the simulated line.
            emit: the controller's ``emit(kind, **fields)``.
        """
        self.line = line
        self._emit = emit
        self.wait: WaitHold | None = None

    def publish(self, changes: list[Change]) -> None:
        """One ``io`` event per change, at the time it happened."""
        for c in changes:
            self._emit("io", t=round(c.t, 6), signal=c.signal, state=c.state, source=c.source)

    def advance(self, t: float) -> None:
        """Let the line run up to ``t`` [s]."""
        if self.line.next_due <= t:
            self.publish(self.line.advance(t))

    def set_outputs(self, value: str, chamber: str | None, t: float) -> None:
        """An ``io`` marker passed: ``value`` like ``"spray=on gripper=close"``.

        The chamber outputs are the active chamber's; outside a chamber block only the
        gripper reaches the line.
        """
        self.advance(t)
        for key, state in _pairs(value):
            if key == "gripper":
                if state in GRIPPER_STATES:
                    self.publish(self.line.set_output("gripper", GRIPPER_STATES[state], t))
            elif key in CHAMBER_OUTPUTS and chamber is not None:
                name = f"{key}.{chamber}"
                if name in self.line.outputs:
                    self.publish(self.line.set_output(name, state == "on", t))

    def begin_wait(self, value: str, chamber: str | None, where: str) -> str | None:
        """A ``wait`` marker passed (``"part_present=on timeout=30"``): hold on it.

        ``chamber_ready`` is the active chamber's (or, outside a chamber block, that of the
        chamber the robot is over). Returns why the wait cannot be held (None: it is).
        """
        fields = dict(_pairs(value))
        timeout = float(fields.pop("timeout", "0") or 0.0)
        (signal, state), = fields.items()
        if signal == "chamber_ready":
            if chamber is None:
                place = self.line.robot_place()
                chamber = place if place in self.line.chambers else None
            if chamber is None:
                return (f"wait at {where}: chamber_ready outside a chamber block, and the robot "
                        f"is over no chamber (chambers: {', '.join(self.line.chambers)})")
            signal = f"chamber_ready.{chamber}"
        if signal not in self.line.names:
            return f"wait at {where}: signal = {signal!r} is not a signal of the line"
        self.wait = WaitHold(signal, state == "on", timeout, where)
        return None

    def poll_wait(self, t: float, dt: float, paused: bool) -> bool | str:
        """One cycle at the wait: True when its condition holds (the hold ends), the timeout
        message once it has passed, else False. Pauses do not count to the timeout."""
        hold = self.wait
        assert hold is not None
        self.advance(t)
        if self.line.state(hold.signal) == hold.state:
            self.wait = None
            return True
        if not paused:
            hold.waited += dt
        if hold.waited >= hold.timeout - 1e-9:
            self.wait = None
            return hold.timeout_message()
        return False

    def force(self, name: str, state: bool, t: float) -> dict[str, Any]:
        self.advance(t)
        self.publish(self.line.force(name, state, t))
        return {"signal": name, "state": self.line.state(name), "forced": True}

    def release(self, name: str, t: float) -> dict[str, Any]:
        self.advance(t)
        self.publish(self.line.release(name, t))
        return {"signal": name, "state": self.line.state(name), "forced": False}

    def run_ended(self, t: float, completed: bool) -> None:
        """A recipe motion ended: no wait is held; a run that did not complete leaves no
        chamber output on (the gripper keeps its state: it may hold the part)."""
        self.wait = None
        if not completed:
            self.advance(t)
            self.publish(self.line.chamber_outputs_off(t))
