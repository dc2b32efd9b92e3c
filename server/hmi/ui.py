"""Small helpers shared by the panels: the panel context, guarded actions, HTML bits."""

from __future__ import annotations

import contextlib
import html
import inspect
import logging
import math
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from server.hmi.link import CellClient, CellLink
from server.hmi.session import Refused, Session, reason, summary

if TYPE_CHECKING:
    from server.hmi.app import HmiApp

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parents[2] / "hmi_static"
"""The HMI's static assets: help page, css, logo."""


def static_text(name: str, default: str = "") -> str:
    """Text of a file in :data:`STATIC_DIR` (``default`` if it is missing)."""
    try:
        return (STATIC_DIR / name).read_text(encoding="utf-8")
    except OSError:
        return default


def esc(value: Any) -> str:
    """HTML-escaped text of ``value``."""
    return html.escape(str(value), quote=True)


def fmt(value: Any, digits: int = 1) -> str:
    """A number with ``digits`` decimals, or ``-`` when it is missing."""
    try:
        return f"{float(value):.{digits}f}"
    except (TypeError, ValueError):
        return "-"


@dataclass
class Ctx:
    """What a panel of one browser needs: its viser client, session, the link and the app."""

    client: viser.ClientHandle
    session: Session
    link: CellLink
    app: HmiApp
    _cache: dict[tuple[int, str], Any] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def notify(self, title: str, body: str, color: Any = "red", seconds: float = 6.0) -> None:
        """Show a notification in this browser only."""
        try:
            self.client.add_notification(title, body, auto_close_seconds=seconds, color=color)
        except Exception:  # the browser may be gone
            log.debug("notification to a closed client dropped", exc_info=True)

    def busy(self, title: str, body: str) -> Callable[[], None]:
        """Show a notification with a spinner; call the returned function to remove it."""
        try:
            handle = self.client.add_notification(title, body, loading=True,
                                                  with_close_button=False)
        except Exception:
            return lambda: None

        def done() -> None:
            with contextlib.suppress(Exception):
                handle.remove()

        return done

    def act(self, action: str, role: str, fn: Callable[[CellClient], Any], *,
            lease: bool = False, done: str | None = None) -> Any:
        """Run ``fn(client)`` if the session may do ``action``; report refusals and errors.

        Args:
            action: shown in messages (``"run recipe"``).
            role: least role needed.
            fn: the API call, given the client to use.
            lease: whether the action moves the robot (needs the control lease).
            done: notification text on success (None: silent).

        Returns:
            What ``fn`` returned, or None when refused or failed.
        """
        try:
            client = self.session.require(action, role, lease)
            result = fn(client)
        except Refused as exc:
            self.notify("Refused", str(exc))
            return None
        except Exception as exc:
            self.notify(f"{action} failed", reason(exc))
            return None
        if done:
            self.notify(action, done, color="green", seconds=3.0)
        return result

    def set(self, handle: Any, attr: str, value: Any) -> None:
        """Assign ``handle.attr = value`` only when it changed (saves websocket traffic)."""
        key = (id(handle), attr)
        with self._lock:
            if self._cache.get(key, object()) == value:
                return
            self._cache[key] = value
        setattr(handle, attr, value)


class Panel:
    """Base of the panels: built inside a tab; :meth:`update` runs at the GUI rate."""

    def __init__(self, ctx: Ctx) -> None:
        self.ctx = ctx

    def update(self, state: dict[str, Any] | None) -> None:
        """Refresh from the latest state (None: no connection)."""

    def refresh_role(self) -> None:
        """The session's role or lease changed: enable or disable controls."""


LONG_CALL_S = 180.0
"""Reply timeout of the calls that check a whole recipe in the cell (upload, preview) [s]."""


@contextlib.contextmanager
def long_calls(client: Any, timeout: float = LONG_CALL_S) -> Iterator[None]:
    """Within the block, ``client`` waits up to ``timeout`` [s] for a reply (recipe checks)."""
    old = getattr(client, "timeout", None)
    if old is None:
        yield
        return
    client.timeout = max(float(old), timeout)
    try:
        yield
    finally:
        client.timeout = old


def sync_options(dropdown: Any, options: tuple[str, ...], prefer: str | None = None) -> None:
    """Give ``dropdown`` these ``options`` if they changed, keeping its value when it can.

    Args:
        dropdown: a viser dropdown handle.
        options: the new options (not empty).
        prefer: value to select when it is among ``options`` (else the current one).
    """
    if not options:
        return
    if tuple(dropdown.options) == options and (prefer is None or dropdown.value == prefer):
        return
    current = dropdown.value
    if tuple(dropdown.options) != options:
        dropdown.options = options
    want = prefer if prefer in options else current
    if want in options and dropdown.value != want:
        dropdown.value = want


def choice(handle: Any, label: str | None = None) -> str:
    """The value of a dropdown or button group, checked against its options.

    A browser only sends one of them; a forged message can send anything.

    Raises:
        Refused: naming the field, the value and the options.
    """
    value = handle.value
    options = tuple(str(o) for o in handle.options)
    if not isinstance(value, str) or value not in options:
        raise Refused(f"{label or handle.label} = {summary(repr(value), 80)} is not one of "
                      f"{', '.join(options)}")
    return value


def number(handle: Any, label: str | None = None) -> float:
    """The value of a slider, checked against its range.

    Raises:
        Refused: naming the field, the value and the range.
    """
    value = handle.value
    lo, hi = float(handle.min), float(handle.max)
    name = label or handle.label
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise Refused(f"{name} = {summary(repr(value), 80)} is not a number") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise Refused(f"{name} = {summary(repr(value), 80)} is outside {lo:g}..{hi:g}")
    return x


def _check(handle: Any) -> None:
    if isinstance(handle, viser.GuiSliderHandle):
        number(handle)
    else:
        choice(handle)


def guard_inputs(ctx: Ctx, gui: viser.GuiApi) -> None:
    """Refuse dropdown, button-group and slider values outside their options or range.

    Every such input of this browser's GUI gets a gate before its callbacks: a value that no
    browser would send (a forged message) is shown as a refusal naming the field, the input is
    put back to its last valid value, and the panel's callbacks never see it. Call it once the
    panels are built.
    """
    kinds = (viser.GuiDropdownHandle, viser.GuiButtonGroupHandle, viser.GuiSliderHandle)
    handles = list(gui._gui_input_handle_from_uuid.values())  # viser has no public list
    for handle in handles:
        if isinstance(handle, kinds):
            _gate(ctx, handle)


def _gate(ctx: Ctx, handle: Any) -> None:
    impl = handle._impl
    revert = not isinstance(handle, viser.GuiButtonGroupHandle)
    good = [handle.value]

    def passes(event: viser.GuiEvent) -> bool:
        try:
            _check(handle)
        except Refused as exc:
            if event.client_id is not None:
                ctx.notify("Refused", str(exc))
            if revert and handle.value != good[0]:
                handle.value = good[0]  # runs the gated callbacks again, with a valid value
            return False
        good[0] = handle.value
        return True

    def gated(cb: Callable[[viser.GuiEvent], Any]) -> Callable[[viser.GuiEvent], Any]:
        if inspect.iscoroutinefunction(cb):
            async def run_async(event: viser.GuiEvent) -> None:
                if passes(event):
                    await cb(event)
            return run_async

        def run(event: viser.GuiEvent) -> None:
            if passes(event):
                cb(event)
        return run

    callbacks = list(impl.update_cb) or [lambda _event: None]
    impl.update_cb[:] = [gated(cb) for cb in callbacks]
