"""Every Zenoh key expression of AGEBOT (docs/api.md, docs/architecture.md).

Public contract, prefix ``agebot/<robot_id>``:

- ``.../state``: JSON, published at 50 Hz (never under 20 Hz).
- ``.../events``: JSON, one message per alarm, state change, taught point, recipe start/end.
- ``.../api/<verb>``: queryables, JSON in and out (:data:`API_VERBS`).
- ``.../supervisor/<verb>``: queryables of ``agebot serve`` (restart of a child process).

Internal drive bus (payloads in :mod:`server.bus.codecs`):

- ``.../drives/<axis>/setpoint``: controller -> drive, setpoint frames.
- ``.../drives/<axis>/actual``: drive -> controller, actuals.
- ``.../drives/<axis>/control``: controller (or a test tool) -> drive, controlword, injection.
- liveliness tokens ``.../drives/<axis>/alive`` and ``.../controller/alive``.

Keys are lowercase without a leading slash. A robot id is 1..64 characters of ``a-z 0-9 _ -``
and starts with a letter or digit, so it can never hold a wildcard or a separator.
"""

from __future__ import annotations

import re

PREFIX = "agebot"
"""First chunk of every key."""
DEFAULT_ROBOT_ID = "agebot1"
"""Robot id when none is given."""
AXIS_NAMES: tuple[str, ...] = ("d1", "th1", "th2", "th3", "l1", "l2", "l3")
"""Drive axes in ACS order (same as ``agebot_core.params.AXIS_NAMES``)."""

API_VERBS: tuple[str, ...] = (
    "state", "enable", "disable", "reset", "stop", "estop", "override", "jog", "move",
    "points/list", "points/get", "points/save", "points/delete",
    "recipes/list", "recipes/upload", "recipes/check", "recipes/run", "recipes/pause",
    "recipes/resume", "recipes/abort",
    "kinematics/forward", "kinematics/inverse",
)
"""The core API verbs (docs/api.md "Verbs"; a verb may hold one ``/``)."""

DRIVE_CHANNELS: tuple[str, ...] = ("setpoint", "actual", "control", "alive")
"""Last chunk of the per-axis drive keys."""

_ROBOT_ID = re.compile(r"[a-z0-9][a-z0-9_-]{0,63}")
_VERB = re.compile(r"[a-z][a-z0-9_]*(/[a-z][a-z0-9_]*)?")


class KeyExprError(ValueError):
    """A robot id, an axis or a verb cannot form a key."""


def check_robot_id(robot_id: str) -> str:
    """Return ``robot_id`` if it is a valid id.

    Raises:
        KeyExprError: naming the value and the rule.
    """
    if not isinstance(robot_id, str) or not _ROBOT_ID.fullmatch(robot_id):
        raise KeyExprError(f"robot_id = {robot_id!r} must be 1..64 characters of a-z 0-9 _ - "
                        "starting with a letter or digit")
    return robot_id


def check_axis(axis: str) -> str:
    """Return ``axis`` if it is one of :data:`AXIS_NAMES`.

    Raises:
        KeyExprError: naming the value.
    """
    if axis not in AXIS_NAMES:
        raise KeyExprError(f"axis = {axis!r} is not one of {' '.join(AXIS_NAMES)}")
    return axis


def robot_prefix(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<robot_id>``."""
    return f"{PREFIX}/{check_robot_id(robot_id)}"


def state_key(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/state`` (JSON, >= 20 Hz)."""
    return f"{robot_prefix(robot_id)}/state"


def events_key(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/events`` (JSON)."""
    return f"{robot_prefix(robot_id)}/events"


def api_key(robot_id: str, verb: str) -> str:
    """``agebot/<id>/api/<verb>``; ``verb`` may be a two-part verb like ``points/list``.

    Raises:
        KeyExprError: for a verb that is not lowercase words (the list is :data:`API_VERBS`;
            other well-formed verbs are accepted so that the API can grow).
    """
    if not isinstance(verb, str) or not _VERB.fullmatch(verb):
        raise KeyExprError(f"verb = {verb!r} must be lowercase words, at most one '/'")
    return f"{robot_prefix(robot_id)}/api/{verb}"


def api_wildcard(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/api/**``: every API queryable of one robot."""
    return f"{robot_prefix(robot_id)}/api/**"


def supervisor_key(robot_id: str, verb: str) -> str:
    """``agebot/<id>/supervisor/<verb>``: queryables of ``agebot serve`` (e.g. ``restart``)."""
    if not isinstance(verb, str) or not _VERB.fullmatch(verb):
        raise KeyExprError(f"verb = {verb!r} must be lowercase words, at most one '/'")
    return f"{robot_prefix(robot_id)}/supervisor/{verb}"


def controller_alive_key(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/controller/alive``: the controller's liveliness token."""
    return f"{robot_prefix(robot_id)}/controller/alive"


def _drive_key(robot_id: str, axis: str, channel: str) -> str:
    return f"{robot_prefix(robot_id)}/drives/{check_axis(axis)}/{channel}"


def drive_setpoint_key(robot_id: str, axis: str) -> str:
    """``agebot/<id>/drives/<axis>/setpoint`` (binary setpoint frames)."""
    return _drive_key(robot_id, axis, "setpoint")


def drive_actual_key(robot_id: str, axis: str) -> str:
    """``agebot/<id>/drives/<axis>/actual`` (binary actuals)."""
    return _drive_key(robot_id, axis, "actual")


def drive_control_key(robot_id: str, axis: str) -> str:
    """``agebot/<id>/drives/<axis>/control`` (binary controlword / fault injection)."""
    return _drive_key(robot_id, axis, "control")


def drive_alive_key(robot_id: str, axis: str) -> str:
    """``agebot/<id>/drives/<axis>/alive``: the drive's liveliness token."""
    return _drive_key(robot_id, axis, "alive")


def drives_actual_wildcard(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/drives/*/actual``: the actuals of all axes."""
    return f"{robot_prefix(robot_id)}/drives/*/actual"


def drives_alive_wildcard(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/drives/*/alive``: the liveliness tokens of all drives."""
    return f"{robot_prefix(robot_id)}/drives/*/alive"


def drives_wildcard(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/drives/**``: the whole drive bus of one robot (for access control)."""
    return f"{robot_prefix(robot_id)}/drives/**"


def robot_wildcard(robot_id: str = DEFAULT_ROBOT_ID) -> str:
    """``agebot/<id>/**``: everything of one robot."""
    return f"{robot_prefix(robot_id)}/**"


def parse_drive_key(key: str) -> tuple[str, str, str]:
    """Split ``agebot/<id>/drives/<axis>/<channel>`` into ``(robot_id, axis, channel)``.

    Raises:
        KeyExprError: if ``key`` is not a drive key.
    """
    parts = str(key).split("/")
    if (len(parts) != 5 or parts[0] != PREFIX or parts[2] != "drives"
            or parts[4] not in DRIVE_CHANNELS):
        raise KeyExprError(f"key = {key!r} is not agebot/<id>/drives/<axis>/<channel>")
    check_robot_id(parts[1])
    check_axis(parts[3])
    return parts[1], parts[3], parts[4]
