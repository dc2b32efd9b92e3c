"""An in-process stand-in for the cell behind the API client, for fast HMI tests.

:class:`FakeCell` simulates just enough (joint jog with a 200 ms renewal watchdog, the control
lease, E-stop latching, points, a toy recipe run) to exercise the HMI's logic without the
controller and the drive processes. :class:`FakeAgebot` has the interface of
:class:`server.client.Agebot` that the HMI uses (mm, deg, s). The browser tests that must show
the real behaviour run against ``agebot serve`` instead.
"""

from __future__ import annotations

import contextlib
import math
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

from agebot_core.kinematics import forward_kinematics, tcp_pose
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS
from agebot_core.units import joints_from_display, x_to_display

HOME = [600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639]
JOG_MAX = [250.0, 20.0, 20.0, 20.0, 50.0, 50.0, 50.0]
"""Jog velocity at 100 % per axis [mm/s or deg/s]."""


class FakeApiError(RuntimeError):
    """Same shape as server.client.AgebotApiError."""

    def __init__(self, verb: str, message: str, reply: dict[str, Any] | None = None) -> None:
        super().__init__(f"{verb}: {message}")
        self.verb = verb
        self.reply = reply or {}


class FakeCell:
    """The simulated cell: one state, published at ``rate`` Hz to every subscriber."""

    def __init__(self, rate: float = 50.0, users: dict[str, tuple[str, str]] | None = None
                 ) -> None:
        self.rate = rate
        self.joints = list(HOME)
        self.velocity = [0.0] * 7
        self.state = "disabled"
        self.estop = False
        self.override = 100.0
        self.mode = "auto"  # reported and set; the fake jogs in either mode
        self.holder: str | None = None
        self.token: str | None = None
        self.jog: tuple[int, float] | None = None
        self.jog_deadline = 0.0
        self.points: dict[str, dict[str, Any]] = {}
        self.recipes: dict[str, str] = {}
        self.runs: list[dict[str, Any]] = []
        self.users = users or {}
        self.program: dict[str, Any] = {"kind": "idle"}
        self.run_plan: list[float] = []
        self.run_t0 = 0.0
        self.alarms: list[dict[str, Any]] = []
        self.log: list[tuple[float, str, dict[str, Any]]] = []
        self.alive = True
        self._subs: list[Callable[[dict[str, Any]], None]] = []
        self._events: list[Callable[[dict[str, Any]], None]] = []
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="fake-cell")
        self._thread.start()

    def close(self) -> None:
        """Stop the simulation."""
        self._stop.set()
        self._thread.join(timeout=2.0)

    def snapshot(self) -> dict[str, Any]:
        """The state publication (agebot.state/1 subset)."""
        with self._lock:
            theta = joints_from_display(self.joints)
            x = forward_kinematics(theta, DEFAULT_PARAMS)
            tcp = tcp_pose(x, DEFAULT_PARAMS)
            return {
                "schema": "agebot.state/1", "t": time.time(), "robot_id": "agebot1",
                "mode": self.mode, "state": self.state, "joints": list(self.joints),
                "joints_cmd": list(self.joints), "joint_velocities": list(self.velocity),
                "X": [float(v) for v in x_to_display(x)], "X_cmd": None,
                "tcp": {"position": [float(v) * 1000 for v in tcp[:3, 3]],
                        "rotation_xyz": [0.0, 0.0, 0.0]},
                "elbow": 1, "override": self.override, "estop": self.estop,
                "enabled": self.state in ("standby", "moving", "stopping"),
                "control": {"holder": self.holder}, "program": dict(self.program),
                "drives": [{"axis": a, "state": "Operation enabled", "statusword": 0x1237,
                            "fault": "", "following_error": 0.01, "following_window": 1.0,
                            "position": self.joints[i], "velocity": self.velocity[i],
                            "current": 0.2, "alive": True} for i, a in enumerate(AXIS_NAMES)],
                "alarms": list(self.alarms), "deadline_misses": 0,
            }

    def _emit(self, kind: str, **fields: Any) -> None:
        event = {"schema": "agebot.event/1", "t": time.time(), "kind": kind, **fields}
        for cb in list(self._events):
            with contextlib.suppress(Exception):
                cb(event)

    def _run(self) -> None:
        dt = 1.0 / self.rate
        while not self._stop.wait(dt):
            with self._lock:
                now = time.monotonic()
                if self.jog is not None and now > self.jog_deadline:
                    self.jog = None
                    self.log.append((now, "watchdog", {}))
                self.velocity = [0.0] * 7
                if self.jog is not None and self.state in ("standby", "moving"):
                    i, v = self.jog
                    self.velocity[i] = v * JOG_MAX[i] * self.override / 100.0
                    self.joints[i] += self.velocity[i] * dt
                    self.state = "moving"
                elif self.run_plan and self.state in ("standby", "moving"):
                    if not self.program.get("paused"):
                        self._recipe_step(dt)
                elif self.state == "moving":
                    self.state = "standby"
                    if self.program.get("kind") == "jog":
                        self.program = {"kind": "idle"}
            if self.alive:
                state = self.snapshot()
                for cb in list(self._subs):
                    with contextlib.suppress(Exception):
                        cb(state)

    def _recipe_step(self, dt: float) -> None:
        target = self.run_plan[0]
        d = target - self.joints[0]
        step = math.copysign(min(abs(d), 400.0 * dt), d)
        self.joints[0] += step
        self.velocity[0] = step / dt
        self.state = "moving"
        if abs(target - self.joints[0]) < 1e-6:
            self.run_plan.pop(0)
            done = self.program["steps"] - len(self.run_plan)
            self.program.update(step=done, progress=done / self.program["steps"])
            if not self.run_plan:
                self.runs.insert(0, {"id": len(self.runs) + 1, "recipe_name":
                                     self.program["recipe"], "outcome": "completed",
                                     "started_unix_s": time.time(), "cycle_time_s": 1.0})
                self.program = {"kind": "idle"}
                self.state = "standby"
                self._emit("recipe_end")

    # -- API ------------------------------------------------------------------------------
    def lease_ok(self, token: str | None, verb: str) -> None:
        if self.token is None or token != self.token:
            raise FakeApiError(verb, f"{verb} needs the control lease (held by {self.holder!r})")

    def handle(self, verb: str, token: str | None, **p: Any) -> dict[str, Any]:
        with self._lock:
            self.log.append((time.monotonic(), verb, p))
            if not self.alive:
                raise FakeApiError(verb, "no reply (cell down)")
            if verb == "state":
                return {"ok": True, "state": self.snapshot()}
            if verb == "estop":
                self.estop, self.state, self.jog, self.run_plan = True, "estop", None, []
                self.program = {"kind": "idle"}
                return {"ok": True}
            if verb == "control/acquire":
                if self.holder is not None and self.holder != p["holder"]:
                    raise FakeApiError(verb, f"control is held by {self.holder!r}")
                self.holder, self.token = p["holder"], secrets.token_hex(6)
                return {"ok": True, "lease": self.token}
            if verb == "control/release":
                self.lease_ok(token, verb)
                self.holder = self.token = None
                self.jog = None
                return {"ok": True}
            if verb == "login":
                user = self.users.get(p["user"])
                if user is None or user[0] != p["password"]:
                    raise FakeApiError(verb, "wrong user or password")
                return {"ok": True, "role": user[1]}
            if verb == "frames/list":
                return {"ok": True, "frames": {}}
            if verb == "auth/whoami":  # an anonymous caller: a local pendant without users
                return {"ok": True, "role": "viewer" if self.users else "operator"}
            if verb == "logout":
                return {"ok": True}
            if verb == "points/list":
                return {"ok": True, "points": list(self.points.values())}
            if verb == "points/save":
                frame = p["frame"]
                values = (list(self.joints) if frame == "ACS" else
                          self.snapshot()["X"])
                if frame == "PCS":
                    values = [values[0] + 1300.0, values[1] - 900.0, values[2] - 1700.0,
                              *values[3:]]
                self.points[p["name"]] = {"name": p["name"], "frame": frame, "pcs": p.get("pcs"),
                                          "values": values}
                self._emit("point_saved", name=p["name"])
                return {"ok": True}
            if verb == "recipes/list":
                return {"ok": True, "recipes": [{"name": n} for n in self.recipes]}
            if verb == "recipes/runs":
                return {"ok": True, "runs": list(self.runs)}
            if verb in ("recipes/upload", "recipes/check"):
                return self._check(verb, p["text"])
            if verb == "recipes/preview":
                return {"ok": True, "path_mm": [[-1000, 1400, z] for z in (600, 1700, 2900)]}
            if verb == "jog" and p.get("stop"):
                self.jog = None
                self.program = {"kind": "idle"}
                return {"ok": True}
            # everything below moves the robot or changes the cell
            self.lease_ok(token, verb)
            if verb == "enable":
                if self.estop:
                    raise FakeApiError(verb, "E-stop is latched: reset first")
                self.state = "standby"
                return {"ok": True}
            if verb == "reset":
                self.estop = False
                self.state = "disabled"
                self.alarms = []
                return {"ok": True}
            if verb == "disable":
                self.state = "disabled"
                return {"ok": True}
            if verb == "mode":
                self.mode = p["mode"]
                return {"ok": True, "mode": self.mode}
            if verb == "jog":
                if self.state not in ("standby", "moving"):
                    raise FakeApiError(verb, f"jog refused in state {self.state}")
                axis = p["axis"]
                if axis not in AXIS_NAMES:
                    raise FakeApiError(verb, f"axis = {axis!r}: the fake jogs in ACS only")
                self.jog = (AXIS_NAMES.index(axis), float(p["velocity"]))
                self.jog_deadline = time.monotonic() + 0.2
                self.program = {"kind": "jog"}
                return {"ok": True}
            if verb == "recipes/run":
                if p["name"] not in self.recipes:
                    raise FakeApiError(verb, f"recipe {p['name']!r} is unknown")
                self.run_plan = [1700.0, 2900.0, 4100.0, 600.0]
                self.program = {"kind": "recipe", "recipe": p["name"], "step": 0, "steps": 4,
                                "progress": 0.0, "chamber": "washing", "spray": True}
                self.state = "moving"
                return {"ok": True}
            if verb == "recipes/abort":
                self.run_plan = []
                self.program = {"kind": "idle"}
                return {"ok": True}
            return {"ok": True}

    def _check(self, verb: str, text: str) -> dict[str, Any]:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            line = mark.line + 1 if mark is not None else 1
            check = {"ok": False, "errors": [{"line": line, "column": 1, "path": "",
                                              "message": str(getattr(exc, "problem", exc))}],
                     "warnings": []}
            raise FakeApiError(verb, f"line {line}: not valid YAML",
                               {"ok": False, "check": check}) from exc
        name = data.get("recipe") if isinstance(data, dict) else None
        if not name:
            check = {"ok": False, "errors": [{"line": 1, "column": 1, "path": "recipe",
                                              "message": "missing"}], "warnings": []}
            raise FakeApiError(verb, "recipe: missing", {"ok": False, "check": check})
        if verb == "recipes/upload":
            self.recipes[name] = text
            self._emit("recipe_uploaded", name=name)
        return {"ok": True, "recipe": name, "check": {"ok": True, "errors": [], "warnings": [],
                                                      "cycle_time_s": 12.0,
                                                      "chambers": {"washing": 4.0}}}


