"""Security profile of a cell: Zenoh user/password authentication and a default-deny ACL.

A profile is a YAML file (see ``docs/security.md``)::

    users:
      controller: {password: "...", role: controller}   # controller process and supervisor
      drive:      {password: "...", role: drive}        # the seven drive processes
      hmi:        {password: "...", role: script}       # the HMI is a client like any script
      alice:      {password: "...", role: script}
      watcher:    {password: "...", role: readonly}

What each role may do (everything else is denied by the router):
- ``controller``: everything under ``agebot/**``;
- ``drive``: publish its actuals (``agebot/*/drives/*/actual``), receive setpoints and control
  messages, liveliness of drives and controller;
- ``script``: query ``agebot/*/api/**`` and subscribe to ``state`` and ``events``;
- ``readonly``: subscribe to ``state`` and ``events`` only.
Only the controller's identity may put on ``drives/**`` setpoint and control keys.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

ROLES = ("controller", "drive", "script", "readonly")
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
PUBLIC = ["agebot/*/state", "agebot/*/events"]
ROLE_FOR_PROCESS = {"controller": "controller", "drive": "drive", "hmi": "script"}


class SecurityError(ValueError):
    """The security profile is malformed; the message names the field."""


def load_profile(path: Path) -> dict[str, Any]:
    """Read and validate a profile; returns ``{"users": {name: {password, role}}}``."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise SecurityError(f"security profile {path}: {exc}") from exc
    if not isinstance(data, Mapping) or not isinstance(data.get("users"), Mapping):
        raise SecurityError(f"security profile {path}: expected a mapping with 'users'")
    users: dict[str, dict[str, str]] = {}
    for name, spec in data["users"].items():
        if not isinstance(name, str) or not name.isidentifier():
            raise SecurityError(f"users.{name!r}: a user name is letters, digits and _")
        if not isinstance(spec, Mapping):
            raise SecurityError(f"users.{name} must be a mapping with password and role")
        password, role = spec.get("password"), spec.get("role", name)
        if not isinstance(password, str) or len(password) < 8 or ":" in password:
            raise SecurityError(f"users.{name}.password must be a string of 8 or more "
                                "characters without ':'")
        if role not in ROLES:
            raise SecurityError(f"users.{name}.role = {role!r} is not one of {', '.join(ROLES)}")
        users[name] = {"password": password, "role": str(role)}
    for role in ("controller", "drive"):
        if not any(u["role"] == role for u in users.values()):
            raise SecurityError(f"security profile {path}: needs a user with role {role}")
    return {"users": users, "path": str(path)}


def user_for_role(profile: Mapping[str, Any], role: str) -> str:
    """The first user of ``role``."""
    for name, spec in profile["users"].items():
        if spec["role"] == role:
            return str(name)
    raise SecurityError(f"security profile: no user with role {role}")


def credentials_for(profile: Mapping[str, Any], process: str) -> dict[str, str]:
    """``{"user", "password"}`` for a cell process (``controller``, ``drive`` or ``hmi``)."""
    name = user_for_role(profile, ROLE_FOR_PROCESS[process])
    return {"user": name, "password": profile["users"][name]["password"]}


def write_dictionary(profile: Mapping[str, Any]) -> Path:
    """A private ``user:password`` file for the router (deleted by the caller)."""
    fd, name = tempfile.mkstemp(prefix="agebot-users-", suffix=".txt")
    with os.fdopen(fd, "w") as f:
        for user, spec in profile["users"].items():
            f.write(f"{user}:{spec['password']}\n")
    os.chmod(name, 0o600)
    return Path(name)


def _rule(rule_id: str, messages: list[str], keys: list[str], flows: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "messages": messages, "flows": flows,
            "key_exprs": keys}


def acl_config(profile: Mapping[str, Any]) -> dict[str, Any]:
    """The router's ``access_control`` section for the profile (default deny)."""
    drive_keys = ["agebot/*/drives/**", "agebot/*/controller/alive"]
    rules = [
        _rule("controller_all", ALL_MESSAGES, ["agebot/**"], ["ingress", "egress"]),
        _rule("drive_publish_actual", ["put"], ["agebot/*/drives/*/actual"], ["ingress"]),
        _rule("drive_receive", ["put"], ["agebot/*/drives/*/setpoint",
                                         "agebot/*/drives/*/control"], ["egress"]),
        _rule("drive_declare", ["declare_subscriber", "liveliness_token",
                                "declare_liveliness_subscriber", "liveliness_query"],
              drive_keys, ["ingress", "egress"]),
        _rule("script_query", ["query"], ["agebot/*/api/**"], ["ingress"]),
        _rule("script_reply", ["reply"], ["agebot/*/api/**"], ["egress"]),
        _rule("watch_subscribe", ["declare_subscriber"], PUBLIC, ["ingress"]),
        _rule("watch_receive", ["put"], PUBLIC, ["egress"]),
    ]
    by_role: dict[str, list[str]] = {r: [] for r in ROLES}
    for name, spec in profile["users"].items():
        by_role[str(spec["role"])].append(str(name))
    subjects: list[dict[str, Any]] = [{"id": role, "usernames": names}
                                      for role, names in by_role.items() if names]
    grants = {
        "controller": ["controller_all"],
        "drive": ["drive_publish_actual", "drive_receive", "drive_declare"],
        "script": ["script_query", "script_reply", "watch_subscribe", "watch_receive"],
        "readonly": ["watch_subscribe", "watch_receive"],
    }
    policies = [{"id": f"{s['id']}_policy", "rules": grants[str(s["id"])],
                 "subjects": [s["id"]]} for s in subjects]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
