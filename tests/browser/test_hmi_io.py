"""The IO tab, the part and the line's counters without a browser: the signal table, forcing
through the panel against an in-process fake line, where the part is drawn, which media are
drawn, and the status bar's cycles and parts per hour."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from conftest import wait_for
from fake_cell import FakeApiError, FakeCell, fake_factory

from agebot_core.frames import Cell, Place
from agebot_core.kinematics import tcp_pose
from agebot_core.params import DEFAULT_PARAMS
from server.bus.config import load_cell_config, load_robot_config
from server.bus.zenoh_session import free_port
from server.hmi import meshes
from server.hmi.io import NO_SIGNALS, IoPanel, Signal, direction_of, io_html, io_signals
from server.hmi.link import CellLink
from server.hmi.part import SET_DOWN, PartView, part_place, set_down_pose, station_of
from server.hmi.robot_model import rotation_from_wxyz
from server.hmi.scene import MEDIA, SceneView, media_on, part_offset
from server.hmi.session import Session
from server.hmi.status_bar import line_html, status_html
from server.hmi.ui import Ctx

CELL = load_cell_config(None)
ROBOT, _ = load_robot_config(None)
CHAMBERS = [n for n, p in CELL.places.items() if p.kind == "chamber"]


def _line_io() -> dict[str, bool]:
    io = {"part_present": True, "gripper_closed": False, "gripper": False}
    for c in CHAMBERS:
        io[f"chamber_ready.{c}"] = True
        for medium in MEDIA:
            io[f"{medium}.{c}"] = False
    return io


# -- the signal table -----------------------------------------------------------------------
def test_directions_follow_the_line_naming_unless_the_cell_says_otherwise() -> None:
    assert direction_of("part_present") == "input"
    assert direction_of("gripper_closed") == "input"
    assert direction_of("chamber_ready.washing") == "input"
    assert direction_of("gripper") == "output"
    assert direction_of("spray.washing") == "output"
    assert direction_of("gripper", {"gripper": "input"}) == "input"
    assert direction_of("gripper", {"gripper": "sideways"}) == "output"


def test_signals_come_inputs_first_with_their_forces_and_sources() -> None:
    state = {"io": {"spray.washing": True, "part_present": False, "gripper": True,
                    "chamber_ready.washing": True},
             "io_forced": ["part_present", "gripper"]}
    signals = io_signals(state)
    assert [s.name for s in signals] == ["chamber_ready.washing", "part_present", "gripper",
                                         "spray.washing"]
    by_name = {s.name: s for s in signals}
    assert by_name["part_present"] == Signal("part_present", "input", False, True)
    assert by_name["part_present"].source == "forced"
    assert by_name["chamber_ready.washing"].source == "simulated"
    assert by_name["spray.washing"].source == "program"
    assert by_name["gripper"].forced and by_name["gripper"].state
    assert io_signals({"state": "standby"}) == []
    assert io_signals(None) == []


def test_io_table_marks_forced_signals_and_escapes_names() -> None:
    html = io_html(io_signals({"io": {"part_present": True, "air.<b>": False},
                               "io_forced": ["part_present"]}))
    assert 'data-count="2" data-forced="1"' in html
    row = html.split('data-signal="part_present"')[1].split("</tr>")[0]
    assert 'data-state="true"' in row and 'data-forced="true"' in row
    assert 'data-direction="input"' in row and "FORCED" in row and 'data-source="forced"' in row
    assert "air.&lt;b&gt;" in html and "<b>air.<b>" not in html
    other = html.split('data-signal="air.&lt;b&gt;"')[1].split("</tr>")[0]
    assert 'data-state="false"' in other and "FORCED" not in other and ">out<" in other
    assert 'data-count="0"' in io_html([])


# -- forcing through the panel, against a fake line -------------------------------------------
class LineCell(FakeCell):
    """A :class:`FakeCell` with the line's signals and the io verbs (role and lease checked
    as the cell does)."""

    def __init__(self) -> None:
        self.io = _line_io()
        self.forced: set[str] = set()
        super().__init__(users={"eve": ("secret", "engineer"), "vic": ("pw", "viewer")})
        self.directions: dict[str, str] = {}
        """What ``io/list`` says where the naming rule would not."""

    def snapshot(self) -> dict[str, Any]:
        state = super().snapshot()
        with self._lock:
            state["io"] = dict(self.io)
            state["io_forced"] = sorted(self.forced)
            state["line"] = {"cycles": 3, "parts_per_hour": 42.5, "part": "load"}
        return state

    def handle(self, verb: str, token: str | None, **p: Any) -> dict[str, Any]:
        with self._lock:
            if verb == "io/list":
                return {"ok": True, "signals": [
                    {"name": n, "direction": self.directions.get(n, direction_of(n)),
                     "state": v,
                     "forced": n in self.forced, "source": "forced" if n in self.forced else
                     "simulated"} for n, v in self.io.items()]}
            if verb in ("io/force", "io/release"):
                self.lease_ok(token, verb)
                signal = p["signal"]
                if signal not in self.io:
                    raise FakeApiError(verb, f"signal = {signal!r} is not a signal")
                if verb == "io/force":
                    self.io[signal] = bool(p["state"])
                    self.forced.add(signal)
                else:
                    self.forced.discard(signal)
                return {"ok": True}
        return super().handle(verb, token, **p)


class _Handle(SimpleNamespace):
    """A GUI handle; ``sent`` holds the contents assigned after it was made (sent to the
    browser)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.sent: list[str] = []

    def __setattr__(self, key: str, value: Any) -> None:
        if key == "content":
            self.sent.append(value)
        super().__setattr__(key, value)

    def on_click(self, cb: Any) -> None:
        self.clicked = cb


