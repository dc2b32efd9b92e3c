"""The user model through the API of a real cell: the local pendant, logins and the role of
every verb (refused below it, accepted at it), user management by an admin.

One cell for the module, started as ``make run`` starts it (an open cell on loopback), with no
users at first: the first test sees the local pendant, later ones add users the way an admin
does on the cell's host (``agebot users add``).
"""

from __future__ import annotations

import json
import time

import jsonschema
import pytest
from cellproc import Cell, running_cell, wait_for

from server.api.schemas import SCHEMA_DIR
from server.client import AgebotApiError
from server.roles import ROLES, role_at_least

ROLE_OF_VERB = {
    "viewer": ("state", "alarms", "alarms/history", "estop", "stop", "control/status",
               "control/release", "points/list", "points/get", "frames/list", "kinematics/forward",
               "kinematics/inverse", "motion/wait", "trace/last", "login", "logout",
               "auth/whoami", "auth/verbs", "recipes/list", "recipes/get", "recipes/runs",
               "recipes/preview", "recipes/trace", "io/list"),
    "operator": ("control/acquire", "control/renew", "enable", "disable", "reset", "override",
                 "mode", "jog", "move", "trace/record", "drives/restart", "recipes/check",
                 "recipes/run", "recipes/pause", "recipes/resume", "recipes/abort",
                 "recipes/step"),
    "engineer": ("points/save", "points/delete", "points/rename", "drives/inject_fault",
                 "recipes/upload", "audit/list", "io/force", "io/release"),
    "admin": ("users/list", "users/add", "users/update", "users/remove"),
}
"""The least role of each verb, as docs/api.md and docs/security.md give it."""
LEASE_VERBS = {"enable", "disable", "reset", "override", "mode", "jog", "move", "trace/record",
               "drives/restart", "drives/inject_fault", "io/force", "io/release", "recipes/run",
               "recipes/pause", "recipes/resume", "recipes/abort", "recipes/step"}


def validate(reply: dict, verb: str) -> None:
    name = f"reply.{verb.replace('/', '.')}.json"
    jsonschema.validate(reply, json.loads((SCHEMA_DIR / name).read_text()))


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    yield from running_cell(tmp_path_factory.mktemp("roles"))


def test_a_fresh_local_cell_is_a_pendant_with_the_operator_role(cell: Cell) -> None:
    with cell.client("newcomer") as robot:
        assert robot.whoami() == {"ok": True, "user": "local pendant", "role": "operator",
                                  "local_pendant": True}
        robot.acquire()
        robot.enable()
        robot.set_mode("t1")  # jogging is a T1 function
        robot.jog_step("d1", 5.0, wait=True)
        robot.set_mode("auto")
        with pytest.raises(AgebotApiError, match=r"points/save refused: needs the engineer "
                           r"role, this client has operator \(not logged in\)"):
            robot.save_point("p1", frame="ACS")
        with pytest.raises(AgebotApiError, match="users/list refused: needs the admin role"):
            robot.call("users/list")
        robot.disable()


def test_every_verb_is_refused_below_its_role_and_accepted_at_it(cell: Cell) -> None:
    for role in ROLES:
        cell.add_user(f"as-{role}", role, f"as-{role}-password")
    clients = {None: cell.client("anonymous")}
    acquired: dict = {}
    for role in ROLES:
        clients[role] = cell.client(f"as-{role}")
        assert clients[role].login(f"as-{role}", f"as-{role}-password")["role"] == role
    try:
        table = clients[None].call("auth/verbs")["verbs"]
        expected = {verb: role for role, verbs in ROLE_OF_VERB.items() for verb in verbs}
        assert {v: e["role"] for v, e in table.items()} == expected
        assert {v for v, e in table.items() if e["lease"]} == LEASE_VERBS
        # with users, an anonymous client is a viewer
        assert clients[None].whoami()["role"] == "viewer"
        for verb, needed in sorted(expected.items()):
            for role in (None, *ROLES):
                # an empty payload, refused or not, but by what? (a logout without the
                # token: it must not end the login that the next verbs need)
                payload = {"token": None} if verb == "logout" else {}
                try:
                    reply = clients[role].call(verb, **payload)
                    error = ""
                except AgebotApiError as exc:
                    error = str(exc)
                held = role or "viewer"
                refused = f"{verb} refused: needs the {needed} role"
                if not role_at_least(held, needed):
                    assert refused in error and f"this client has {held}" in error, \
                        (verb, role, error)
                else:
                    assert "refused: needs the" not in error, (verb, role, error)
                    if verb == "control/acquire" and role == "operator":
                        acquired = reply
            if verb == "control/acquire":  # the operator got it (the others: "held by")
                clients["operator"].call("control/release", lease=acquired["lease"])
    finally:
        with cell.login("operator") as op:
            op.acquire()
            op.reset()
        for client in clients.values():
            client.close()


