"""The viser HMI application: one viser server, the shared scene, one GUI per browser.

:func:`run_hmi` is what ``agebot serve`` calls. The HMI talks to the cell only through the
public API client (:mod:`server.hmi.link`), and keeps running when the cell does not answer.
"""

from __future__ import annotations

import base64
import contextlib
import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import viser
from viser.theme import TitlebarConfig, TitlebarImage

from agebot_core.frames import Cell, Frame
from agebot_core.params import RobotParams
from server.hmi.drives import DrivesPanel
from server.hmi.history import add_history_tabs
from server.hmi.io import IoPanel
from server.hmi.jog import JogPanel
from server.hmi.link import CellLink, ClientFactory, agebot_factory
from server.hmi.login import LoginPanel
from server.hmi.plots import PlotsPanel
from server.hmi.recipes import RecipesPanel
from server.hmi.runs import RunsPanel
from server.hmi.scene import SceneView, default_camera
from server.hmi.session import Session
from server.hmi.status_bar import StatusBar
from server.hmi.teach import TeachPanel
from server.hmi.ui import STATIC_DIR, Ctx, Panel, guard_inputs, static_text
from server.hmi.users import UsersPanel

log = logging.getLogger(__name__)

GUI_PERIOD_S = 0.1
"""Readouts and tables refresh at 10 Hz."""
SCENE_MIN_PERIOD_S = 1.0 / 60.0
"""The robot pose is sent at most at 60 Hz (at the state rate, 50 Hz by default)."""
LISTS_PERIOD_S = 5.0
"""Points, recipes and runs are fetched again at least this often [s]."""
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class ClientUi:
    """The GUI of one browser: status bar, tabs with the panels, its session."""

    def __init__(self, app: HmiApp, client: viser.ClientHandle) -> None:
        self.client = client
        self.session = Session(app.link, client.client_id, local_pendant=app.local_pendant)
        self.ctx = Ctx(client, self.session, app.link, app)
        gui = client.gui
        gui.add_html(f"<style>{static_text('hmi.css')}</style>")
        self.status = StatusBar(self.ctx, gui)
        tabs = gui.add_tab_group()
        panels: list[Panel] = [self.status]
        with tabs.add_tab("Jog", viser.Icon.ARROWS_MOVE):
            self.jog = JogPanel(self.ctx, gui)
        with tabs.add_tab("Teach", viser.Icon.MAP_PIN):
            self.teach = TeachPanel(self.ctx, gui)
        with tabs.add_tab("Recipes", viser.Icon.LIST_CHECK):
            self.recipes = RecipesPanel(self.ctx, gui)
        with tabs.add_tab("Drives", viser.Icon.ENGINE):
            self.drives = DrivesPanel(self.ctx, gui)
        with tabs.add_tab("IO", viser.Icon.TOGGLE_RIGHT):
            self.io = IoPanel(self.ctx, gui)
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = PlotsPanel(self.ctx, gui)
        with tabs.add_tab("Runs", viser.Icon.HISTORY):
            self.runs = RunsPanel(self.ctx, gui)
        panels.append(self.runs)
        panels += add_history_tabs(self.ctx, gui, tabs)  # Alarms, Audit
        with tabs.add_tab("Login", viser.Icon.USER):
            self.login = LoginPanel(self.ctx, gui)
            self.users = UsersPanel(self.ctx, gui)
        with tabs.add_tab("Help", viser.Icon.HELP):
            gui.add_markdown(static_text("help.md", "Help page missing (hmi_static/help.md)."))
        panels += [self.jog, self.teach, self.recipes, self.drives, self.plots, self.login,
                   self.users, self.io]
        guard_inputs(self.ctx, gui)
        self.panels = panels
        self.session.listeners.append(self.refresh_role)
        self.refresh_role()

    def refresh_role(self) -> None:
        """Enable or disable controls after a role or lease change."""
        for panel in self.panels:
            try:
                panel.refresh_role()
            except Exception:
                log.exception("refresh_role of %s failed", type(panel).__name__)

    def update(self, state: dict[str, Any] | None) -> None:
        """Refresh every panel (GUI rate)."""
        for panel in self.panels:
            try:
                panel.update(state)
            except Exception:
                log.exception("update of %s failed", type(panel).__name__)

    def close(self) -> None:
        """The browser went away: stop its jog first, then give its control back."""
        self.jog.close()
        self.session.close()