class _Gui:
    def add_html(self, content: str) -> _Handle:
        return _Handle(content=content, visible=True)

    def add_dropdown(self, label: str, options: tuple[str, ...], initial_value: str,
                     visible: bool = True) -> _Handle:
        return _Handle(label=label, options=options, value=initial_value, visible=visible,
                       disabled=False)

    def add_button(self, label: str, visible: bool = True, **_: Any) -> _Handle:
        return _Handle(label=label, visible=visible, disabled=False)


class _Client:
    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title: str, body: str, **_: Any) -> None:
        self.notes.append((title, body))


class _App:
    def run_in_thread(self, fn: Any) -> None:
        fn()


@pytest.fixture
def line() -> Any:
    c = LineCell()
    yield c
    c.close()


def _panel(line: LineCell) -> tuple[IoPanel, Session, _Client, CellLink]:
    link = CellLink(fake_factory(line))
    link.step()
    wait_for(lambda: link.connected, what="the first state")
    session = Session(link, 7, local_pendant=False)
    client = _Client()
    ctx = Ctx(client, session, link, _App())  # type: ignore[arg-type]
    return IoPanel(ctx, _Gui()), session, client, link  # type: ignore[arg-type]


def _press(panel: IoPanel, session: Session, signal: str, action: str) -> None:
    panel.signal.value = signal
    panel.buttons[action].clicked(SimpleNamespace(client_id=session.client_id))


def _refresh(panel: IoPanel, link: CellLink) -> str:
    panel.update(link.latest()[1])
    return str(panel.table.content)


def test_a_viewer_sees_the_signals_but_no_force_controls_and_is_refused(line: LineCell) -> None:
    panel, session, client, link = _panel(line)
    html = _refresh(panel, link)
    assert 'data-signal="part_present"' in html and 'data-forced="0"' in html
    assert panel.signal.options[0] == "chamber_ready.drying"  # inputs first, by name
    assert set(panel.signal.options) == set(line.io)
    assert not panel.signal.visible and panel.note.visible
    assert not any(b.visible for b in panel.buttons.values())
    _press(panel, session, "part_present", "Force off")  # what a forged message would do
    assert client.notes[-1][0] == "Refused"
    assert "force part_present refused: the viewer role" in client.notes[-1][1]
    assert not line.forced and line.io["part_present"]


def test_an_engineer_forces_only_with_control_and_releases(line: LineCell) -> None:
    panel, session, client, link = _panel(line)
    session.login("eve", "secret")
    _refresh(panel, link)
    assert all(b.visible and b.disabled for b in panel.buttons.values())  # no control yet
    _press(panel, session, "part_present", "Force off")
    assert "does not hold control" in client.notes[-1][1]
    assert not line.forced
    session.take_control()
    wait_for(session.holds_lease, what="the state to show the lease")
    _refresh(panel, link)
    assert not any(b.disabled for b in panel.buttons.values()) and not panel.note.visible
    _press(panel, session, "part_present", "Force off")
    assert client.notes[-1] == ("force part_present", "part_present forced off")
    assert line.forced == {"part_present"} and not line.io["part_present"]
    wait_for(lambda: 'data-forced="1"' in _refresh(panel, link), what="the forced row")
    row = str(panel.table.content).split('data-signal="part_present"')[1].split("</tr>")[0]
    assert 'data-state="false"' in row and 'data-forced="true"' in row
    _press(panel, session, "part_present", "Release")
    assert client.notes[-1] == ("release part_present", "part_present released")
    wait_for(lambda: 'data-forced="0"' in _refresh(panel, link), what="the released row")
    # a signal the cell does not know is refused by the panel's guard before any call
    _press(panel, session, "no_such", "Force on")
    assert "Signal = 'no_such' is not one of" in client.notes[-1][1]
    session.close()


