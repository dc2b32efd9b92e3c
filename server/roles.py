"""The cell's user roles, one model for the API, the HMI, scripts and the store.

From least to most privileged, as a robot vendor's user groups (KUKA) or user authorization
grants (ABB):

- ``viewer``: watches, reads, downloads traces, may stop and E-stop;
- ``operator``: takes control, enables, resets, jogs, moves, runs recipes;
- ``engineer``: also teaches points, uploads recipes and commissions the drives;
- ``admin``: also manages users.

Each API verb declares the least role it needs (``server.api.service``); the controller
enforces it for every client. docs/security.md says how this combines with Zenoh's own lock.
"""

from __future__ import annotations

from typing import Literal, get_args

Role = Literal["viewer", "operator", "engineer", "admin"]
ROLES: tuple[Role, ...] = get_args(Role)
"""Roles, from least to most privileged."""

ROLE_TEXT: dict[str, str] = {
    "viewer": "watch, preview, download traces, stop and E-stop",
    "operator": "take control, enable, jog, move, run recipes",
    "engineer": "also teach points, upload recipes, commission drives",
    "admin": "also manage users",
}
"""What each role may do, for the HMI and the command line."""


def role_at_least(role: str, needed: str) -> bool:
    """True if ``role`` grants what ``needed`` grants (unknown roles grant nothing)."""
    if role not in ROLES or needed not in ROLES:
        return False
    return ROLES.index(role) >= ROLES.index(needed)