class HmiApp:
    """Viser server plus the shared scene and the per-browser GUIs.

    Args:
        link: the cell link (shared API client with reconnection).
        params: robot parameters (for drawing and the local IK preview).
        cell: the line (places and PCS frames).
        host: HTTP host of the HMI.
        port: HTTP port of the HMI (viser takes the next free one if it is busy).
        local_pendant: loopback-only HMI: ``Take control`` works without users; default:
            True when ``host`` is a loopback address.
    """

    def __init__(self, link: CellLink, params: RobotParams, cell: Cell,
                 host: str = "127.0.0.1", port: int = 8080,
                 local_pendant: bool | None = None) -> None:
        self.link = link
        self.params = params
        self.cell = cell
        self.local_pendant = host in LOOPBACK if local_pendant is None else local_pendant
        self.server = viser.ViserServer(host=host, port=port, label="AGEBOT HMI",
                                        verbose=False)
        # No public share URL: the button is hidden and a forged request does nothing.
        self.server.request_share_url = _no_share_url  # type: ignore[method-assign]
        self.server.gui.configure_theme(
            show_share_button=False, show_logo=False, control_width="large",
            brand_color=(230, 119, 0), titlebar_content=_titlebar())
        self.scene = SceneView(self.server, params, cell)
        default_camera(self.server)
        self._offline = self.server.scene.add_label(
            "/status/offline", "NO CONNECTION TO THE CONTROLLER", position=(0.0, 2.2, 3.0),
            anchor="center-center", font_screen_scale=2.0, visible=True)
        self.clients: dict[int, ClientUi] = {}
        self._clients_lock = threading.Lock()
        self.points: list[dict[str, Any]] = []
        self.recipes: list[dict[str, Any]] = []
        self.runs: list[dict[str, Any]] = []
        self._dirty = {"points": True, "recipes": True, "runs": True, "frames": True}
        self._wake = threading.Event()
        self._lists_wake = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="hmi-task")
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        link.on_state(lambda _: self._wake.set())
        link.on_event(self._event)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        """The HTTP port actually served."""
        return int(self.server.get_port())

    # -- browsers -------------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        ui = ClientUi(self, client)
        with self._clients_lock:
            self.clients[client.client_id] = ui
        _, state = self.link.latest()
        ui.update(state)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            ui = self.clients.pop(client.client_id, None)
        if ui is not None:
            ui.close()

    def run_in_thread(self, fn: Any) -> None:
        """Run ``fn()`` on the HMI's task pool (for work a callback must not block on)."""
        self._pool.submit(_logged(fn))

    # -- shared lists ---------------------------------------------------------------------
    def _event(self, event: dict[str, Any]) -> None:
        kind = str(event.get("kind", ""))
        if "point" in kind:
            self.refresh_points()
        if "recipe" in kind or "run" in kind:
            self.refresh_recipes()
            self.refresh_runs()

    def refresh_points(self) -> None:
        """Fetch the taught points again soon."""
        self._dirty["points"] = True
        self._lists_wake.set()

    def refresh_recipes(self) -> None:
        """Fetch the recipe list again soon."""
        self._dirty["recipes"] = True
        self._lists_wake.set()

    def refresh_runs(self) -> None:
        """Fetch the run history again soon."""
        self._dirty["runs"] = True
        self._lists_wake.set()

    def _fetch_lists(self) -> None:
        client = self.link.client
        if client is None or not self.link.connected:
            return
        fetch: dict[str, Any] = {"frames": lambda: self._frames(client),
                                 "points": client.list_points, "recipes": client.list_recipes,
                                 "runs": client.recipe_runs}
        for key, fn in fetch.items():
            if not self._dirty[key]:
                continue
            self._dirty[key] = False
            try:
                value = fn()
                if key != "frames":
                    setattr(self, key, list(value or []))
            except Exception as exc:  # tried again at the next periodic refresh
                log.debug("fetching %s failed: %s", key, exc)
                continue
            if key == "points":
                self.scene.points.update(self.points)

    def _frames(self, client: Any) -> None:
        """Add the store's work-object frames (``frames/list``) to the cell's PCS frames."""
        frames = client.call("frames/list").get("frames") or {}
        cell = self.cell
        for name, spec in dict(frames).items():
            try:
                origin = tuple(float(v) / 1e3 for v in spec["origin"])
                rotation = tuple(math.radians(float(v)) for v in spec.get("rotation", (0, 0, 0)))
            except (KeyError, TypeError, ValueError):
                continue
            frame = Frame(str(name), origin, rotation)  # type: ignore[arg-type]
            known = cell.frames.get(frame.name)
            if known is None or not np.allclose(known.matrix, frame.matrix, atol=1e-9):
                cell = cell.with_frame(frame)
        if cell is not self.cell:
            self.cell = cell
            self.scene.points.cell = cell
            self._dirty["points"] = True

    def _lists_loop(self) -> None:
        was_connected = False
        last = 0.0
        while not self._stop.is_set():
            self._lists_wake.wait(0.5)
            self._lists_wake.clear()
            connected = self.link.connected
            now = time.monotonic()
            if connected and (not was_connected or now - last > LISTS_PERIOD_S):
                self._dirty = dict.fromkeys(self._dirty, True)
                last = now
            was_connected = connected
            self._fetch_lists()

    # -- rendering ------------------------------------------------------------------------
    def _render_loop(self) -> None:
        last_seq = -1
        last_gui = 0.0
        last_scene = 0.0
        wait = GUI_PERIOD_S
        while not self._stop.is_set():
            self._wake.wait(wait)
            self._wake.clear()
            now = time.monotonic()
            seq, state = self.link.latest()
            wait = GUI_PERIOD_S
            if state is not None and seq != last_seq:
                early = SCENE_MIN_PERIOD_S - (now - last_scene)
                if early > 0:  # too soon after the last pose: apply it when the period is up
                    wait = early
                else:
                    last_seq = seq
                    last_scene = now
                    try:
                        self.scene.apply_state(state)
                    except Exception:
                        log.exception("scene update failed")
            if now - last_gui >= GUI_PERIOD_S:
                last_gui = now
                connected = self.link.connected
                if self._offline.visible == connected:
                    self._offline.visible = not connected
                with self._clients_lock:
                    uis = list(self.clients.values())
                for ui in uis:
                    ui.update(state if connected else None)

    # -- life cycle -----------------------------------------------------------------------
    def start(self) -> None:
        """Start the link supervision, the render loop and the list refresher."""
        for target, name in ((lambda: self.link.run(self._stop), "hmi-link"),
                             (self._render_loop, "hmi-render"),
                             (self._lists_loop, "hmi-lists")):
            thread = threading.Thread(target=target, daemon=True, name=name)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        """Stop jogs of every browser, give control back, close the server."""
        self._stop.set()
        self._wake.set()
        self._lists_wake.set()
        with self._clients_lock:
            uis = list(self.clients.values())
            self.clients.clear()
        for ui in uis:
            with contextlib.suppress(Exception):
                ui.close()
        for thread in self._threads:
            thread.join(timeout=3.0)
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.link.close()
        with contextlib.suppress(Exception):
            self.server.stop()