class FakeAgebot:
    """One client connection to a :class:`FakeCell` (the HMI's view of server.client.Agebot)."""

    def __init__(self, cell: FakeCell, name: str) -> None:
        self.cell = cell
        self.name = name
        self._lease: str | None = None
        self.closed = False

    def close(self) -> None:
        self.closed = True

    def call(self, verb: str, **payload: Any) -> dict[str, Any]:
        if self.closed:
            raise FakeApiError(verb, "client closed")
        return self.cell.handle(verb, self._lease, **payload)

    def state(self) -> dict[str, Any]:
        return self.call("state")["state"]

    def subscribe_state(self, callback: Callable[[dict[str, Any]], None]) -> Any:
        self.cell._subs.append(callback)
        return _Sub(self.cell._subs, callback)

    def subscribe_events(self, callback: Callable[[dict[str, Any]], None]) -> Any:
        self.cell._events.append(callback)
        return _Sub(self.cell._events, callback)

    def acquire(self, holder: str | None = None) -> dict[str, Any]:
        reply = self.call("control/acquire", holder=holder or self.name)
        self._lease = reply["lease"]
        return reply

    def release(self) -> None:
        if self._lease is not None:
            try:
                self.call("control/release")
            finally:
                self._lease = None

    def enable(self) -> dict[str, Any]:
        return self.call("enable")

    def disable(self) -> dict[str, Any]:
        return self.call("disable")

    def reset(self) -> dict[str, Any]:
        return self.call("reset")

    def stop(self) -> dict[str, Any]:
        return self.call("stop")

    def estop(self) -> dict[str, Any]:
        return self.call("estop")

    def set_override(self, percent: float) -> dict[str, Any]:
        return self.call("override", value=percent)

    def set_mode(self, mode: str) -> dict[str, Any]:
        return self.call("mode", mode=mode)

    def jog_renew(self, axis: str, velocity: float, frame: str = "ACS",
                  pcs: str | None = None) -> dict[str, Any]:
        return self.call("jog", axis=axis, velocity=velocity, frame=frame, pcs=pcs)

    def jog_stop(self) -> dict[str, Any]:
        return self.call("jog", stop=True, axis="", velocity=0.0)

    def jog_step(self, axis: str, step: float, frame: str = "ACS", pcs: str | None = None,
                 wait: bool = False) -> dict[str, Any]:
        return self.call("jog", axis=axis, step=step, frame=frame, pcs=pcs)

    def move_ptp(self, target: Any, frame: str = "ACS", pcs: str | None = None,
                 speed: float = 0.5, wait: bool = True) -> dict[str, Any]:
        return self.call("move", type="ptp", target=target, frame=frame)

    def move_lin(self, target: Any, frame: str = "MCS", pcs: str | None = None,
                 speed: float = 100.0, wait: bool = True) -> dict[str, Any]:
        return self.call("move", type="lin", target=target, frame=frame)

    def save_point(self, name: str, frame: str = "MCS", pcs: str | None = None
                   ) -> dict[str, Any]:
        return self.call("points/save", name=name, frame=frame, pcs=pcs)

    def list_points(self) -> list[dict[str, Any]]:
        return list(self.call("points/list")["points"])

    def delete_point(self, name: str) -> dict[str, Any]:
        return self.call("points/delete", name=name)

    def rename_point(self, old: str, new: str) -> dict[str, Any]:
        return self.call("points/rename", name=old, new_name=new)

    def upload_recipe(self, text: str) -> dict[str, Any]:
        return self.call("recipes/upload", text=text)

    def check_recipe(self, text: str) -> dict[str, Any]:
        return self.call("recipes/check", text=text)

    def list_recipes(self) -> list[dict[str, Any]]:
        return list(self.call("recipes/list")["recipes"])

    def recipe_runs(self) -> list[dict[str, Any]]:
        return list(self.call("recipes/runs")["runs"])

    def preview_recipe(self, name: str) -> dict[str, Any]:
        return self.call("recipes/preview", name=name)

    def run_recipe(self, name: str, step_mode: bool = False, wait: bool = False
                   ) -> dict[str, Any]:
        return self.call("recipes/run", name=name, step_mode=step_mode)

    def pause(self) -> dict[str, Any]:
        return self.call("recipes/pause")

    def resume(self) -> dict[str, Any]:
        return self.call("recipes/resume")

    def abort(self) -> dict[str, Any]:
        return self.call("recipes/abort")

    def step(self) -> dict[str, Any]:
        return self.call("recipes/step")

    def login(self, user: str, password: str) -> dict[str, Any]:
        return self.call("login", user=user, password=password)

    def logout(self) -> dict[str, Any]:
        return self.call("logout")

    def drives_restart(self, axis: str) -> dict[str, Any]:
        return self.call("drives/restart", axis=axis)

    def inject_fault(self, axis: str, fault: str) -> dict[str, Any]:
        return self.call("drives/inject_fault", axis=axis, fault=fault)

    def trace_csv(self) -> str:
        return "t,d1\n0,600\n"


class _Sub:
    def __init__(self, registry: list[Any], callback: Any) -> None:
        self._registry = registry
        self._callback = callback

    def close(self) -> None:
        with contextlib.suppress(ValueError):
            self._registry.remove(self._callback)


def fake_factory(cell: FakeCell) -> Callable[[str], FakeAgebot]:
    """Client factory for :class:`server.hmi.link.CellLink` on a fake cell."""
    return lambda name: FakeAgebot(cell, name)


