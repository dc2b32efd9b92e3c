"""The simulated line: the cell's digital inputs and outputs and the part that goes through.

Pure logic on the controller's clock (seconds of its sample clock, real or virtual time): every
call passes the time, and :meth:`Line.advance` applies what fell due until then, so the line
behaves the same in real and in virtual time. The controller calls it from its loop thread.

Signals (docs/recipes.md, "The simulated line"):

- inputs ``part_present`` (a part at the load station), ``gripper_closed``, and per chamber
  ``chamber_ready.<chamber>``;
- outputs ``gripper`` (on = closed) and per chamber ``spray``, ``rinse``, ``air``, ``dryer``,
  ``ultrasonic`` as ``<output>.<chamber>``, set by the recipes' ``io`` steps.

Default behaviour (times from the cell config's ``line`` section, :class:`LineConfig`):

- ``gripper_closed`` follows ``gripper`` after the closing (opening) time;
- a chamber is not ready while any of its outputs is on, and ready again its recovery time
  after the last one went off;
- the gripper closing (``gripper_closed`` on) with a part present while the robot is over the
  load station picks the part; a new part is at the load station the part interval after;
- the gripper opening with the part over the unload station puts it down there: a cycle;
  over the load station it is put back; anywhere else it is dropped (no cycle).

A forced signal (:meth:`Line.force`) overrides the simulation or the program until released.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from agebot_core.errors import ConfigError
from server.bus.config import DEFAULT_CELL_CONFIG, read_yaml

CHAMBER_OUTPUTS: tuple[str, ...] = ("spray", "rinse", "air", "dryer", "ultrasonic")
"""Outputs of each chamber (``<output>.<chamber>``)."""
PartPlace = Literal["none", "load", "gripper", "unload"]
RATE_WINDOW = 10
"""Parts per hour are taken over the last this many unloads."""


@dataclass(frozen=True)
class LineConfig:
    """Timing of the simulated line [s] (the cell config's ``line`` section)."""

    part_interval: float = 5.0
    """From a pick at the load station to the next part there."""
    gripper_close_time: float = 0.3
    """From ``gripper`` on to ``gripper_closed`` on."""
    gripper_open_time: float = 0.3
    """From ``gripper`` off to ``gripper_closed`` off."""
    chamber_recovery: float = 2.0
    """From a chamber's last output off to ``chamber_ready`` on."""
    part_at_start: bool = True
    """A part waits at the load station when the cell starts."""

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> LineConfig:
        """From the ``line`` mapping of the cell config (seconds); missing keys default.

        Raises:
            ValueError: naming the key, the value and the limit.
        """
        if config is None:
            return cls()
        if not isinstance(config, Mapping):
            raise ValueError(f"line = {config!r} must be a mapping")
        fields = {f for f in cls.__dataclass_fields__}
        values: dict[str, Any] = {}
        for key, value in config.items():
            if key not in fields:
                raise ValueError(f"line.{key}: unknown key (expected one of "
                                 f"{', '.join(sorted(fields))})")
            if key == "part_at_start":
                if not isinstance(value, bool):
                    raise ValueError(f"line.part_at_start = {value!r} must be true or false")
            elif (isinstance(value, bool) or not isinstance(value, int | float)
                  or not math.isfinite(value) or not 0.0 <= value <= 3600.0):
                raise ValueError(f"line.{key} = {value!r} must be a time in 0..3600 s")
            values[key] = value
        return cls(**values)

    @classmethod
    def from_file(cls, path: Path | str | None = None) -> LineConfig:
        """The ``line`` section of the cell config file (default: the packaged cell.yaml).

        Raises:
            ConfigError: naming the file, the key, the value and the limit.
        """
        try:
            return cls.from_config(read_yaml(path or DEFAULT_CELL_CONFIG).get("line"))
        except ValueError as exc:
            raise ConfigError(f"{path or DEFAULT_CELL_CONFIG}: {exc}") from exc


@dataclass(frozen=True)
class Change:
    """A signal changed its state at ``t`` [s, controller clock]."""

    t: float
    signal: str
    state: bool
    source: str
    """``simulated``, ``forced`` or ``program``."""


class Line:
    """The signals of one cell and the part on its line (see the module docstring)."""

    def __init__(self, chambers: Iterable[str], config: LineConfig | None = None,
                 locate: Callable[[], str | None] = lambda: None) -> None:
        """Args:
            chambers: names of the cell's chamber places.
            config: timing (defaults when None).
            locate: the place the robot's tool is over (``load``, ``unload``, a chamber) or
                None; asked when the gripper picks or puts down a part.
        """
        self.config = config or LineConfig()
        self.chambers = tuple(chambers)
        self.inputs = ("part_present", "gripper_closed",
                       *(f"chamber_ready.{c}" for c in self.chambers))
        self.outputs = ("gripper",
                        *(f"{o}.{c}" for c in self.chambers for o in CHAMBER_OUTPUTS))
        self.names = (*self.inputs, *self.outputs)
        self._locate = locate
        self._sim: dict[str, bool] = {n: False for n in self.names}
        self._sim["part_present"] = self.config.part_at_start
        for c in self.chambers:
            self._sim[f"chamber_ready.{c}"] = True
        self._forced: dict[str, bool] = {}
        self._last = dict(self._sim)
        self._pending: dict[str, tuple[float, bool]] = {}
        """Simulated input -> (when [s], the state it takes then)."""
        self._next_due = math.inf
        self._holding = False
        self._put_at_unload = False
        self.cycles = 0
        """Parts put down at the unload station."""
        self._unloads: deque[float] = deque(maxlen=RATE_WINDOW)

    # -- reading ----------------------------------------------------------------------------
    @property
    def next_due(self) -> float:
        """When the next simulated change falls due [s] (inf: none is pending)."""
        return self._next_due

    def robot_place(self) -> str | None:
        """The place the robot's tool is over (None: none)."""
        return self._locate()

    def state(self, name: str) -> bool:
        """The state of signal ``name`` (forced, else simulated or set by the program)."""
        forced = self._forced.get(name)
        return self._sim[name] if forced is None else forced

    def source(self, name: str) -> str:
        """``forced``, ``program`` (an output) or ``simulated`` (an input)."""
        if name in self._forced:
            return "forced"
        return "program" if name in self.outputs else "simulated"

    @property
    def part(self) -> PartPlace:
        """Where the part being worked is: in the gripper, else at the load station (one
        waits there), else at the unload station (the last one put down), else none."""
        if self._holding:
            return "gripper"
        if self._sim["part_present"]:
            return "load"
        return "unload" if self._put_at_unload else "none"

    @property
    def parts_per_hour(self) -> float | None:
        """The rate of the last unloads (up to :data:`RATE_WINDOW`); None before two."""
        if len(self._unloads) < 2 or self._unloads[-1] <= self._unloads[0]:
            return None
        return 3600.0 * (len(self._unloads) - 1) / (self._unloads[-1] - self._unloads[0])

    def listing(self) -> list[dict[str, Any]]:
        """Every signal: name, direction, state, forced, source (``io/list``)."""
        return [{"name": n, "direction": "input" if n in self.inputs else "output",
                 "state": self.state(n), "forced": n in self._forced, "source": self.source(n)}
                for n in self.names]

    def snapshot(self) -> dict[str, Any]:
        """The state publication's ``io``, ``io_forced`` and ``line`` fields."""
        rate = self.parts_per_hour
        return {"io": {n: self.state(n) for n in self.names},
                "io_forced": [n for n in self.names if n in self._forced],
                "line": {"cycles": self.cycles, "part": self.part,
                         "parts_per_hour": None if rate is None else round(rate, 3)}}

    # -- changing ---------------------------------------------------------------------------
    def advance(self, t: float) -> list[Change]:
        """Apply the simulated changes due by ``t`` [s], in time order."""
        changes: list[Change] = []
        while self._next_due <= t:
            name, (due, state) = min(self._pending.items(), key=lambda kv: kv[1][0])
            self._unschedule(name)
            self._sim[name] = state
            changes += self._settle(due)
        return changes

    def set_output(self, name: str, state: bool, t: float) -> list[Change]:
        """A program sets output ``name`` at ``t``."""
        if name not in self.outputs:
            raise KeyError(name)
        self._sim[name] = bool(state)
        return self._settle(t)

    def force(self, name: str, state: bool, t: float) -> list[Change]:
        """Force signal ``name`` to ``state`` until :meth:`release`."""
        if name not in self._sim:
            raise KeyError(name)
        self._forced[name] = bool(state)
        return self._settle(t)

    def release(self, name: str, t: float) -> list[Change]:
        """End the forcing of ``name``: it takes its simulated (or program) state again."""
        if name not in self._sim:
            raise KeyError(name)
        self._forced.pop(name, None)
        return self._settle(t)

    def chamber_outputs_off(self, t: float) -> list[Change]:
        """Every chamber output off (a run that ended before its own ``io`` off steps)."""
        for c in self.chambers:
            for o in CHAMBER_OUTPUTS:
                self._sim[f"{o}.{c}"] = False
        return self._settle(t)

    # -- the simulation ---------------------------------------------------------------------
    def _schedule(self, name: str, state: bool, due: float) -> None:
        self._pending[name] = (due, state)
        self._next_due = min(self._next_due, due)

    def _unschedule(self, name: str) -> None:
        if self._pending.pop(name, None) is not None:
            self._next_due = min((d for d, _ in self._pending.values()), default=math.inf)

    def _settle(self, t: float) -> list[Change]:
        """Record the signals whose state changed and let the line react, until it rests."""
        changes: list[Change] = []
        while True:
            changed = [n for n in self.names if self.state(n) != self._last[n]]
            if not changed:
                return changes
            for name in changed:
                state = self.state(name)
                if state == self._last[name]:
                    continue  # set back by a reaction to an earlier one of this round
                self._last[name] = state
                changes.append(Change(t, name, state, self.source(name)))
                self._react(name, state, t)

    def _react(self, name: str, state: bool, t: float) -> None:
        cfg = self.config
        if name == "gripper":
            self._schedule("gripper_closed", state,
                           t + (cfg.gripper_close_time if state else cfg.gripper_open_time))
        elif name == "gripper_closed":
            if state and not self._holding and self.state("part_present") \
                    and self._locate() == "load":
                self._pick(t)
            elif not state and self._holding:
                self._put_down(t)
        elif "." in name and name.split(".", 1)[0] in CHAMBER_OUTPUTS:
            chamber = name.split(".", 1)[1]
            ready = f"chamber_ready.{chamber}"
            if any(self.state(f"{o}.{chamber}") for o in CHAMBER_OUTPUTS):
                self._unschedule(ready)
                self._sim[ready] = False
            elif not self._sim[ready]:
                self._schedule(ready, True, t + cfg.chamber_recovery)

    def _pick(self, t: float) -> None:
        self._holding = True
        self._put_at_unload = False
        self._sim["part_present"] = False
        self._schedule("part_present", True, t + self.config.part_interval)

    def _put_down(self, t: float) -> None:
        self._holding = False
        where = self._locate()
        if where == "unload":
            self._put_at_unload = True
            self.cycles += 1
            self._unloads.append(t)
        elif where == "load":
            self._unschedule("part_present")
            self._sim["part_present"] = True
