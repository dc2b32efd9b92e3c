"""Zenoh key expressions: the public contract of docs/api.md, and their validation."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.params import AXIS_NAMES as CORE_AXES
from server.bus import keys


def test_public_keys() -> None:
    assert keys.state_key() == "agebot/agebot1/state"
    assert keys.events_key("cell-2") == "agebot/cell-2/events"
    assert keys.api_key("agebot1", "enable") == "agebot/agebot1/api/enable"
    assert keys.api_key("r1", "points/list") == "agebot/r1/api/points/list"
    assert keys.api_wildcard("r1") == "agebot/r1/api/**"
    assert keys.supervisor_key("r1", "restart") == "agebot/r1/supervisor/restart"
    assert keys.controller_alive_key("r1") == "agebot/r1/controller/alive"
    assert set(keys.API_VERBS) >= {"state", "enable", "jog", "move", "recipes/run",
                                   "kinematics/inverse"}
    for verb in keys.API_VERBS:
        assert keys.api_key("r1", verb).endswith("/api/" + verb)


def test_drive_keys() -> None:
    assert keys.AXIS_NAMES == CORE_AXES
    for axis in keys.AXIS_NAMES:
        assert keys.drive_setpoint_key("r1", axis) == f"agebot/r1/drives/{axis}/setpoint"
        assert keys.drive_actual_key("r1", axis) == f"agebot/r1/drives/{axis}/actual"
        assert keys.drive_control_key("r1", axis) == f"agebot/r1/drives/{axis}/control"
        assert keys.drive_alive_key("r1", axis) == f"agebot/r1/drives/{axis}/alive"
        assert keys.parse_drive_key(keys.drive_actual_key("r1", axis)) == ("r1", axis, "actual")
    assert keys.drives_actual_wildcard("r1") == "agebot/r1/drives/*/actual"
    assert keys.drives_alive_wildcard("r1") == "agebot/r1/drives/*/alive"
    assert keys.drives_wildcard("r1") == "agebot/r1/drives/**"
    assert keys.robot_wildcard("r1") == "agebot/r1/**"


@pytest.mark.parametrize("bad", ["", "Agebot", "a/b", "a*", "**", "a b", "-x", "x" * 65, "$x"])
def test_bad_robot_ids_are_refused(bad: str) -> None:
    with pytest.raises(keys.KeyExprError, match=r"robot_id = .* must be 1..64 characters"):
        keys.state_key(bad)


def test_bad_axes_and_verbs_are_refused() -> None:
    with pytest.raises(keys.KeyExprError, match=r"axis = 'th4' is not one of d1 th1 th2"):
        keys.drive_setpoint_key("r1", "th4")
    with pytest.raises(keys.KeyExprError, match=r"verb = 'a/b/c' must be lowercase words"):
        keys.api_key("r1", "a/b/c")
    with pytest.raises(keys.KeyExprError, match=r"verb = '\*\*' must be lowercase words"):
        keys.api_key("r1", "**")
    with pytest.raises(keys.KeyExprError, match=r"is not agebot/<id>/drives/<axis>/<channel>"):
        keys.parse_drive_key("agebot/r1/drives/th2/torque")
    with pytest.raises(keys.KeyExprError, match=r"axis = 'x9'"):
        keys.parse_drive_key("agebot/r1/drives/x9/actual")


@settings(max_examples=200, deadline=None)
@given(st.from_regex(r"[a-z0-9][a-z0-9_-]{0,63}", fullmatch=True),
       st.sampled_from(keys.AXIS_NAMES), st.sampled_from(keys.DRIVE_CHANNELS))
def test_every_valid_id_makes_canonical_keys(robot_id: str, axis: str, channel: str) -> None:
    key = f"{keys.robot_prefix(robot_id)}/drives/{axis}/{channel}"
    assert key == key.lower() and not key.startswith("/")
    assert "*" not in key and "$" not in key and "//" not in key
    assert keys.parse_drive_key(key) == (robot_id, axis, channel)
