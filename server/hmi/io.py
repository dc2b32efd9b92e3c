"""IO panel: the simulated line's signals (inputs and outputs, forced ones marked) and, for an
engineer holding control, forcing a signal on or off and releasing it.

The states come from the state publication (``io``: name -> state, ``io_forced``: the names
forced); the signals' directions from ``io/list``, asked once for every new set of names (until
it answers, a name's direction follows the line's naming: ``part_present``, ``gripper_closed``
and ``chamber_ready.<chamber>`` are inputs, everything else is an output). The table is sent to
the browser only when a state or a force changed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import viser

from server.hmi.link import CellClient
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, sync_options

log = logging.getLogger(__name__)

INPUTS = ("part_present", "gripper_closed")
"""The line's input signals besides ``chamber_ready.<chamber>``."""
NO_SIGNALS = "(no signals)"
FORCE_ACTIONS = ("Force on", "Force off", "Release")


def direction_of(name: str, known: Mapping[str, str] | None = None) -> str:
    """``input`` or ``output``: as ``io/list`` said (``known``), else by the line's naming."""
    if known and known.get(name) in ("input", "output"):
        return str(known[name])
    return "input" if name in INPUTS or name.startswith("chamber_ready.") else "output"


@dataclass(frozen=True)
class Signal:
    """One signal as the HMI shows it."""

    name: str
    direction: str
    """``input`` or ``output``."""
    state: bool
    forced: bool

    @property
    def source(self) -> str:
        """What sets it: ``forced``, else ``simulated`` (an input) or ``program`` (an output)."""
        if self.forced:
            return "forced"
        return "simulated" if self.direction == "input" else "program"


def io_signals(state: Mapping[str, Any] | None,
               directions: Mapping[str, str] | None = None) -> list[Signal]:
    """The signals of a state publication, inputs first, then outputs, each by name."""
    io = (state or {}).get("io")
    if not isinstance(io, Mapping):
        return []
    forced = {str(n) for n in (state or {}).get("io_forced") or ()}
    signals = [Signal(str(name), direction_of(str(name), directions), value is True,
                      str(name) in forced) for name, value in io.items()]
    return sorted(signals, key=lambda s: (s.direction != "input", s.name))


def _badge(on: bool) -> str:
    return ('<span class="ag-badge ag-green">ON</span>' if on
            else '<span class="ag-badge ag-grey">off</span>')


def io_html(signals: list[Signal]) -> str:
    """Table of the signals (``data-*`` attributes carry the raw values for tests)."""
    if not signals:
        return ('<div class="ag-io" data-count="0">no IO data (no connection to the controller, '
                "or the cell has no line model)</div>")
    rows = []
    for s in signals:
        forced = '<span class="ag-badge ag-orange">FORCED</span>' if s.forced else ""
        rows.append(
            f'<tr class="{"ag-forced" if s.forced else ""}" data-signal="{esc(s.name)}" '
            f'data-direction="{s.direction}" data-state="{str(s.state).lower()}" '
            f'data-forced="{str(s.forced).lower()}" data-source="{s.source}">'
            f"<td><b>{esc(s.name)}</b></td><td>{'in' if s.direction == 'input' else 'out'}</td>"
            f"<td>{_badge(s.state)}{forced}</td><td class=\"ag-small\">{s.source}</td></tr>")
    n_forced = sum(s.forced for s in signals)
    return (f'<table class="ag-io" data-count="{len(signals)}" data-forced="{n_forced}">'
            "<tr><th>signal</th><th>dir</th><th>state</th><th>source</th></tr>"
            f'{"".join(rows)}</table>')


class IoPanel(Panel):
    """Signal table and forcing (engineer with control)."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.note = gui.add_html('<div class="ag-io-note">Forcing a signal needs the engineer '
                                 "role and control (log in, then Take control).</div>")
        self.signal = gui.add_dropdown("Signal", (NO_SIGNALS,), initial_value=NO_SIGNALS,
                                       visible=False)
        hints = {"Force on": "Keep the signal on until released; engineer role with control",
                 "Force off": "Keep the signal off until released; engineer role with control",
                 "Release": "Give the signal back to the simulation or the program"}
        icons = {"Force on": viser.Icon.TOGGLE_RIGHT, "Force off": viser.Icon.TOGGLE_LEFT,
                 "Release": viser.Icon.ARROW_BACK_UP}
        self.buttons: dict[str, Any] = {}
        for action in FORCE_ACTIONS:
            button = gui.add_button(action, icon=icons[action], hint=hints[action],
                                    color="orange" if action != "Release" else None,
                                    visible=False)
            button.on_click(self._clicked(action))
            self.buttons[action] = button
        # below the controls: a table that grows never moves a button under the finger
        self.table = gui.add_html(io_html([]))
        self._directions: dict[str, str] = {}
        self._names: tuple[str, ...] = ()
        self._key: Any = None

    def _clicked(self, action: str) -> Callable[[viser.GuiEvent], None]:
        return lambda event: self._force(event, action)

    def _force(self, event: viser.GuiEvent, pick: str) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        signal = self.signal.value  # for the messages; checked before it is sent
        if pick == "Release":
            self.ctx.act(f"release {signal}", "engineer", lambda c: self._send(c, pick),
                         lease=True, done=f"{signal} released")
            return
        self.ctx.act(f"force {signal}", "engineer", lambda c: self._send(c, pick), lease=True,
                     done=f"{signal} forced {'on' if pick == 'Force on' else 'off'}")

    def _send(self, client: CellClient, pick: str) -> dict[str, Any]:
        """``io/force`` or ``io/release`` of the chosen signal, once the role and the lease
        passed (:meth:`Ctx.act`).

        Raises:
            Refused: the signal is not one of the cell's.
        """
        signal = choice(self.signal)
        if signal == NO_SIGNALS:
            raise Refused("force refused: the cell publishes no signals")
        if pick == "Release":
            return client.call("io/release", signal=signal)
        return client.call("io/force", signal=signal, state=pick == "Force on")

    def _fetch_directions(self) -> None:
        """Ask the cell (``io/list``) which signals are inputs and which outputs."""
        client = self.ctx.link.client
        if client is None:
            return
        try:
            reply = client.call("io/list")
        except Exception as exc:  # the naming rule stands in
            log.debug("io/list failed: %s", exc)
            return
        self._directions = {str(s.get("name")): str(s.get("direction"))
                            for s in reply.get("signals") or () if isinstance(s, Mapping)}
        self._key = None  # draw the table again with them

    def refresh_role(self) -> None:
        s = self.ctx.session
        engineer = s.can("engineer")
        allowed = s.can("engineer", lease=True)
        self.ctx.set(self.signal, "visible", engineer)
        for button in self.buttons.values():
            self.ctx.set(button, "visible", engineer)
            self.ctx.set(button, "disabled", not allowed)
        self.ctx.set(self.note, "visible", not allowed)

    def update(self, state: dict[str, Any] | None) -> None:
        self.refresh_role()
        io = (state or {}).get("io")
        key = (tuple(sorted(io.items())) if isinstance(io, Mapping) else None,
               tuple(sorted(str(n) for n in (state or {}).get("io_forced") or ())))
        if key == self._key:
            return
        self._key = key
        signals = io_signals(state, self._directions)
        names = tuple(s.name for s in signals)
        if names != self._names:
            self._names = names
            sync_options(self.signal, names or (NO_SIGNALS,))
            if names and set(names) - set(self._directions):
                self.ctx.app.run_in_thread(self._fetch_directions)
        self.ctx.set(self.table, "content", io_html(signals))
