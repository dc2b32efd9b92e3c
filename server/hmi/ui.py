"""Small helpers shared by the panels: the panel context, guarded actions, HTML bits."""

from __future__ import annotations

import contextlib
import html
import logging
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from server.hmi.link import CellClient, CellLink
from server.hmi.session import Refused, Session, reason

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