def test_the_table_is_sent_again_only_when_a_signal_changes(line: LineCell) -> None:
    panel, _, _, link = _panel(line)
    sets: list[str] = panel.table.sent
    state = link.latest()[1]
    for _ in range(5):
        panel.update(dict(state or {}, t=1.0))
    assert len(sets) == 1
    changed = dict(state or {})
    changed["io"] = dict(changed["io"], part_present=False)
    panel.update(changed)
    assert len(sets) == 2 and 'data-signal="part_present" data-direction="input" ' \
        'data-state="false"' in sets[-1]
    panel.update(None)
    assert NO_SIGNALS in panel.signal.options


# -- the part -----------------------------------------------------------------------------
def test_the_part_stands_on_its_station_table() -> None:
    height = float(meshes.part().bounds[1][2])
    for place in ("load", "unload"):
        station = station_of(CELL, place)
        assert station is not None and station.name == place
        pose = set_down_pose(station, height)
        vertices = np.asarray(meshes.part().vertices) @ pose[:3, :3].T + pose[:3, 3]
        # its lowest point touches the table top; all of it is inside the station, above it
        assert vertices[:, 1].min() == pytest.approx(meshes.table_top_y(station), abs=1e-9)
        assert np.all((vertices[:, 0] > station.x[0]) & (vertices[:, 0] < station.x[1]))
        assert np.all((vertices[:, 2] > station.z[0]) & (vertices[:, 2] < station.z[1]))
        assert vertices[:, 1].max() < station.y[1]
    assert np.allclose(SET_DOWN @ [0.0, 0.0, 1.0], [0.0, -1.0, 0.0])
    assert station_of(CELL, "gripper") is None and station_of(CELL, "none") is None


def test_picking_up_or_putting_down_the_part_does_not_move_it() -> None:
    """The part set down is where the gripper holds it at the example recipes' pick and place
    points: TCP at PCS (0, -150, 0) of the station, wrist down (phi 90 deg), tool z 120 mm."""
    zero_tool = DEFAULT_PARAMS.with_tool((0.0,) * 6)
    height = float(meshes.part().bounds[1][2])
    for place in ("load", "unload"):
        station = CELL.places[place]
        top = np.array(station.top_centre)
        down = tcp_pose(np.array([*top, math.pi / 2, 0.0, 0.0, 0.0]), zero_tool)[:3, :3]
        platform = np.eye(4)
        platform[:3, :3] = down
        platform[:3, 3] = top + np.array([0.0, -0.15, 0.0]) - 0.12 * down[:, 2]  # TCP 120 mm out
        held = platform @ _translation(0.0, 0.0, part_offset(ROBOT))  # the carried node
        assert np.allclose(set_down_pose(station, height), held, atol=1e-9)


