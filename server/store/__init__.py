"""SQLite store of the cell (points, PCS frames, recipes, runs, audit log, users, alarms).

See :mod:`server.store.db` for the storage guarantees (WAL, ``synchronous=FULL``, one transaction
per write, versioned schema) and the thread-safety model (one connection behind a lock).
"""

from __future__ import annotations

from server.store.db import (
    AUDIT_ACTIONS,
    CELL_ACK,
    DB_FILENAME,
    FINAL_OUTCOMES,
    FRAMES,
    MIGRATIONS,
    NAME_PATTERN,
    OUTCOMES,
    POINT_UNITS,
    ROLES,
    SCHEMA_VERSION,
    AlarmRecord,
    AuditEntry,
    Frame,
    Outcome,
    PcsFrame,
    Point,
    RecipeVersion,
    Role,
    Run,
    Store,
    StoreError,
    User,
    check_password,
    hash_password,
    migrate,
)

__all__ = [
    "AUDIT_ACTIONS",
    "CELL_ACK",
    "DB_FILENAME",
    "FINAL_OUTCOMES",
    "FRAMES",
    "MIGRATIONS",
    "NAME_PATTERN",
    "OUTCOMES",
    "POINT_UNITS",
    "ROLES",
    "SCHEMA_VERSION",
    "AlarmRecord",
    "AuditEntry",
    "Frame",
    "Outcome",
    "PcsFrame",
    "Point",
    "RecipeVersion",
    "Role",
    "Run",
    "Store",
    "StoreError",
    "User",
    "check_password",
    "hash_password",
    "migrate",
]
