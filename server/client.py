"""Python client of the AGEBOT Zenoh API (``docs/api.md``): what scripts and the HMI use.

Example::

    from server.client import Agebot

    with Agebot(connect="tcp/127.0.0.1:7447", name="my-script") as robot:
        print(robot.state()["state"])
        robot.login("anna", "her password")  # not needed on a local cell without users
        robot.acquire()
        robot.enable()
        robot.move_ptp([1000, 0, 90, 0, 63.6, 63.6, 63.6], frame="ACS", speed=0.3)

Every method speaks mm, degrees and seconds, and raises :class:`AgebotApiError` when the
cell answers ``{"ok": false, "error": ...}`` or does not answer at all.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import zenoh

from server.bus import keys
from server.bus.zenoh_session import is_loopback, open_session

JOG_RENEW_S = 0.05
"""How often :meth:`Agebot.jog` renews a held jog [s] (the cell stops after 200 ms without)."""
DIRECT_LINK_WAIT_S = 0.5
"""How long a new client, as a peer, waits for the controller's liveliness token [s] (~10 ms
with a direct link) before it connects as the router's client instead."""
LEASE_RENEW_S = 0.25
"""How often a held control lease is renewed [s]."""


MOVE_WAIT_S = 60.0
"""How long a waited move waits for its end by default [s] (a T1 move is slow)."""


class AgebotApiError(RuntimeError):
    """The cell refused a request (the message says why) or did not answer."""

    def __init__(self, verb: str, message: str, reply: dict[str, Any] | None = None) -> None:
        super().__init__(f"{verb}: {message}")
        self.verb = verb
        self.reply = reply or {}


class Subscription:
    """A live subscription; :meth:`close` ends it."""

    def __init__(self, subscriber: Any) -> None:
        self._subscriber = subscriber

    def close(self) -> None:
        """Stop receiving."""
        self._subscriber.undeclare()