def test_an_engineer_teaches_renames_and_deletes_points(cell: Cell) -> None:
    with cell.engineer() as robot:
        saved = robot.save_point("above_wash", frame="PCS", pcs="washing")
        validate(saved, "points/save")
        assert saved["point"]["frame"] == "PCS" and saved["point"]["pcs"] == "washing"
        validate(robot.call("points/list"), "points/list")
        robot.rename_point("above_wash", "above_washing")
        assert robot.get_point("above_washing")["values"] == saved["point"]["values"]
        with pytest.raises(AgebotApiError, match=r"name = 'bad name!'"):
            robot.save_point("bad name!")
        # an unknown PCS is refused naming pcs, also when the store could not hold its name
        for pcs in ("nosuch", "no such pcs"):
            with pytest.raises(AgebotApiError, match=rf"pcs = '{pcs}' is not a known frame"):
                robot.save_point("P_pcs", frame="PCS", pcs=pcs)
        validate(robot.delete_point("above_washing"), "points/delete")
        with pytest.raises(AgebotApiError, match="is not a taught point"):
            robot.get_point("above_washing")


def test_an_admin_manages_users_and_a_removed_user_loses_its_rights(cell: Cell) -> None:
    admin = cell.login("admin")
    anna = cell.client("anna-script")
    try:
        with pytest.raises(AgebotApiError, match=r"role = 'root' is not one of viewer, "
                           r"operator, engineer, admin"):
            admin.call("users/add", name="anna", role="root", password="anna-pass")
        assert "anna" not in {u["name"] for u in admin.call("users/list")["users"]}
        admin.call("users/add", name="anna", role="operator", password="anna-pass")
        with pytest.raises(AgebotApiError, match="wrong user name or password"):
            anna.login("anna", "not-her-pass")
        assert anna.login("anna", "anna-pass")["role"] == "operator"
        anna.acquire()
        anna.release()
        admin.call("users/update", name="anna", role="viewer")
        time.sleep(1.2)  # a login's role is read again within a second
        with pytest.raises(AgebotApiError, match=r"needs the operator role, this client has "
                           r"viewer \('anna'\)"):
            anna.acquire()
        admin.call("users/remove", name="anna")
        with pytest.raises(AgebotApiError, match="token is not a current login"):
            anna.call("recipes/check")
        users = admin.call("users/list")["users"]
        assert "anna" not in {u["name"] for u in users}
        assert all("password" not in json.dumps(u) for u in users)
        # the last admin stays
        admin.call("users/remove", name="as-admin")
        with pytest.raises(AgebotApiError, match="'test-admin' is the last admin"):
            admin.call("users/remove", name="test-admin")
        assert wait_for(lambda: admin.whoami()["role"] == "admin", 2.0)
    finally:
        anna.close()
        admin.close()


def test_a_forged_token_is_refused_and_logout_ends_a_login(cell: Cell) -> None:
    with cell.client("forger") as robot:
        with pytest.raises(AgebotApiError, match="token is not a current login"):
            robot.call("control/acquire", token="0" * 32)
        # reads, stop and E-stop take a stale token as no token: an ended login still stops
        assert robot.call("state", token="0" * 32)["state"]["state"]
        assert robot.call("stop", token="0" * 32)["ok"]
        robot.login("test-engineer", cell.users["test-engineer"])
        token = robot._token
        assert robot.whoami()["user"] == "test-engineer"
        robot.logout()
        assert robot.whoami()["role"] == "viewer"
        with pytest.raises(AgebotApiError, match="token is not a current login"):
            robot.call("control/acquire", token=token)
