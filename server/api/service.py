"""The public Zenoh API: queryables ``agebot/<id>/api/<verb>`` (docs/api.md).

JSON in, JSON out, mm and degrees. Every reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": "<message naming the field, the value and the limit>"}``. Every verb
declares the least role it needs (:mod:`server.roles`, the caller's from its ``login`` token,
:mod:`server.api.auth`); motion verbs also need the control lease (``control/acquire``).
``estop``, ``stop`` and reads are open to every client.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, cast

import numpy as np
import zenoh

from agebot_core.errors import AgebotError
from agebot_core.frames import Cell, Frame, x_from_mcs, x_to_mcs
from agebot_core.kinematics import forward_kinematics, inverse_kinematics, limit_message
from agebot_core.params import AXIS_NAMES, X_NAMES, RobotParams
from agebot_core.units import joints_from_display, joints_to_display, x_from_display, x_to_display
from server.api import moves
from server.api.auth import LOCAL_PENDANT_USER, Authenticator, Caller
from server.api.history import AlarmRecorder, HistoryVerbs
from server.api.io_verbs import IoVerbs
from server.api.lease import ControlLease
from server.api.validate import (
    ApiError,
    axis_index,
    flag,
    frame_and_names,
    number,
    optional_text,
    parse_payload,
    show,
    text,
    vector,
)
from server.bus import codecs, keys
from server.bus.realtime import leave_realtime_class
from server.controller.controller import MODES, Controller, ControllerError
from server.roles import ROLES, Role
from server.store import NAME_PATTERN, Store, StoreError

FAULTS = {"overcurrent": codecs.Injection.OVERCURRENT,
          "encoder_freeze": codecs.Injection.ENCODER_FREEZE,
          "following_error": codecs.Injection.FOLLOWING_ERROR}
MAX_WAIT_S = 3600.0
INLINE_VERBS = frozenset({"state", "alarms"})
"""Verbs answered on Zenoh's callback thread, without the hop to a worker: they only copy the
last state snapshot (one thread wake-up less on the way of ``api/state``)."""


class EncodedJson(str):
    """A reply value that is JSON text already: the reply carries it as it is (the state,
    encoded once per snapshot, is not encoded again for every ``api/state`` query)."""


class EncodedReply(str):
    """A whole ``{"ok": true, ...}`` reply that is JSON text already: a handler may return one
    instead of a dict (``api/state``'s, made once per snapshot and holder)."""


Handler = Callable[[dict[str, Any]], "dict[str, Any] | EncodedReply"]


def encode_reply(reply: dict[str, Any]) -> str:
    """A handler's reply as JSON text; :class:`EncodedJson` values are spliced in verbatim."""
    encoded = {k: v for k, v in reply.items() if isinstance(v, EncodedJson)}
    text = json.dumps({k: v for k, v in reply.items() if k not in encoded}, allow_nan=False,
                      default=_json_default)
    if not encoded:
        return text
    spliced = "".join(f", {json.dumps(k)}: {v}" for k, v in encoded.items())
    return f"{text[:-1]}{spliced}}}" if text != "{}" else f"{{{spliced[2:]}}}"


class ApiService:
    """Serves the API of one robot from the controller process."""

    def __init__(self, session: zenoh.Session, robot_id: str, controller: Controller,
                 store: Store, params: RobotParams, cell: Cell,
                 restart_drive: Callable[[str], dict[str, Any]] | None = None,
                 recipes: Any = None, local_pendant: bool = False,
                 alarm_history: AlarmRecorder | None = None) -> None:
        self.session = session
        self.robot_id = robot_id
        self.ctl = controller
        self.store = store
        self.p = params
        self.cell = cell
        self._restart_drive = restart_drive
        self.recipes = recipes
        self.alarm_history = alarm_history
        self.lease = ControlLease(on_expire=self._lease_expired)
        self.auth = Authenticator(store, local_pendant)
        self.handlers: dict[str, tuple[Handler, bool, Role]] = {}
        """verb -> (handler, needs the lease, least role)."""
        self._state_json: tuple[int, str | None, str, EncodedReply] | None = None
        """(snapshot number, holder, JSON, whole ``api/state`` reply) of the last
        :meth:`state_json`."""
        self._register()
        self._prefix = keys.api_key(robot_id, "state").rsplit("/", 1)[0] + "/"
        # started by the queryable's Zenoh thread (SCHED_RR): the workers plan in CFS
        self._pool = ThreadPoolExecutor(max_workers=16, thread_name_prefix="agebot-api",
                                        initializer=leave_realtime_class)
        self._queryable = session.declare_queryable(keys.api_wildcard(robot_id), self._on_query)
        self._watchdog = threading.Thread(target=self._watch_lease, daemon=True,
                                          name="agebot-lease")
        self._stop = threading.Event()
        self._watchdog.start()

    def close(self) -> None:
        """Undeclare the queryable."""
        self._stop.set()
        self._queryable.undeclare()
        self._pool.shutdown(wait=False, cancel_futures=True)

    # -- dispatch ---------------------------------------------------------------------------
    def _register(self) -> None:
        """Every verb with its handler, whether it needs the control lease, and its least role
        (:mod:`server.roles`): reads, ``stop`` and ``estop`` are open to every client."""
        history = HistoryVerbs(self.store, self.alarm_history)
        verbs: dict[str, tuple[Handler, bool, Role]] = {
            "state": (self.v_state, False, "viewer"), "alarms": (self.v_alarms, False, "viewer"),
            "alarms/history": (history.v_alarms_history, False, "viewer"),
            "audit/list": (history.v_audit_list, False, "engineer"),
            "estop": (self.v_estop, False, "viewer"), "stop": (self.v_stop, False, "viewer"),
            "control/status": (self.v_control_status, False, "viewer"),
            "control/release": (self.v_release, False, "viewer"),
            "control/acquire": (self.v_acquire, False, "operator"),
            "control/renew": (self.v_renew, False, "operator"),
            "points/list": (self.v_points_list, False, "viewer"),
            "points/get": (self.v_points_get, False, "viewer"),
            "frames/list": (self.v_frames_list, False, "viewer"),
            "kinematics/forward": (self.v_forward, False, "viewer"),
            "kinematics/inverse": (self.v_inverse, False, "viewer"),
            "motion/wait": (self.v_motion_wait, False, "viewer"),
            "trace/last": (self.v_trace_last, False, "viewer"),
            "login": (self.v_login, False, "viewer"), "logout": (self.v_logout, False, "viewer"),
            "auth/whoami": (self.v_whoami, False, "viewer"),
            "auth/verbs": (self.v_verbs, False, "viewer"),
            "enable": (self.v_enable, True, "operator"),
            "disable": (self.v_disable, True, "operator"),
            "reset": (self.v_reset, True, "operator"),
            "override": (self.v_override, True, "operator"),
            "mode": (self.v_mode, True, "operator"),
            "jog": (self.v_jog, True, "operator"), "move": (self.v_move, True, "operator"),
            "trace/record": (self.v_trace_record, True, "operator"),
            "drives/restart": (self.v_drive_restart, True, "operator"),
            "points/save": (self.v_points_save, False, "engineer"),
            "points/delete": (self.v_points_delete, False, "engineer"),
            "points/rename": (self.v_points_rename, False, "engineer"),
            "drives/inject_fault": (self.v_inject, True, "engineer"),
            "users/list": (self.v_users_list, False, "admin"),
            "users/add": (self.v_users_add, False, "admin"),
            "users/update": (self.v_users_update, False, "admin"),
            "users/remove": (self.v_users_remove, False, "admin"),
        }
        verbs.update(IoVerbs(self.ctl, self.store).handlers())  # io/list, io/force, io/release
        if self.recipes is not None:
            for verb, entry in self.recipes.handlers().items():
                verbs[f"recipes/{verb}"] = entry
        self.handlers = verbs

    def _on_query(self, query: zenoh.Query) -> None:
        # Zenoh calls back on one thread: a verb that waits (move with wait, enable) must not
        # hold up the others (lease renewals, jogs, E-stop), so each runs on a worker.
        key = str(query.key_expr)
        verb = key[len(self._prefix):] if key.startswith(self._prefix) else key
        raw = query.payload.to_bytes() if query.payload is not None else b""
        if verb in INLINE_VERBS:  # a copy of the last snapshot: no thread hop for it
            self._answer(query, verb, raw)
            return
        self._pool.submit(self._answer, query, verb, raw)

    def _answer(self, query: zenoh.Query, verb: str, raw: bytes) -> None:
        reply = self.dispatch(verb, raw)
        text = reply if isinstance(reply, EncodedReply) else encode_reply(reply)
        try:
            query.reply(query.key_expr, text)
        finally:
            query.drop()

    def dispatch(self, verb: str, raw: bytes) -> dict[str, Any] | EncodedReply:
        """Handle one request; never raises."""
        entry = self.handlers.get(verb)
        if entry is None:
            return {"ok": False, "error": f"unknown verb {verb!r} (known: "
                                          f"{', '.join(sorted(self.handlers))})"}
        handler, needs_lease, role = entry
        try:
            payload = parse_payload(raw)
            caller = self.auth.require(verb, role, _field_of(payload, "token"))
            payload["_caller"] = caller
            payload["_who"] = caller.who(str(payload.get("client", ""))[:64])
            if needs_lease:
                payload["_holder"] = self.lease.check(_field_of(payload, "lease"), verb)
            result = handler(payload)
            return result if isinstance(result, EncodedReply) else {"ok": True, **result}
        except ApiError as exc:
            return {**exc.extra, "ok": False, "error": str(exc)}
        except (ControllerError, StoreError, PermissionError, AgebotError) as exc:
            return {"ok": False, "error": str(exc)}
        except (FutureTimeout, TimeoutError):
            return {"ok": False, "error": f"{verb}: the controller did not answer in time"}
        except Exception as exc:  # a bug must not kill the API; it is reported as such
            return {"ok": False, "error": f"{verb}: internal error {type(exc).__name__}: {exc}"}

    def _lease_expired(self, holder: str) -> None:
        self.ctl.call(lambda: self.ctl.raise_alarm(
            "lease_expired", f"control lease of {holder!r} expired: robot stopped"))
        self.ctl.call(self.ctl.cmd_stop)
        self.store.audit("lease_expired", who=holder)

    def _watch_lease(self) -> None:
        while not self._stop.wait(0.1):
            try:
                self.lease.expire_if_due()
            except Exception:
                continue

    # -- cell state and control -------------------------------------------------------------
    def v_state(self, payload: dict[str, Any]) -> EncodedReply:
        """``{"ok": true, "state": ...}``, made once per snapshot and holder."""
        return self._encoded_state()[1]

    def state_json(self) -> str:
        """The last state snapshot with the control holder, as JSON text.

        Encoded once per snapshot and holder: the state publication and every ``api/state``
        query until the next snapshot (20 ms) send the same text.
        """
        return self._encoded_state()[0]

    def _encoded_state(self) -> tuple[str, EncodedReply]:
        """(the state as JSON text, the ``api/state`` reply that carries it)."""
        number, snapshot = self.ctl.numbered_state()
        holder = self.lease.holder()
        cached = self._state_json
        if cached is not None and cached[:2] == (number, holder):
            return cached[2], cached[3]
        state = {**(snapshot or self.ctl.call(self.ctl.state_payload)),
                 "control": {"holder": holder}}
        text = json.dumps(state, allow_nan=False, default=_json_default)
        reply = EncodedReply(encode_reply({"ok": True, "state": EncodedJson(text)}))
        if snapshot:
            self._state_json = (number, holder, text, reply)
        return text, reply

    def v_alarms(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"alarms": self.ctl.numbered_state()[1].get("alarms", [])}

    def v_acquire(self, payload: dict[str, Any]) -> dict[str, Any]:
        holder = text(payload, "holder", default=payload.get("client"), max_length=64)
        info = self.lease.acquire(holder, _field_of(payload, "lease"))
        self.store.audit("control_acquire", who=holder)
        return {"holder": info.holder, "lease": info.token, "ttl_s": self.lease.ttl}

    def v_release(self, payload: dict[str, Any]) -> dict[str, Any]:
        holder = self.lease.release(_field_of(payload, "lease"))
        self.store.audit("control_release", who=holder)
        return {"released": holder}

    def v_renew(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"holder": self.lease.check(_field_of(payload, "lease"), "control/renew")}

    def v_control_status(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"holder": self.lease.holder()}

    def v_enable(self, payload: dict[str, Any]) -> dict[str, Any]:
        result = self.ctl.call_async(self.ctl.cmd_enable, timeout=15.0)
        self.store.audit("enable", who=payload["_holder"])
        return dict(result)

    def v_disable(self, payload: dict[str, Any]) -> dict[str, Any]:
        self.store.audit("disable", who=payload["_holder"])
        return dict(self.ctl.call(self.ctl.cmd_disable))

    def v_reset(self, payload: dict[str, Any]) -> dict[str, Any]:
        who = payload["_who"] or payload["_holder"]
        result = self.ctl.call(lambda: self.ctl.cmd_reset(who))
        self.store.audit("reset", who=payload["_holder"])
        return dict(result)

    def v_stop(self, payload: dict[str, Any]) -> dict[str, Any]:
        return dict(self.ctl.call(self.ctl.cmd_stop))

    def v_estop(self, payload: dict[str, Any]) -> dict[str, Any]:
        who = payload["_who"] or "unknown"
        result = self.ctl.call(lambda: self.ctl.cmd_estop(who))
        self.store.audit("estop", who=who)
        return dict(result)

    def v_override(self, payload: dict[str, Any]) -> dict[str, Any]:
        value = number(payload, "value", low=0.0, high=100.0, unit="%")
        return dict(self.ctl.call(lambda: self.ctl.cmd_override(value / 100.0)))

    def v_mode(self, payload: dict[str, Any]) -> dict[str, Any]:
        mode = text(payload, "mode", max_length=8)
        if mode not in MODES:
            raise ApiError(f"mode = {mode!r} must be one of {', '.join(MODES)}")
        who = payload["_who"] or "unknown"
        result = dict(self.ctl.call(lambda: self.ctl.cmd_mode(mode, who)))
        self.store.audit("mode", who=who, detail={"mode": mode})
        return result

    # -- jog and move -----------------------------------------------------------------------
    def _pcs(self, name: str | None) -> Frame | None:
        if name is None:
            return None
        # a name the store cannot hold is no stored frame: the cell's refusal names pcs
        stored = self.store.get_frame(name) if re.fullmatch(NAME_PATTERN, name) else None
        if stored is not None:
            ox, oy, oz = (float(v) / 1e3 for v in stored.origin_mm)
            rx, ry, rz = (float(v) for v in np.radians(stored.rotation_deg))
            return Frame(name, (ox, oy, oz), (rx, ry, rz))
        try:
            return self.cell.frame(name)
        except AgebotError as exc:
            raise ApiError(str(exc)) from exc

    def v_jog(self, payload: dict[str, Any]) -> dict[str, Any]:
        holder = payload["_holder"]
        if flag(payload, "stop"):
            return dict(self.ctl.call(self.ctl.cmd_jog_stop))
        frame, pcs_name = frame_and_names(payload, "ACS")
        index = axis_index(frame, payload.get("axis"))
        pcs = self._pcs(pcs_name)
        if payload.get("step") is not None:
            self.ctl.require_jog_mode()
            request = moves.jog_step_request(payload, frame, index, pcs_name, self.p)
            return self._run_move(request, holder)
        velocity = number(payload, "velocity", low=-1.0, high=1.0, unit="of the jog maximum")
        if velocity != 0.0:
            self.ctl.require_jog_mode()
        reach = self.ctl.jog_reach(frame, index, velocity, pcs)  # here, not in the loop
        result = self.ctl.call(lambda: self.ctl.cmd_jog(frame, index, velocity, pcs, holder,
                                                        reach))
        return dict(result)

    def v_move(self, payload: dict[str, Any]) -> dict[str, Any]:
        if "relative" in payload:  # internal to jog steps (moves.jog_step_request)
            raise ApiError("relative is not a field of move: for a relative move use jog with "
                           "step")
        return self._run_move(payload, payload["_holder"])

    def _run_move(self, payload: dict[str, Any], holder: str) -> dict[str, Any]:
        program, label = moves.build_program(
            payload, self.p, self.ctl.current_joints(), self.ctl.elbow, self._pcs, self._point)
        wait = flag(payload, "wait", default=False)
        compiled = self.ctl.compile(program)
        motion = self.ctl.call(lambda: self.ctl.cmd_execute(compiled, "move", label, holder))
        if not wait:
            return {"motion_id": motion.motion_id, "accepted": True}
        timeout = number(payload, "timeout", default=MAX_WAIT_S, low=0.0, high=MAX_WAIT_S,
                         unit="s")
        return self._wait(motion, timeout)

    def _wait(self, motion: Any, timeout: float) -> dict[str, Any]:
        if not motion.done.wait(timeout):
            return {"motion_id": motion.motion_id, "outcome": "running", "waited_s": timeout}
        result = motion.result()
        if result["outcome"] != "done":
            raise ApiError(f"motion {motion.motion_id} {result['outcome']}: "
                           f"{result.get('error') or 'stopped before the end'}")
        return result

    def v_motion_wait(self, payload: dict[str, Any]) -> dict[str, Any]:
        motion_id = text(payload, "motion_id", max_length=32)
        motion = self.ctl.motions.get(motion_id)
        if motion is None:
            raise ApiError(f"motion_id = {motion_id!r} is not a known motion")
        timeout = number(payload, "timeout", default=60.0, low=0.0, high=MAX_WAIT_S, unit="s")
        return self._wait(motion, timeout)

    # -- points and frames ------------------------------------------------------------------
    def _point(self, name: str) -> dict[str, Any]:
        point = self.store.get_point(name)
        if point is None:
            raise ApiError(f"target = {name!r} is not a taught point")
        return point.as_dict()

    def v_points_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"points": [p.as_dict() for p in self.store.list_points()]}

    def v_points_get(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"point": self._point(text(payload, "name", max_length=64))}

    def v_points_save(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        frame, pcs_name = frame_and_names(payload, "MCS")
        pcs = self._pcs(pcs_name)
        who = payload["_who"]
        if payload.get("values") is not None:
            names = AXIS_NAMES if frame == "ACS" else X_NAMES
            values = vector(payload, "values", 7, names)
            self._check_point(frame, values, pcs)
        else:
            joints = self.ctl.current_joints()
            if frame == "ACS":
                values = joints_to_display(joints).tolist()
            else:
                x = forward_kinematics(joints, self.p)
                values = x_to_display(x if pcs is None else x_from_mcs(x, pcs)).tolist()
        elbow = self.ctl.elbow
        with self.store.transaction():
            replaced = self.store.save_point(name, frame, values, pcs=pcs_name,  # type: ignore[arg-type]
                                             elbow=elbow,
                                             who=who)
            self.store.audit("teach", who=who, detail={"name": name, "frame": frame,
                                                       "pcs": pcs_name})
        point = self._point(name)
        self.ctl.emit("point_saved", point=point, replaced=replaced)
        return {"point": point, "replaced": replaced}

    def _check_point(self, frame: str, values: list[float], pcs: Frame | None) -> None:
        if frame == "ACS":
            from agebot_core.kinematics import check_joint_limits

            check_joint_limits(joints_from_display(values), self.p)
        else:
            x = x_from_display(values)
            inverse_kinematics(x if pcs is None else x_to_mcs(x, pcs), self.p, self.ctl.elbow)

    def v_points_delete(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        who = payload["_who"]
        with self.store.transaction():
            if not self.store.delete_point(name):
                raise ApiError(f"name = {name!r} is not a taught point")
            self.store.audit("point_delete", who=who, detail={"name": name})
        return {"deleted": name}

    def v_points_rename(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        new = text(payload, "new_name", max_length=64)
        for field, value in (("name", name), ("new_name", new)):
            if re.fullmatch(NAME_PATTERN, value) is None:  # the store would say "old", "new"
                raise ApiError(f"{field} = {show(value)} must match {NAME_PATTERN}")
        who = payload["_who"]
        with self.store.transaction():
            point = self.store.rename_point(name, new, who=who)
            self.store.audit("point_rename", who=who, detail={"name": name, "new_name": new})
        return {"point": point.as_dict()}

    def v_frames_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        frames = {n: {"origin": [v * 1e3 for v in f.origin],
                      "rotation": np.degrees(f.rotation).tolist(), "source": "cell"}
                  for n, f in self.cell.frames.items()}
        for f in self.store.list_frames():
            frames[f.name] = {"origin": list(f.origin_mm), "rotation": list(f.rotation_deg),
                              "source": "store"}
        return {"frames": frames}

    # -- kinematics -------------------------------------------------------------------------
    def v_forward(self, payload: dict[str, Any]) -> dict[str, Any]:
        values = vector(payload, "joints", 7, AXIS_NAMES)
        try:
            x = forward_kinematics(joints_from_display(values), self.p)
        except AgebotError as exc:  # the core names its own variables (lengths of l1..l3)
            raise ApiError(f"joints = {show(values)}: {exc}") from exc
        except (ValueError, ArithmeticError) as exc:  # far outside the joint ranges (1e308)
            why = limit_message(joints_from_display(values), self.p) or str(exc)
            raise ApiError(f"joints = {show(values)}: no forward kinematics: {why}") from exc
        return {"X": x_to_display(x).tolist(), "units": "mm, deg"}

    def v_inverse(self, payload: dict[str, Any]) -> dict[str, Any]:
        x = x_from_display(vector(payload, "X", 7, X_NAMES))
        elbow = int(number(payload, "elbow", default=1, low=-1, high=1))
        if elbow not in (1, -1):
            raise ApiError(f"elbow = {elbow} must be +1 or -1")
        return {"joints": joints_to_display(inverse_kinematics(x, self.p, elbow)).tolist(),
                "units": "mm, deg"}

    # -- commissioning ----------------------------------------------------------------------
    def v_drive_restart(self, payload: dict[str, Any]) -> dict[str, Any]:
        axis = text(payload, "axis", choices=AXIS_NAMES)
        if self.ctl.state.value in ("moving", "stopping"):
            raise ApiError("drives/restart refused: the robot is moving")
        if self._restart_drive is None:
            raise ApiError("drives/restart: this cell has no supervisor (not started by serve)")
        self.store.audit("drive_restart", who=payload["_holder"], detail={"axis": axis})
        return self._restart_drive(axis)

    def v_inject(self, payload: dict[str, Any]) -> dict[str, Any]:
        axis = text(payload, "axis", choices=AXIS_NAMES)
        fault = text(payload, "fault", choices=tuple(FAULTS))
        value = number(payload, "value", default=0.0)
        self.store.audit("inject_fault", who=payload["_holder"],
                         detail={"axis": axis, "fault": fault})
        index = AXIS_NAMES.index(axis)
        return dict(self.ctl.call(lambda: self.ctl.cmd_inject(index, FAULTS[fault], value)))

    def v_trace_record(self, payload: dict[str, Any]) -> dict[str, Any]:
        on = flag(payload, "on", default=True)
        return dict(self.ctl.call(lambda: self.ctl.cmd_record(on)))

    def v_trace_last(self, payload: dict[str, Any]) -> dict[str, Any]:
        trace = self.ctl.last_trace
        if trace is None:
            raise ApiError("trace/last: no trace recorded yet (record one with trace/record or "
                           "run a recipe)")
        return {"csv": trace.to_csv(), "rows": len(trace)}

    # -- users ----------------------------------------------------------------------------
    def v_login(self, payload: dict[str, Any]) -> dict[str, Any]:
        user = text(payload, "user", max_length=64)
        password = text(payload, "password", max_length=1024)
        login = self.auth.login(user, password)
        if login is None:
            self.store.audit("login_failed", who=user)
            time.sleep(0.2)
            raise ApiError(f"login refused for user = {user!r}: wrong user name or password")
        token, role = login
        self.store.audit("login", who=user, detail={"role": role})
        return {"user": user, "role": role, "token": token}

    def v_logout(self, payload: dict[str, Any]) -> dict[str, Any]:
        user = self.auth.logout(_field_of(payload, "token"))
        if user is not None:
            self.store.audit("logout", who=user)
        return {"user": user}

    def v_whoami(self, payload: dict[str, Any]) -> dict[str, Any]:
        caller: Caller = payload["_caller"]
        return {"user": caller.user or (LOCAL_PENDANT_USER if caller.local_pendant else None),
                "role": caller.role, "local_pendant": caller.local_pendant}

    def v_verbs(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"verbs": {verb: {"role": role, "lease": lease}
                          for verb, (_, lease, role) in sorted(self.handlers.items())}}

    def v_users_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"users": [u.as_dict() for u in self.store.list_users()]}

    def _role_field(self, payload: dict[str, Any]) -> Role:
        return cast(Role, text(payload, "role", choices=ROLES))

    def v_users_add(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        role = self._role_field(payload)
        password = text(payload, "password", max_length=1024)
        who = payload["_who"]
        with self.store.transaction():
            user = self.store.add_user(name, password, role, who=who)
            self.store.audit("user", who=who, detail={"add": name, "role": role})
        return {"user": user.as_dict()}

    def v_users_update(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        role = self._role_field(payload) if payload.get("role") is not None else None
        password = optional_text(payload, "password")
        if role is None and password is None:
            raise ApiError("users/update needs role or password (or both)")
        self._keep_an_admin(name, role)
        who = payload["_who"]
        with self.store.transaction():
            user = self.store.update_user(name, password=password, role=role, who=who)
            self.store.audit("user", who=who, detail={"update": name, "role": role,
                                                      "password": password is not None})
        if password is not None:
            self.auth.logout_user(name)
        return {"user": user.as_dict()}

    def v_users_remove(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        self._keep_an_admin(name, None)
        who = payload["_who"]
        with self.store.transaction():
            if not self.store.delete_user(name):
                raise ApiError(f"name = {name!r} is not a user")
            self.store.audit("user", who=who, detail={"remove": name})
        self.auth.logout_user(name)
        return {"removed": name}

    def _keep_an_admin(self, name: str, new_role: Role | None) -> None:
        """Refuse to remove or demote the last admin (users are managed only by admins)."""
        if new_role == "admin" or self.store.user_role(name) != "admin":
            return
        admins = [u.name for u in self.store.list_users() if u.role == "admin"]
        if admins == [name]:
            raise ApiError(f"name = {name!r} is the last admin: add another admin first (or "
                           "use 'agebot users' on the cell's host)")


def _field_of(payload: dict[str, Any], field: str) -> str | None:
    """A string field of the payload (``lease``, ``token``), or None."""
    value = payload.get(field)
    return value if isinstance(value, str) else None


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


__all__ = ["ApiService", "optional_text"]