class Agebot:
    """One connection to one robot of a line.

    Args:
        connect: Zenoh endpoint of a router of the line.
        robot_id: which robot (``agebot/<robot_id>/...``).
        name: how this client is shown as control holder and in the audit log.
        user: Zenoh user name when the cell runs with ``--secure`` (then always the router's
            client; without one, on a loopback endpoint, a peer linked to the controller
            directly where the cell allows it: docs/api.md "Links"). This opens the bus; the
            role of the calls comes from :meth:`login` (docs/security.md).
        password: Zenoh password when the cell runs with ``--secure``.
        timeout: how long to wait for a reply [s].
    """

    def __init__(self, connect: str = "tcp/127.0.0.1:7447", robot_id: str = "agebot1",
                 name: str = "script", user: str | None = None, password: str | None = None,
                 timeout: float = 5.0) -> None:
        self.robot_id = robot_id
        self.name = name
        self.timeout = timeout
        direct = self._direct_session(connect) if user is None else None
        self.session: zenoh.Session = direct or open_session(
            "client", connect=[connect], user=user, password=password)
        """A peer's session linked to the controller directly, or a client's of the router."""
        self._lease: str | None = None
        self._token: str | None = None
        """The token of :meth:`login`: every call carries it (the caller's role)."""
        self._lease_stop = threading.Event()
        self._lease_thread: threading.Thread | None = None

    # -- plumbing -------------------------------------------------------------------------
    def _direct_session(self, connect: str) -> zenoh.Session | None:
        """A peer's session, if the controller's liveliness token reaches it within
        :data:`DIRECT_LINK_WAIT_S`; else None (the caller opens a client's session).

        The token comes with the controller's queryable, so the first query has its route:
        directly, where the controller of an open cell listens on this host (the router's
        gossip says where), or through the router, where the controller is its client. It
        does not come before the controller is up, nor where the controller is a peer that
        this one cannot link to (through a tunnel): a router does not forward between peers.
        """
        if not is_loopback(connect):
            return None
        session = open_session("peer", connect=[connect])
        token = keys.controller_alive_key(self.robot_id)
        deadline = time.monotonic() + DIRECT_LINK_WAIT_S
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in session.liveliness().get(token, timeout=0.1)):
                return session
            time.sleep(0.01)
        session.close()
        return None

    def close(self) -> None:
        """Release control (if held) and close the session."""
        try:
            if self._lease is not None:
                self.release()
        except AgebotApiError:
            pass
        self.session.close()

    def __enter__(self) -> Agebot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def call(self, verb: str, *, reply_within: float = 0.0, **payload: Any) -> dict[str, Any]:
        """Query ``agebot/<id>/api/<verb>`` with a JSON payload; return the reply's fields.

        The held lease, the login's token and this client's name are added to the payload.
        The reply is waited for ``timeout`` seconds, plus the payload's own ``timeout`` (a
        verb that waits for it) or ``reply_within`` (a verb that replies when its motion
        ends).

        Raises:
            AgebotApiError: on ``ok: false``, no reply within ``timeout``, or a bad reply.
        """
        body = {"client": self.name, **payload}
        if self._lease is not None:
            body.setdefault("lease", self._lease)
        if self._token is not None:
            body.setdefault("token", self._token)
        data = json.dumps(body, allow_nan=False)
        # One controller answers: no consolidation, so its reply is handed over as it arrives
        # instead of being held for the query's final message (api_rtt p50 -0.07..0.09 ms)
        replies = self.session.get(keys.api_key(self.robot_id, verb), payload=data,
                                   consolidation=zenoh.ConsolidationMode.NONE,
                                   timeout=self.timeout + float(payload.get("timeout", 0.0))
                                   + reply_within)
        for reply in replies:
            if reply.ok is None:
                err = reply.err
                raise AgebotApiError(verb, "error reply: " + (err.payload.to_string() if err
                                                              else "unknown"))
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError as exc:
                raise AgebotApiError(verb, f"reply is not JSON: {exc}") from exc
            if not answer.get("ok", False):
                raise AgebotApiError(verb, str(answer.get("error", "refused")), answer)
            return dict(answer)
        raise AgebotApiError(verb, f"no reply from robot {self.robot_id!r} within "
                                   f"{self.timeout} s (is 'agebot serve' running?)")

    def _subscribe(self, key: str, callback: Callable[[dict[str, Any]], None]) -> Subscription:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            callback(message)

        return Subscription(self.session.declare_subscriber(key, on_sample))

    # -- watching -------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The cell's state (same payload as the state publication)."""
        return self.call("state")["state"]

    def subscribe_state(self, callback: Callable[[dict[str, Any]], None]) -> Subscription:
        """Call ``callback(state)`` on every state publication (>= 20 Hz)."""
        return self._subscribe(keys.state_key(self.robot_id), callback)

    def subscribe_events(self, callback: Callable[[dict[str, Any]], None]) -> Subscription:
        """Call ``callback(event)`` on every event (alarms, state changes, motions, recipes)."""
        return self._subscribe(keys.events_key(self.robot_id), callback)

    # -- control lease --------------------------------------------------------------------
    def acquire(self, holder: str | None = None) -> dict[str, Any]:
        """Take the control lease (renewed in the background until :meth:`release`)."""
        if holder:
            self.name = holder
        reply = self.call("control/acquire", holder=self.name)
        self._lease = str(reply["lease"])
        self._lease_stop.clear()
        if self._lease_thread is None or not self._lease_thread.is_alive():
            self._lease_thread = threading.Thread(target=self._renew_lease, daemon=True,
                                                  name="agebot-lease")
            self._lease_thread.start()
        return reply

    def release(self) -> None:
        """Give the control lease back."""
        self._lease_stop.set()
        if self._lease is not None:
            try:
                self.call("control/release")
            finally:
                self._lease = None

    def _renew_lease(self) -> None:
        while not self._lease_stop.wait(LEASE_RENEW_S):
            if self._lease is None:
                return
            try:
                self.call("control/renew")
            except AgebotApiError:
                continue

    # -- cell commands --------------------------------------------------------------------
    def enable(self) -> dict[str, Any]:
        """Power the drives (disabled -> standby)."""
        return self.call("enable")

    def disable(self) -> dict[str, Any]:
        """Remove power after a controlled stop."""
        return self.call("disable")

    def reset(self) -> dict[str, Any]:
        """Acknowledge alarms and reset a latched E-stop or error stop (-> disabled)."""
        return self.call("reset")

    def stop(self) -> dict[str, Any]:
        """Controlled, jerk-limited stop along the path."""
        return self.call("stop")

    def estop(self) -> dict[str, Any]:
        """Emergency stop (category 1); latches until :meth:`reset`. Accepted from anyone."""
        return self.call("estop")

    def set_override(self, percent: float) -> dict[str, Any]:
        """Speed override 0..100 %."""
        return self.call("override", value=percent)

    def set_mode(self, mode: str) -> dict[str, Any]:
        """Operating mode ``"auto"`` or ``"t1"`` (at rest; jogs need T1, recipes AUTO or
        step mode)."""
        return self.call("mode", mode=mode)

    # -- jog ------------------------------------------------------------------------------
    def jog_renew(self, axis: str, velocity: float, frame: str = "ACS",
                  pcs: str | None = None) -> dict[str, Any]:
        """Start or renew a continuous jog; ``velocity`` -1..1 of the axis' jog maximum."""
        return self.call("jog", frame=frame, axis=axis, velocity=velocity, pcs=pcs)

    def jog_stop(self) -> dict[str, Any]:
        """End a continuous jog at once (jerk-limited)."""
        return self.call("jog", velocity=0.0, axis="", frame="ACS", stop=True)

    @contextmanager
    def jog(self, axis: str, velocity: float, frame: str = "ACS",
            pcs: str | None = None) -> Iterator[dict[str, Any]]:
        """Hold-to-run jog for the duration of a ``with`` block (renewed every 50 ms)."""
        first = self.jog_renew(axis, velocity, frame, pcs)
        stop = threading.Event()
        errors: list[AgebotApiError] = []

        def renew() -> None:
            while not stop.wait(JOG_RENEW_S):
                try:
                    self.jog_renew(axis, velocity, frame, pcs)
                except AgebotApiError as exc:
                    errors.append(exc)
                    return

        thread = threading.Thread(target=renew, daemon=True, name="agebot-jog")
        thread.start()
        try:
            yield first
        finally:
            stop.set()
            thread.join()
            self.jog_stop()
        if errors:
            raise errors[0]

    def jog_step(self, axis: str, step: float, frame: str = "ACS", pcs: str | None = None,
                 wait: bool = False) -> dict[str, Any]:
        """Incremental jog by ``step`` (mm or deg)."""
        return self.call("jog", frame=frame, axis=axis, step=step, pcs=pcs, wait=wait)

    # -- moves ----------------------------------------------------------------------------
    def move(self, **request: Any) -> dict[str, Any]:
        """Raw ``move`` request (see docs/api.md); a waited one waits up to
        :data:`MOVE_WAIT_S` unless it says its own ``timeout``."""
        if request.get("wait") and request.get("timeout") is None:
            request["timeout"] = MOVE_WAIT_S
        return self.call("move", **request)

    def move_ptp(self, target: Sequence[float] | str, frame: str = "ACS", pcs: str | None = None,
                 speed: float = 0.5, wait: bool = True, elbow: int | None = None
                 ) -> dict[str, Any]:
        """Joint move to ``target`` (7 values or a point name); ``speed`` fraction 0..1."""
        return self.move(type="ptp", target=_target(target), frame=frame, pcs=pcs, speed=speed,
                         wait=wait, elbow=elbow)

    def move_lin(self, target: Sequence[float] | str, frame: str = "MCS", pcs: str | None = None,
                 speed: float = 100.0, wait: bool = True, blend: float = 0.0) -> dict[str, Any]:
        """Straight TCP line to ``target`` at ``speed`` mm/s."""
        return self.move(type="lin", target=_target(target), frame=frame, pcs=pcs, speed=speed,
                         wait=wait, blend=blend)

    def move_circ(self, via: Sequence[float], target: Sequence[float], frame: str = "MCS",
                  pcs: str | None = None, speed: float = 100.0, wait: bool = True
                  ) -> dict[str, Any]:
        """Circular TCP arc through ``via`` to ``target`` at ``speed`` mm/s."""
        return self.move(type="circ", via=list(via), target=_target(target), frame=frame,
                         pcs=pcs, speed=speed, wait=wait)

    def move_nurbs(self, control_points: Sequence[Sequence[float]], degree: int = 3,
                   weights: Sequence[float] | None = None, knots: Sequence[float] | None = None,
                   frame: str = "MCS", pcs: str | None = None, speed: float = 100.0,
                   wait: bool = True) -> dict[str, Any]:
        """NURBS TCP path through the control points (mm) at ``speed`` mm/s."""
        return self.move(type="nurbs", control_points=[list(c) for c in control_points],
                         degree=degree, weights=None if weights is None else list(weights),
                         knots=None if knots is None else list(knots), frame=frame, pcs=pcs,
                         speed=speed, wait=wait)

    def wait_motion(self, motion_id: str, timeout: float = 60.0) -> dict[str, Any]:
        """Wait for a motion accepted with ``wait=False`` to end."""
        return self.call("motion/wait", motion_id=motion_id, timeout=timeout)

    # -- points ---------------------------------------------------------------------------
    def save_point(self, name: str, frame: str = "MCS", pcs: str | None = None,
                   values: Sequence[float] | None = None) -> dict[str, Any]:
        """Teach ``name``: the current position (or ``values``) in ACS, MCS or a PCS."""
        return self.call("points/save", name=name, frame=frame, pcs=pcs,
                         values=None if values is None else list(values))

    def get_point(self, name: str) -> dict[str, Any]:
        """A taught point."""
        return self.call("points/get", name=name)["point"]

    def list_points(self) -> list[dict[str, Any]]:
        """All taught points."""
        return list(self.call("points/list")["points"])

    def delete_point(self, name: str) -> dict[str, Any]:
        """Delete a taught point."""
        return self.call("points/delete", name=name)

    def rename_point(self, old: str, new: str) -> dict[str, Any]:
        """Rename a taught point."""
        return self.call("points/rename", name=old, new_name=new)

    # -- recipes --------------------------------------------------------------------------
    def upload_recipe(self, text: str, timeout: float = 120.0) -> dict[str, Any]:
        """Store a recipe (YAML text) after checking it; returns the check report.

        The check samples the whole recipe: allow ``timeout`` seconds for it.
        """
        return self.call("recipes/upload", text=text, timeout=timeout)

    def check_recipe(self, text: str, timeout: float = 120.0) -> dict[str, Any]:
        """Check a recipe without storing it."""
        return self.call("recipes/check", text=text, timeout=timeout)

    def list_recipes(self) -> list[dict[str, Any]]:
        """Stored recipes (latest version of each)."""
        return list(self.call("recipes/list")["recipes"])

    def recipe_runs(self) -> list[dict[str, Any]]:
        """Run history, newest first."""
        return list(self.call("recipes/runs")["runs"])

    def run_trace(self, run_id: int, points: int = 1000) -> dict[str, Any]:
        """A past run's stored 2 kHz trace, every k-th row (at most ``points``): ``run`` (its
        record), ``columns``, ``rows``, ``samples`` (rows in the file), ``every`` (k)."""
        return self.call("recipes/trace", run=run_id, points=points)

    def preview_recipe(self, name: str) -> dict[str, Any]:
        """The planned TCP path of a stored recipe, ``path_mm``."""
        return self.call("recipes/preview", name=name)

    def run_recipe(self, name: str, step_mode: bool = False, wait: bool = False,
                   timeout: float = 0.0) -> dict[str, Any]:
        """Run a stored recipe; with ``wait`` the reply comes when it ends."""
        return self.call("recipes/run", name=name, step_mode=step_mode, wait=wait,
                         timeout=timeout)

    def pause(self) -> dict[str, Any]:
        """Pause the running program (jerk-limited)."""
        return self.call("recipes/pause")

    def resume(self) -> dict[str, Any]:
        """Resume a paused program."""
        return self.call("recipes/resume")

    def abort(self) -> dict[str, Any]:
        """Abort the running program (controlled stop)."""
        return self.call("recipes/abort")

    def step(self, timeout: float = 60.0) -> dict[str, Any]:
        """In step mode, run the next step; the reply comes when it ends (waited for up to
        ``timeout`` seconds: a T1 step is slow)."""
        return self.call("recipes/step", reply_within=timeout)

    # -- kinematics and commissioning -----------------------------------------------------
    def forward(self, joints: Sequence[float]) -> dict[str, Any]:
        """X (mm, deg) of ``joints`` (mm, deg)."""
        return self.call("kinematics/forward", joints=list(joints))

    def inverse(self, x: Sequence[float], elbow: int = 1) -> dict[str, Any]:
        """Joints (mm, deg) of ``x`` (mm, deg)."""
        return self.call("kinematics/inverse", X=list(x), elbow=elbow)

    def login(self, user: str, password: str) -> dict[str, Any]:
        """Log in as a user of the cell: later calls carry the token and have its role.

        Returns ``{"user", "role", "token"}``.
        """
        reply = self.call("login", user=user, password=password)
        self._token = str(reply["token"])
        return reply

    def logout(self) -> dict[str, Any]:
        """End the login: later calls are anonymous again."""
        try:
            return self.call("logout")
        finally:
            self._token = None

    def whoami(self) -> dict[str, Any]:
        """``{"user", "role", "local_pendant"}``: the role this client's calls have."""
        return self.call("auth/whoami")

    def alarm_history(self, limit: int | None = None, since: float | None = None
                      ) -> list[dict[str, Any]]:
        """Alarms raised, acknowledged and cleared, newest first (``since``: Unix time [s])."""
        return list(self.call("alarms/history", **_history_query(limit, since))["alarms"])

    def audit_log(self, limit: int | None = None, since: float | None = None
                  ) -> list[dict[str, Any]]:
        """The cell's audit log, newest first (the engineer role; ``since``: Unix time [s])."""
        return list(self.call("audit/list", **_history_query(limit, since))["entries"])

    def drives_restart(self, axis: str) -> dict[str, Any]:
        """Restart a dead drive process (only while the robot stands)."""
        return self.call("drives/restart", axis=axis)

    def inject_fault(self, axis: str, fault: str) -> dict[str, Any]:
        """Commissioning: inject ``overcurrent``, ``encoder_freeze`` or ``following_error``."""
        return self.call("drives/inject_fault", axis=axis, fault=fault)

    def io_list(self) -> list[dict[str, Any]]:
        """The simulated line's signals: ``name``, ``direction``, ``state``, ``forced``,
        ``source``."""
        return list(self.call("io/list")["signals"])

    def io_force(self, signal: str, state: bool) -> dict[str, Any]:
        """Commissioning: force ``signal`` to ``state`` until released (engineer, lease)."""
        return self.call("io/force", signal=signal, state=state)

    def io_release(self, signal: str) -> dict[str, Any]:
        """End the forcing of ``signal`` (engineer, lease)."""
        return self.call("io/release", signal=signal)

    def trace_csv(self) -> str:
        """The last run's 2 kHz trace as CSV text."""
        return str(self.call("trace/last")["csv"])


def _history_query(limit: int | None, since: float | None) -> dict[str, Any]:
    """The ``limit`` and ``since`` fields that are given."""
    return {k: v for k, v in (("limit", limit), ("since", since)) if v is not None}


def _target(target: Sequence[float] | str) -> list[float] | str:
    if isinstance(target, str):
        return target
    values = [float(v) for v in target]
    if not all(math.isfinite(v) for v in values):
        raise AgebotApiError("move", f"target = {values} contains NaN or infinity")
    return values