def _no_share_url(*_: Any, **__: Any) -> None:
    log.warning("share URL requested: refused (the HMI is never published on share.viser.studio)")


def _logged(fn: Any) -> Any:
    def run() -> None:
        try:
            fn()
        except Exception:
            log.exception("HMI task failed")

    return run


def _titlebar() -> TitlebarConfig:
    logo = STATIC_DIR / "logo.svg"
    image: TitlebarImage | None = None
    if logo.is_file():
        data = base64.b64encode(logo.read_bytes()).decode("ascii")
        image = TitlebarImage(image_url_light=f"data:image/svg+xml;base64,{data}",
                              image_url_dark=None, image_alt="AGEBOT", href=None)
    return TitlebarConfig(buttons=(), image=image)


def start_hmi(connect: str = "tcp/127.0.0.1:7447", robot_id: str = "agebot1",
              host: str = "127.0.0.1", port: int = 8080, *,
              robot_config: Path | str | None = None, cell_config: Path | str | None = None,
              factory: ClientFactory | None = None, local_pendant: bool | None = None
              ) -> HmiApp:
    """Start the HMI in the background and return it (call :meth:`HmiApp.stop` to end it).

    Args:
        connect: Zenoh endpoint of a router of the cell.
        robot_id: which robot.
        host: HTTP host (loopback by default).
        port: HTTP port.
        robot_config: robot config file (default: the package's ``robot.yaml``).
        cell_config: cell config file (default: the package's ``cell.yaml``).
        factory: opens API clients (default: :class:`server.client.Agebot` on ``connect``).
        local_pendant: see :class:`HmiApp`.
    """
    from server.bus.config import load_cell_config, load_robot_config

    params, _ = load_robot_config(robot_config)
    cell = load_cell_config(cell_config)
    link = CellLink(factory or agebot_factory(connect, robot_id), name="hmi")
    app = HmiApp(link, params, cell, host=host, port=port, local_pendant=local_pendant)
    app.start()
    return app


def run_hmi(connect: str, robot_id: str, host: str, port: int,
            stop_event: threading.Event, **kwargs: Any) -> None:
    """Serve the HMI until ``stop_event`` is set (what ``agebot serve`` calls).

    It survives a cell that does not answer: the page shows "no connection to the
    controller" and the HMI keeps retrying. ``kwargs`` go to :func:`start_hmi`.
    """
    app = start_hmi(connect, robot_id, host, port, **kwargs)
    log.info("AGEBOT HMI on http://%s:%d", host, app.port)
    try:
        stop_event.wait()
    finally:
        app.stop()