def _translation(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def test_a_line_with_other_station_names_uses_the_first_and_last_station() -> None:
    def place(name: str, kind: str, z0: float) -> Place:
        return Place(name, kind, (-1.9, -0.7), (-0.4, 0.9), (z0, z0 + 0.8))

    cell = Cell({"out": place("out", "station", 5.0), "wash": place("wash", "chamber", 2.0),
                 "in": place("in", "station", 0.2)})
    assert station_of(cell, "load").name == "in"  # type: ignore[union-attr]
    assert station_of(cell, "unload").name == "out"  # type: ignore[union-attr]
    assert station_of(Cell({}), "load") is None


class _Node:
    def __init__(self, visible: bool = True) -> None:
        self.assigned: list[tuple[str, Any]] = []
        self.__dict__["visible"] = visible

    def __setattr__(self, key: str, value: Any) -> None:
        if key != "assigned":
            self.assigned.append((key, value))
        self.__dict__[key] = value


class _Scene:
    def __init__(self) -> None:
        self.node = _Node(visible=False)

    def add_mesh_simple(self, name: str, *_: Any, **__: Any) -> _Node:
        assert name == "/cell/part"
        return self.node


def test_the_part_moves_only_when_its_place_changes() -> None:
    scene, carried = _Scene(), _Node()
    view = PartView(scene, CELL, carried)  # type: ignore[arg-type]
    placed = scene.node
    assert not view.update({"cycles": 0}) and carried.visible  # no place said: as drawn
    assert view.update({"part": "load", "cycles": 0})
    assert placed.visible and not carried.visible
    load_position = np.array(placed.position)
    assert load_position[2] == pytest.approx(np.mean(CELL.places["load"].z))
    assert np.allclose(rotation_from_wxyz(placed.wxyz), SET_DOWN)
    n = len(placed.assigned) + len(carried.assigned)
    for _ in range(10):
        assert not view.update({"part": "load", "cycles": 0, "parts_per_hour": None})
    assert len(placed.assigned) + len(carried.assigned) == n  # nothing sent
    assert view.update({"part": "gripper"})
    assert carried.visible and not placed.visible
    assert view.update({"part": "unload"})
    assert placed.visible and not carried.visible
    assert placed.position[2] == pytest.approx(np.mean(CELL.places["unload"].z))
    assert view.update({"part": "none"})
    assert not placed.visible and not carried.visible
    assert not view.update({"part": "elsewhere"}) and not view.update(None)
    assert part_place({"part": "load"}) == "load" and part_place({"part": 3}) is None


# -- media and the scene ------------------------------------------------------------------
def test_media_on_joins_the_outputs_and_the_recipe_spray() -> None:
    io = {"spray.washing": False, "air.drying": True, "dryer.drying": True,
          "part_present": True, "gripper": True}
    assert media_on(None, False, io) == {("air", "drying"), ("dryer", "drying")}
    assert ("spray", "washing") in media_on("washing", {"top": True}, io)
    assert media_on("washing", {"top": False}, None) == set()


def test_the_scene_draws_the_part_and_the_media_from_the_state() -> None:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        view = SceneView(server, DEFAULT_PARAMS, CELL)
        joints = [600.0, 10.0, 80.0, -20.0, 63.6387, 63.6387, 63.6387]
        io = _line_io()
        base = {"joints": joints, "state": "standby", "program": {}}
        view.apply_state({**base, "t": 1.0})  # a cell without a line model: part at the TCP
        assert view.robot.part.visible and not view.part.placed.visible
        io["air.drying"] = io["rinse.rinsing"] = True
        view.apply_state({**base, "t": 1.1, "io": io,
                          "line": {"cycles": 0, "parts_per_hour": None, "part": "load"}})
        assert view.part.placed.visible and not view.robot.part.visible
        shown = {key for key, handle in view.cells._media.items() if handle.visible}
        assert shown == {("air", "drying"), ("rinse", "rinsing")}
        assert "air on" in view.cells._labels["drying"].text
        view.apply_state({**base, "t": 1.2, "io": dict(io, **{"air.drying": False}),
                          "line": {"cycles": 0, "parts_per_hour": None, "part": "gripper"}})
        assert view.robot.part.visible and not view.part.placed.visible
        assert not view.cells._media[("air", "drying")].visible
        assert view.cells._labels["drying"].text == "drying (chamber)"
    finally:
        server.stop()


# -- the status bar -----------------------------------------------------------------------
def test_the_status_bar_shows_cycles_and_parts_per_hour() -> None:
    html = line_html({"cycles": 12, "parts_per_hour": 45.04, "part": "gripper"})
    assert 'data-cycles="12"' in html and 'data-pph="45.0"' in html
    assert "<b>12</b> cycles" in html and "part in the gripper" in html
    first = line_html({"cycles": 0, "parts_per_hour": None, "part": "load"})
    assert 'data-pph="-"' in first and "part on the load station" in first
    assert "no line model" in line_html(None)
    state = {"state": "standby", "mode": "t1", "control": {}, "program": {},
             "line": {"cycles": 2, "parts_per_hour": 30.0, "part": "none"}}
    assert 'class="ag-cycle" data-cycles="2"' in status_html(state, "", "viewer", "h")


def test_directions_come_from_io_list_when_the_cell_answers(line: LineCell) -> None:
    line.io["door_closed"] = True  # an input the naming rule does not know
    line.directions["door_closed"] = "input"
    panel, _, _, link = _panel(line)
    html = _refresh(panel, link)  # the panel asks io/list for the new names (here at once)
    assert panel._directions["door_closed"] == "input"
    html = _refresh(panel, link)
    assert 'data-signal="door_closed" data-direction="input"' in html
    assert html.index('data-signal="door_closed"') < html.index('data-signal="gripper"')
