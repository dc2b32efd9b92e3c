"""SQLite store of the cell: taught points, PCS frames, recipes, runs, audit log, users and the
alarm history.

One file, ``<data_dir>/agebot.sqlite3``, on the standard library's :mod:`sqlite3`:

- WAL journal with ``synchronous=FULL``: a method that returned has its write on disk, and a
  crash (process killed, power lost) at any moment leaves the last committed state.
- Every public write is one ``BEGIN IMMEDIATE`` transaction. :meth:`Store.transaction` groups
  several writes into one (e.g. a taught point and its audit entry); nested groups are savepoints.
- Thread safety: the store holds **one connection guarded by a re-entrant lock**. SQLite
  serializes writers anyway, and the store's reads are short, so a lock costs little and avoids
  the file handles that per-thread connections leak when short-lived server threads exit.
  Several processes may open the same file: WAL lets readers run beside the writer, and a busy
  timeout makes a second writer wait instead of failing.
- The schema is versioned with ``PRAGMA user_version``: :data:`MIGRATIONS` are applied in order,
  each in its own transaction together with the version bump.

Units as at the Zenoh and HMI interface: lengths in mm, angles in deg, time in s. Timestamps are
Unix time in s (UTC). Column names carry their unit.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import secrets
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from numbers import Real
from pathlib import Path
from typing import Any, Literal, cast, get_args

from agebot_core.errors import AgebotError
from agebot_core.params import AXIS_NAMES, X_NAMES
from server.roles import ROLES, Role

DB_FILENAME = "agebot.sqlite3"
"""Name of the database file inside ``data_dir``."""

Frame = Literal["ACS", "MCS", "PCS"]
Outcome = Literal["running", "completed", "aborted", "failed", "interrupted"]

FRAMES: tuple[str, ...] = get_args(Frame)
OUTCOMES: tuple[str, ...] = get_args(Outcome)
FINAL_OUTCOMES: tuple[str, ...] = ("completed", "aborted", "failed")
"""Outcomes that :meth:`Store.finish_run` accepts."""

POINT_UNITS: dict[str, tuple[str, ...]] = {
    "ACS": ("mm", "deg", "deg", "deg", "mm", "mm", "mm"),
    "MCS": ("mm", "mm", "mm", "deg", "deg", "deg", "deg"),
    "PCS": ("mm", "mm", "mm", "deg", "deg", "deg", "deg"),
}
"""Unit of each of the 7 values of a point, per frame (joints in ACS, X in MCS/PCS)."""

AUDIT_ACTIONS: tuple[str, ...] = (
    "jog_start", "jog_stop", "move", "teach", "rename", "delete", "frame", "upload", "check",
    "run", "pause", "resume", "abort", "stop", "estop", "reset", "enable", "disable",
    "override", "login", "login_failed", "logout", "user",
)
"""Usual audit actions. Any lowercase identifier matching :data:`ACTION_PATTERN` is accepted."""

NAME_PATTERN = "[A-Za-z0-9_.-]{1,64}"
"""Names of points, frames, recipes and users."""
ACTION_PATTERN = "[a-z][a-z0-9_]{0,31}"
MAX_RECIPE_BYTES = 1 << 20
"""Largest recipe text accepted [bytes, UTF-8]."""
MAX_PASSWORD_CHARS = 1024
MAX_WHO_CHARS = 128
ALARM_CODE_PATTERN = "[a-z][a-z0-9_]{0,63}"
MAX_ALARM_TEXT_CHARS = 2000
CELL_ACK = "cell"
"""``acknowledged_by`` of an alarm that the cell cleared itself (not a user's reset)."""

_NAME_RE = re.compile(NAME_PATTERN)
_ACTION_RE = re.compile(ACTION_PATTERN)
_SHA_RE = re.compile("[0-9a-f]{64}")
_ALARM_CODE_RE = re.compile(ALARM_CODE_PATTERN)

# scrypt cost: n = 2^14, r = 8 takes ~16 MiB and some 50 ms per hash, the usual interactive setting.
_SCRYPT_N, _SCRYPT_R, _SCRYPT_P, _SCRYPT_LEN = 1 << 14, 8, 1, 32


class StoreError(AgebotError):
    """A store request is refused (bad name or value, missing or duplicate item, conflict), or
    the database failed; the message names the field and the value."""


# --------------------------------------------------------------------------------------------
# Schema

Migration = Callable[[sqlite3.Connection], None]


def _sql(*statements: str) -> Migration:
    def apply(conn: sqlite3.Connection) -> None:
        for statement in statements:
            conn.execute(statement)

    return apply


_V1 = _sql(
    """CREATE TABLE points (
        name TEXT PRIMARY KEY,
        frame TEXT NOT NULL CHECK (frame IN ('ACS', 'MCS', 'PCS')),
        pcs TEXT CHECK ((frame = 'PCS') = (pcs IS NOT NULL)),
        values_mm_deg TEXT NOT NULL CHECK (json_array_length(values_mm_deg) = 7),
        elbow INTEGER NOT NULL CHECK (elbow IN (1, -1)),
        created_unix_s REAL NOT NULL,
        updated_unix_s REAL NOT NULL,
        who TEXT NOT NULL DEFAULT ''
    )""",
    "CREATE INDEX points_pcs ON points (pcs)",
    """CREATE TABLE frames (
        name TEXT PRIMARY KEY,
        origin_x_mm REAL NOT NULL, origin_y_mm REAL NOT NULL, origin_z_mm REAL NOT NULL,
        alpha_deg REAL NOT NULL, beta_deg REAL NOT NULL, gamma_deg REAL NOT NULL,
        who TEXT NOT NULL DEFAULT '',
        updated_unix_s REAL NOT NULL
    )""",
    """CREATE TABLE recipes (
        name TEXT PRIMARY KEY,
        created_unix_s REAL NOT NULL
    )""",
    """CREATE TABLE recipe_versions (
        name TEXT NOT NULL REFERENCES recipes (name) ON DELETE CASCADE,
        version INTEGER NOT NULL CHECK (version >= 1),
        text TEXT NOT NULL,
        sha256 TEXT NOT NULL,
        who TEXT NOT NULL DEFAULT '',
        uploaded_unix_s REAL NOT NULL,
        check_json TEXT,
        PRIMARY KEY (name, version)
    )""",
    """CREATE TABLE runs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        recipe_name TEXT NOT NULL,
        recipe_sha256 TEXT NOT NULL,
        started_unix_s REAL NOT NULL,
        ended_unix_s REAL,
        outcome TEXT NOT NULL CHECK (outcome IN
            ('running', 'completed', 'aborted', 'failed', 'interrupted')),
        cycle_time_s REAL,
        trace_path TEXT,
        detail_json TEXT NOT NULL DEFAULT '{}'
    )""",
    "CREATE INDEX runs_outcome ON runs (outcome)",
    """CREATE TABLE audit (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        time_unix_s REAL NOT NULL,
        who TEXT NOT NULL DEFAULT '',
        action TEXT NOT NULL,
        detail_json TEXT NOT NULL DEFAULT '{}'
    )""",
)
"""v1: points, frames, recipes with versions, runs, audit log."""

_V2 = _sql(
    """CREATE TABLE users (
        name TEXT PRIMARY KEY,
        role TEXT NOT NULL CHECK (role IN ('viewer', 'operator', 'engineer')),
        password_hash TEXT NOT NULL,
        created_unix_s REAL NOT NULL,
        updated_unix_s REAL NOT NULL,
        who TEXT NOT NULL DEFAULT ''
    )""",
    "ALTER TABLE runs ADD COLUMN who TEXT NOT NULL DEFAULT ''",
    "CREATE INDEX audit_time ON audit (time_unix_s)",
)
"""v2: HMI users and roles, who started a run, audit index on time."""

_V3 = _sql(
    """CREATE TABLE users_v3 (
        name TEXT PRIMARY KEY,
        role TEXT NOT NULL CHECK (role IN ('viewer', 'operator', 'engineer', 'admin')),
        password_hash TEXT NOT NULL,
        created_unix_s REAL NOT NULL,
        updated_unix_s REAL NOT NULL,
        who TEXT NOT NULL DEFAULT ''
    )""",
    "INSERT INTO users_v3 SELECT name, role, password_hash, created_unix_s, updated_unix_s, who "
    "FROM users",
    "DROP TABLE users",
    "ALTER TABLE users_v3 RENAME TO users",
    "ALTER TABLE recipe_versions ADD COLUMN example INTEGER NOT NULL DEFAULT 0",
)
"""v3: the admin role; recipe versions that are the project's examples."""

_V4 = _sql(
    """CREATE TABLE alarms (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        code TEXT NOT NULL,
        text TEXT NOT NULL,
        axis TEXT,
        raised_unix_s REAL NOT NULL,
        acknowledged_unix_s REAL,
        acknowledged_by TEXT,
        cleared_unix_s REAL,
        CHECK ((acknowledged_unix_s IS NULL) = (acknowledged_by IS NULL))
    )""",
    "CREATE INDEX alarms_raised ON alarms (raised_unix_s)",
    "CREATE INDEX alarms_open ON alarms (cleared_unix_s) WHERE cleared_unix_s IS NULL",
)
"""v4: alarm history (raised, acknowledged by whom, cleared)."""

MIGRATIONS: tuple[Migration, ...] = (_V1, _V2, _V3, _V4)
"""Migration ``i`` takes the schema from version ``i`` to ``i + 1``."""
SCHEMA_VERSION = len(MIGRATIONS)


def migrate(conn: sqlite3.Connection, migrations: Sequence[Migration] = MIGRATIONS) -> int:
    """Bring a database to ``len(migrations)``, one transaction per migration.

    ``conn`` must be in autocommit mode (``isolation_level=None``). The version is read inside the
    write transaction, so two processes that open a fresh file at once migrate it only once.

    Returns:
        The number of migrations applied.

    Raises:
        StoreError: the file is of a newer schema than this program knows.
    """
    applied = 0
    while True:
        conn.execute("BEGIN IMMEDIATE")
        try:
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version > len(migrations):
                raise StoreError(
                    f"database schema version {version} is newer than this program's "
                    f"{len(migrations)}: upgrade AGEBOT or use another data directory"
                )
            if version == len(migrations):
                conn.execute("COMMIT")
                return applied
            migrations[version](conn)
            conn.execute(f"PRAGMA user_version = {version + 1}")
            conn.execute("COMMIT")
            applied += 1
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise


# --------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class Point:
    """A taught point."""

    name: str
    frame: Frame
    """``ACS`` (values are joints), ``MCS`` or ``PCS`` (values are X)."""
    pcs: str | None
    """Name of the work-object frame of a PCS point, else None."""
    values: tuple[float, ...]
    """7 values: ``d1 th1 th2 th3 l1 l2 l3`` or ``x y z phi alpha beta gamma`` [mm, deg];
    see :attr:`units`."""
    elbow: int
    """Elbow branch, +1 (sin th2 >= 0) or -1."""
    created_unix_s: float
    updated_unix_s: float
    who: str

    @property
    def units(self) -> tuple[str, ...]:
        """Unit of each value."""
        return POINT_UNITS[self.frame]

    @property
    def coordinates(self) -> dict[str, float]:
        """The values by name (axis names in ACS, X names otherwise) [mm, deg]."""
        names = AXIS_NAMES if self.frame == "ACS" else X_NAMES
        return dict(zip(names, self.values, strict=True))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict, with ``units``."""
        return {**asdict(self), "values": list(self.values), "units": list(self.units)}


@dataclass(frozen=True)
class PcsFrame:
    """A work-object frame (PCS) as a pose in MCS."""

    name: str
    origin_mm: tuple[float, float, float]
    """Origin x, y, z in MCS [mm]."""
    rotation_deg: tuple[float, float, float]
    """XYZ Euler angles alpha, beta, gamma against MCS [deg]."""
    who: str
    updated_unix_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        return {**d, "origin_mm": list(self.origin_mm), "rotation_deg": list(self.rotation_deg)}


@dataclass(frozen=True)
class RecipeVersion:
    """One uploaded version of a recipe."""

    name: str
    version: int
    """1 for the first upload of ``name``, then +1 per upload."""
    text: str
    """The recipe YAML as uploaded."""
    sha256: str
    """Hex SHA-256 of ``text`` in UTF-8."""
    who: str
    uploaded_unix_s: float
    check: dict[str, Any] | None
    """Last check result (``{"ok": bool, "report": ...}``) or None if never checked."""
    example: bool = False
    """One of the project's example recipes, put in the store by the cell (not uploaded)."""

    def as_dict(self, with_text: bool = True) -> dict[str, Any]:
        """JSON-ready dict, optionally without the text."""
        d = asdict(self)
        if not with_text:
            del d["text"]
        return d


@dataclass(frozen=True)
class Run:
    """One run of a recipe."""

    id: int
    recipe_name: str
    recipe_sha256: str
    started_unix_s: float
    ended_unix_s: float | None
    """None while running, and for an interrupted run (its end is unknown)."""
    outcome: Outcome
    cycle_time_s: float | None
    trace_path: str | None
    detail: dict[str, Any]
    who: str

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class AuditEntry:
    """One line of the audit log."""

    id: int
    time_unix_s: float
    who: str
    action: str
    detail: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class AlarmRecord:
    """One alarm of the cell's history: raised, then acknowledged and cleared by a reset."""

    id: int
    code: str
    text: str
    axis: str | None
    """The axis the alarm is about (``d1`` .. ``l3``), or None for the cell."""
    raised_unix_s: float
    acknowledged_unix_s: float | None
    """None while the alarm is active."""
    acknowledged_by: str | None
    """The user (or client) whose reset acknowledged it, ``cell`` when the cell cleared it."""
    cleared_unix_s: float | None
    """None while the alarm is active."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class User:
    """A user of the cell (never carries the password hash)."""

    name: str
    role: Role
    created_unix_s: float
    updated_unix_s: float
    who: str

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


# --------------------------------------------------------------------------------------------
# Validation


def _check_name(field: str, value: Any) -> str:
    if not isinstance(value, str) or _NAME_RE.fullmatch(value) is None:
        raise StoreError(f"{field} = {value!r} must match {NAME_PATTERN}")
    return value


def _check_who(value: Any) -> str:
    if not isinstance(value, str) or len(value) > MAX_WHO_CHARS:
        raise StoreError(f"who = {value!r} must be a string of at most {MAX_WHO_CHARS} characters")
    return value


def _check_number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise StoreError(f"{field} = {value!r} must be a number")
    num = float(value)
    if not math.isfinite(num):
        raise StoreError(f"{field} = {value!r} must be finite")
    return num


def _check_vector(field: str, value: Any, names: Sequence[str], units: Sequence[str]) -> tuple[
        float, ...]:
    n = len(names)
    spec = " ".join(f"{name} [{unit}]" for name, unit in zip(names, units, strict=True))
    if isinstance(value, str | bytes | Mapping):
        raise StoreError(f"{field} = {value!r} must be a sequence of {n} numbers: {spec}")
    try:
        items = list(value)
    except TypeError:
        raise StoreError(f"{field} = {value!r} must be a sequence of {n} numbers: {spec}") from None
    if len(items) != n:
        raise StoreError(f"{field} has {len(items)} numbers, expected {n}: {spec}")
    return tuple(_check_number(f"{field}[{i}] ({names[i]})", v) for i, v in enumerate(items))


def _check_json(field: str, value: Any) -> str:
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise StoreError(f"{field} = {value!r} must be a mapping")
    try:
        return json.dumps(dict(value), allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError) as exc:
        raise StoreError(f"{field} = {value!r} is not JSON: {exc}") from None


def _check_text(value: Any) -> bytes:
    if not isinstance(value, str):
        raise StoreError(f"text = {value!r:.60} must be a string")
    try:
        data = value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise StoreError(f"text is not valid Unicode: {exc}") from None
    if not data.strip():
        raise StoreError("text = '' is empty")
    if len(data) > MAX_RECIPE_BYTES:
        raise StoreError(f"text = {len(data)} bytes exceeds the limit of {MAX_RECIPE_BYTES} bytes")
    return data


def _check_password(value: Any) -> str:
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_PASSWORD_CHARS:
        # The password itself never goes into a message.
        raise StoreError(f"password must be a string of 1..{MAX_PASSWORD_CHARS} characters")
    return value


def _float_or_none(value: Any) -> float | None:
    return None if value is None else float(value)


def _check_role(value: Any) -> Role:
    if value not in ROLES:
        raise StoreError(f"role = {value!r} must be one of {', '.join(ROLES)}")
    return cast(Role, value)


def hash_password(password: str, salt: bytes | None = None) -> str:
    """Hash a password with scrypt and a random 16-byte salt.

    Returns:
        ``scrypt$<n>$<r>$<p>$<salt hex>$<hash hex>``; the cost is stored with the hash.
    """
    salt = secrets.token_bytes(16) if salt is None else salt
    digest = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=_SCRYPT_N, r=_SCRYPT_R,
                            p=_SCRYPT_P, dklen=_SCRYPT_LEN)
    return f"scrypt${_SCRYPT_N}${_SCRYPT_R}${_SCRYPT_P}${salt.hex()}${digest.hex()}"


def check_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches a :func:`hash_password` string (constant-time compare)."""
    try:
        scheme, n, r, p, salt_hex, digest_hex = stored.split("$")
        if scheme != "scrypt":
            return False
        expected = bytes.fromhex(digest_hex)
        digest = hashlib.scrypt(password.encode("utf-8"), salt=bytes.fromhex(salt_hex), n=int(n),
                                r=int(r), p=int(p), dklen=len(expected), maxmem=64 << 20)
    except (ValueError, UnicodeEncodeError):
        return False
    return hmac.compare_digest(digest, expected)


_DUMMY_HASH = hash_password("agebot-no-such-user", salt=b"\0" * 16)


# --------------------------------------------------------------------------------------------
# Store


class Store:
    """The cell's database in ``<data_dir>/agebot.sqlite3``; thread-safe (one connection, one lock).

    Args:
        data_dir: directory of the database; created if missing.
        clock: source of timestamps [Unix s]; ``time.time`` by default.
        busy_timeout_s: how long a write waits for another process's write [s].

    Raises:
        StoreError: the file cannot be opened in WAL mode, or its schema is newer than this
            program's.
    """

    def __init__(self, data_dir: Path | str, *, clock: Callable[[], float] = time.time,
                 busy_timeout_s: float = 5.0) -> None:
        self.data_dir = Path(data_dir)
        self.path = self.data_dir / DB_FILENAME
        self._clock = clock
        self._lock = threading.RLock()
        self._depth = 0
        self.data_dir.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        try:
            conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False,
                                   timeout=busy_timeout_s)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the store {str(self.path)!r}: {exc}") from exc
        try:
            if created:
                os.chmod(self.path, 0o600)  # holds password hashes; WAL files inherit the mode
            conn.execute(f"PRAGMA busy_timeout = {int(busy_timeout_s * 1000)}")
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"journal_mode = {mode!r}: the store needs WAL on {self.path}")
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA foreign_keys = ON")
            migrate(conn)
        except sqlite3.Error as exc:
            conn.close()
            raise StoreError(f"cannot open the store {str(self.path)!r}: {exc}") from exc
        except BaseException:
            conn.close()
            raise
        self._conn: sqlite3.Connection | None = conn

    # -- plumbing ----------------------------------------------------------------------------

    def close(self) -> None:
        """Close the connection (idempotent)."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def schema_version(self) -> int:
        """``PRAGMA user_version`` of the open file."""
        return int(self._query("PRAGMA user_version")[0][0])

    def _connection(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StoreError(f"the store {str(self.path)!r} is closed")
        return self._conn

    @contextmanager
    def transaction(self) -> Iterator[None]:
        """Group writes into one transaction: all of them are committed, or none.

        Holds the store's lock for the duration, so keep it short. Nested use is a savepoint.
        Reads inside it see one consistent state of all tables.
        """
        with self._lock:
            conn = self._connection()
            depth = self._depth
            try:
                conn.execute("BEGIN IMMEDIATE" if depth == 0 else f"SAVEPOINT sp{depth}")
            except sqlite3.Error as exc:
                raise StoreError(f"store write failed: {exc}") from exc
            self._depth = depth + 1
            try:
                yield
            except BaseException as exc:
                self._depth = depth
                try:
                    if depth == 0:
                        conn.execute("ROLLBACK")
                    else:
                        conn.execute(f"ROLLBACK TO sp{depth}")
                        conn.execute(f"RELEASE sp{depth}")
                except sqlite3.Error:
                    pass
                if isinstance(exc, sqlite3.Error):
                    raise StoreError(f"store write failed: {exc}") from exc
                raise
            self._depth = depth
            try:
                conn.execute("COMMIT" if depth == 0 else f"RELEASE sp{depth}")
            except sqlite3.Error as exc:
                if depth == 0 and conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise StoreError(f"store write failed: {exc}") from exc

    def _execute(self, sql: str, params: Sequence[Any] = ()) -> sqlite3.Cursor:
        """Run one statement inside the current transaction (caller holds it)."""
        assert self._depth > 0, "writes go through transaction()"
        return self._connection().execute(sql, params)

    def _query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            try:
                return self._connection().execute(sql, params).fetchall()
            except sqlite3.Error as exc:
                raise StoreError(f"store read failed: {exc}") from exc

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: ``"ok"`` or the problems found, one per line."""
        return "\n".join(str(row[0]) for row in self._query("PRAGMA integrity_check"))

    # -- points ------------------------------------------------------------------------------

    def save_point(self, name: str, frame: Frame, values: Iterable[float], *,
                   pcs: str | None = None, elbow: int = 1, who: str = "") -> bool:
        """Insert or replace a taught point.

        Args:
            name: point name, ``[A-Za-z0-9_.-]{1,64}``.
            frame: ``ACS`` (joints), ``MCS`` or ``PCS`` (generalized coordinates X).
            values: 7 numbers in :data:`POINT_UNITS` of the frame [mm, deg].
            pcs: work-object frame name; required for PCS, must be None otherwise.
            elbow: elbow branch, +1 or -1.
            who: user or client that taught it.

        Returns:
            True if a point of that name was replaced (it keeps its creation time).

        Raises:
            StoreError: naming the bad field and value; nothing is written.
        """
        _check_name("name", name)
        if frame not in FRAMES:
            raise StoreError(f"frame = {frame!r} must be one of {', '.join(FRAMES)}")
        if frame == "PCS":
            if pcs is None:
                raise StoreError("pcs = None: a PCS point needs the name of its work-object frame")
            _check_name("pcs", pcs)
        elif pcs is not None:
            raise StoreError(f"pcs = {pcs!r} is only allowed with frame PCS, not {frame}")
        names = AXIS_NAMES if frame == "ACS" else X_NAMES
        vals = _check_vector("values", values, names, POINT_UNITS[frame])
        if isinstance(elbow, bool) or elbow not in (1, -1):
            raise StoreError(f"elbow = {elbow!r} must be +1 or -1")
        _check_who(who)
        now = self._clock()
        with self.transaction():
            replaced = self._execute("SELECT 1 FROM points WHERE name = ?",
                                     (name,)).fetchone() is not None
            self._execute(
                "INSERT INTO points (name, frame, pcs, values_mm_deg, elbow, created_unix_s, "
                "updated_unix_s, who) VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE "
                "SET frame = excluded.frame, pcs = excluded.pcs, "
                "values_mm_deg = excluded.values_mm_deg, elbow = excluded.elbow, "
                "updated_unix_s = excluded.updated_unix_s, who = excluded.who",
                (name, frame, pcs, json.dumps(vals), int(elbow), now, now, who),
            )
        return replaced

    _POINT_COLS = "name, frame, pcs, values_mm_deg, elbow, created_unix_s, updated_unix_s, who"

    @staticmethod
    def _point(row: tuple[Any, ...]) -> Point:
        return Point(row[0], row[1], row[2], tuple(float(v) for v in json.loads(row[3])),
                     int(row[4]), float(row[5]), float(row[6]), row[7])

    def get_point(self, name: str) -> Point | None:
        """The point of that name, or None."""
        _check_name("name", name)
        rows = self._query(f"SELECT {self._POINT_COLS} FROM points WHERE name = ?", (name,))
        return self._point(rows[0]) if rows else None

    def list_points(self, *, frame: Frame | None = None, pcs: str | None = None) -> list[Point]:
        """All points by name, optionally only those of one frame or one work-object frame."""
        where: list[str] = []
        params: list[Any] = []
        if frame is not None:
            if frame not in FRAMES:
                raise StoreError(f"frame = {frame!r} must be one of {', '.join(FRAMES)}")
            where.append("frame = ?")
            params.append(frame)
        if pcs is not None:
            where.append("pcs = ?")
            params.append(_check_name("pcs", pcs))
        sql = f"SELECT {self._POINT_COLS} FROM points"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [self._point(r) for r in self._query(sql + " ORDER BY name", params)]

    def rename_point(self, old: str, new: str, *, who: str = "") -> Point:
        """Rename a point.

        Returns:
            The renamed point.

        Raises:
            StoreError: ``old`` does not exist or ``new`` is taken; nothing is written.
        """
        _check_name("old", old)
        _check_name("new", new)
        _check_who(who)
        now = self._clock()
        with self.transaction():
            if self._execute("SELECT 1 FROM points WHERE name = ?", (old,)).fetchone() is None:
                raise StoreError(f"point {old!r} does not exist")
            if old != new and self._execute("SELECT 1 FROM points WHERE name = ?",
                                            (new,)).fetchone() is not None:
                raise StoreError(f"new = {new!r}: a point of that name already exists")
            self._execute("UPDATE points SET name = ?, updated_unix_s = ?, who = ? WHERE name = ?",
                          (new, now, who, old))
            row = self._execute(f"SELECT {self._POINT_COLS} FROM points WHERE name = ?",
                                (new,)).fetchone()
        return self._point(row)

    def delete_point(self, name: str) -> bool:
        """Delete a point; returns whether it existed."""
        _check_name("name", name)
        with self.transaction():
            return self._execute("DELETE FROM points WHERE name = ?", (name,)).rowcount > 0

    # -- PCS frames --------------------------------------------------------------------------

    def save_frame(self, name: str, origin_mm: Iterable[float], rotation_deg: Iterable[float],
                   *, who: str = "") -> bool:
        """Insert or replace a work-object frame (PCS) given as a pose in MCS.

        Args:
            name: frame name, ``[A-Za-z0-9_.-]{1,64}`` (a cell place name overrides that place).
            origin_mm: x, y, z of the origin in MCS [mm].
            rotation_deg: XYZ Euler angles alpha, beta, gamma against MCS [deg].
            who: user or client that edited it.

        Returns:
            True if a frame of that name was replaced.

        Raises:
            StoreError: naming the bad field and value; nothing is written.
        """
        _check_name("name", name)
        origin = _check_vector("origin_mm", origin_mm, ("x", "y", "z"), ("mm",) * 3)
        rot = _check_vector("rotation_deg", rotation_deg, ("alpha", "beta", "gamma"), ("deg",) * 3)
        _check_who(who)
        now = self._clock()
        with self.transaction():
            replaced = self._execute("SELECT 1 FROM frames WHERE name = ?",
                                     (name,)).fetchone() is not None
            self._execute("INSERT OR REPLACE INTO frames (name, origin_x_mm, origin_y_mm, "
                          "origin_z_mm, alpha_deg, beta_deg, gamma_deg, who, updated_unix_s) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", (name, *origin, *rot, who, now))
        return replaced

    @staticmethod
    def _frame(row: tuple[Any, ...]) -> PcsFrame:
        return PcsFrame(row[0], (float(row[1]), float(row[2]), float(row[3])),
                        (float(row[4]), float(row[5]), float(row[6])), row[7], float(row[8]))

    _FRAME_COLS = ("name, origin_x_mm, origin_y_mm, origin_z_mm, alpha_deg, beta_deg, gamma_deg, "
                   "who, updated_unix_s")

    def get_frame(self, name: str) -> PcsFrame | None:
        """The frame of that name, or None."""
        _check_name("name", name)
        rows = self._query(f"SELECT {self._FRAME_COLS} FROM frames WHERE name = ?", (name,))
        return self._frame(rows[0]) if rows else None

    def list_frames(self) -> list[PcsFrame]:
        """All stored frames by name."""
        return [self._frame(r) for r in
                self._query(f"SELECT {self._FRAME_COLS} FROM frames ORDER BY name")]

    def delete_frame(self, name: str) -> bool:
        """Delete a frame; returns whether it existed. Points that use it are kept."""
        _check_name("name", name)
        with self.transaction():
            return self._execute("DELETE FROM frames WHERE name = ?", (name,)).rowcount > 0

    # -- recipes -----------------------------------------------------------------------------

    def upload_recipe(self, name: str, text: str, *, who: str = "",
                      check: Mapping[str, Any] | None = None,
                      example: bool = False) -> RecipeVersion:
        """Store a recipe's YAML as the next version of ``name``.

        Args:
            name: recipe name, ``[A-Za-z0-9_.-]{1,64}``.
            text: the YAML, at most :data:`MAX_RECIPE_BYTES` in UTF-8.
            who: user or client that uploaded it.
            check: check result, ``{"ok": bool, "report": ...}`` (JSON), if checked already.
            example: the version is one of the project's example recipes.

        Returns:
            The new version (1 for a new name).

        Raises:
            StoreError: naming the bad field and value; nothing is written.
        """
        _check_name("name", name)
        data = _check_text(text)
        _check_who(who)
        check_json = None if check is None else self._check_result(check)
        sha = hashlib.sha256(data).hexdigest()
        now = self._clock()
        with self.transaction():
            self._execute("INSERT OR IGNORE INTO recipes (name, created_unix_s) VALUES (?, ?)",
                          (name, now))
            version = self._execute("SELECT COALESCE(MAX(version), 0) + 1 FROM recipe_versions "
                                    "WHERE name = ?", (name,)).fetchone()[0]
            self._execute("INSERT INTO recipe_versions (name, version, text, sha256, who, "
                          "uploaded_unix_s, check_json, example) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                          (name, version, text, sha, who, now, check_json, int(example)))
        return RecipeVersion(name, int(version), text, sha, who, now,
                             None if check_json is None else json.loads(check_json),
                             bool(example))

    @staticmethod
    def _check_result(check: Any) -> str:
        if not isinstance(check, Mapping) or not isinstance(check.get("ok"), bool):
            raise StoreError(f"check = {check!r:.200} must be a mapping with a boolean 'ok'")
        return _check_json("check", check)

    def set_recipe_check(self, name: str, version: int, check: Mapping[str, Any]) -> None:
        """Record the check result (``{"ok": bool, "report": ...}``) of one recipe version.

        Raises:
            StoreError: no such version, or ``check`` is not JSON with a boolean ``ok``.
        """
        _check_name("name", name)
        check_json = self._check_result(check)
        with self.transaction():
            n = self._execute("UPDATE recipe_versions SET check_json = ? WHERE name = ? AND "
                              "version = ?", (check_json, name, version)).rowcount
            if n == 0:
                raise StoreError(f"recipe {name!r} has no version {version!r}")

    _RECIPE_COLS = "name, version, text, sha256, who, uploaded_unix_s, check_json, example"

    @staticmethod
    def _recipe(row: tuple[Any, ...]) -> RecipeVersion:
        return RecipeVersion(row[0], int(row[1]), row[2], row[3], row[4], float(row[5]),
                             None if row[6] is None else json.loads(row[6]), bool(row[7]))

    def get_recipe(self, name: str, version: int | None = None) -> RecipeVersion | None:
        """The latest version of a recipe (or the given version), or None."""
        _check_name("name", name)
        if version is None:
            rows = self._query(f"SELECT {self._RECIPE_COLS} FROM recipe_versions WHERE name = ? "
                               "ORDER BY version DESC LIMIT 1", (name,))
        else:
            rows = self._query(f"SELECT {self._RECIPE_COLS} FROM recipe_versions WHERE name = ? "
                               "AND version = ?", (name, version))
        return self._recipe(rows[0]) if rows else None

    def recipe_versions(self, name: str) -> list[RecipeVersion]:
        """All versions of a recipe, oldest first (empty if unknown)."""
        _check_name("name", name)
        return [self._recipe(r) for r in self._query(
            f"SELECT {self._RECIPE_COLS} FROM recipe_versions WHERE name = ? ORDER BY version",
            (name,))]

    def list_recipes(self) -> list[RecipeVersion]:
        """The latest version of every recipe, by name."""
        return [self._recipe(r) for r in self._query(
            f"SELECT {self._RECIPE_COLS} FROM recipe_versions AS v WHERE version = "
            "(SELECT MAX(version) FROM recipe_versions WHERE name = v.name) ORDER BY name")]

    def delete_recipe(self, name: str) -> int:
        """Delete a recipe with all its versions; returns how many versions went. Runs stay."""
        _check_name("name", name)
        with self.transaction():
            n = self._execute("SELECT COUNT(*) FROM recipe_versions WHERE name = ?",
                              (name,)).fetchone()[0]
            self._execute("DELETE FROM recipes WHERE name = ?", (name,))
        return int(n)

    # -- runs --------------------------------------------------------------------------------

    _RUN_COLS = ("id, recipe_name, recipe_sha256, started_unix_s, ended_unix_s, outcome, "
                 "cycle_time_s, trace_path, detail_json, who")

    @staticmethod
    def _run(row: tuple[Any, ...]) -> Run:
        return Run(int(row[0]), row[1], row[2], float(row[3]),
                   None if row[4] is None else float(row[4]), row[5],
                   None if row[6] is None else float(row[6]), row[7], json.loads(row[8]), row[9])

    def start_run(self, recipe_name: str, recipe_sha256: str, *, who: str = "",
                  detail: Mapping[str, Any] | None = None) -> int:
        """Record the start of a run (outcome ``running``); returns its id."""
        _check_name("recipe_name", recipe_name)
        if not isinstance(recipe_sha256, str) or _SHA_RE.fullmatch(recipe_sha256) is None:
            raise StoreError(f"recipe_sha256 = {recipe_sha256!r} must be 64 lowercase hex digits")
        _check_who(who)
        detail_json = _check_json("detail", detail)
        now = self._clock()
        with self.transaction():
            cur = self._execute("INSERT INTO runs (recipe_name, recipe_sha256, started_unix_s, "
                                "outcome, detail_json, who) VALUES (?, ?, ?, 'running', ?, ?)",
                                (recipe_name, recipe_sha256, now, detail_json, who))
        assert cur.lastrowid is not None
        return int(cur.lastrowid)

    def finish_run(self, run_id: int, outcome: Outcome, *, cycle_time_s: float | None = None,
                   trace_path: str | os.PathLike[str] | None = None,
                   detail: Mapping[str, Any] | None = None) -> Run:
        """Record the end of a running run.

        Args:
            run_id: id from :meth:`start_run`.
            outcome: ``completed``, ``aborted`` or ``failed``.
            cycle_time_s: measured cycle time [s], >= 0.
            trace_path: where the run's trace was written.
            detail: JSON mapping; replaces the detail given at start if not None.

        Raises:
            StoreError: unknown run, a run no longer running, or a bad value.
        """
        if isinstance(run_id, bool) or not isinstance(run_id, int):
            raise StoreError(f"run_id = {run_id!r} must be an integer")
        if outcome not in FINAL_OUTCOMES:
            raise StoreError(f"outcome = {outcome!r} must be one of {', '.join(FINAL_OUTCOMES)}")
        if cycle_time_s is not None:
            cycle_time_s = _check_number("cycle_time_s", cycle_time_s)
            if cycle_time_s < 0:
                raise StoreError(f"cycle_time_s = {cycle_time_s!r} must be >= 0 s")
        trace = None if trace_path is None else os.fspath(trace_path)
        detail_json = None if detail is None else _check_json("detail", detail)
        now = self._clock()
        with self.transaction():
            row = self._execute("SELECT outcome FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                raise StoreError(f"run_id = {run_id} does not exist")
            if row[0] != "running":
                raise StoreError(f"run {run_id} is already {row[0]}")
            self._execute("UPDATE runs SET ended_unix_s = ?, outcome = ?, cycle_time_s = ?, "
                          "trace_path = ?, detail_json = COALESCE(?, detail_json) WHERE id = ?",
                          (now, outcome, cycle_time_s, trace, detail_json, run_id))
            out = self._execute(f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?",
                                (run_id,)).fetchone()
        return self._run(out)

    def get_run(self, run_id: int) -> Run | None:
        """The run of that id, or None."""
        rows = self._query(f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (run_id,))
        return self._run(rows[0]) if rows else None

    def list_runs(self, limit: int = 100, *, recipe_name: str | None = None,
                  outcome: Outcome | None = None) -> list[Run]:
        """The most recent runs, newest first, optionally of one recipe or outcome."""
        limit = self._check_limit(limit)
        where: list[str] = []
        params: list[Any] = []
        if recipe_name is not None:
            where.append("recipe_name = ?")
            params.append(_check_name("recipe_name", recipe_name))
        if outcome is not None:
            if outcome not in OUTCOMES:
                raise StoreError(f"outcome = {outcome!r} must be one of {', '.join(OUTCOMES)}")
            where.append("outcome = ?")
            params.append(outcome)
        sql = f"SELECT {self._RUN_COLS} FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [self._run(r) for r in self._query(sql + " ORDER BY id DESC LIMIT ?",
                                                  [*params, limit])]

    def forget_traces(self, run_ids: Iterable[int]) -> int:
        """The trace files of these runs were deleted: their ``trace_path`` becomes None (the
        runs themselves stay); returns how many runs changed."""
        ids = [int(r) for r in run_ids]
        if not ids:
            return 0
        with self.transaction():
            return sum(self._execute("UPDATE runs SET trace_path = NULL WHERE id = ? AND "
                                     "trace_path IS NOT NULL", (r,)).rowcount for r in ids)

    def mark_interrupted_runs(self) -> int:
        """At start-up: every run still ``running`` becomes ``interrupted``; returns how many."""
        with self.transaction():
            return self._execute("UPDATE runs SET outcome = 'interrupted' "
                                 "WHERE outcome = 'running'").rowcount

    # -- audit -------------------------------------------------------------------------------

    def audit(self, action: str, *, who: str = "", detail: Mapping[str, Any] | None = None) -> int:
        """Append to the audit log; returns the entry's id.

        Args:
            action: lowercase identifier, e.g. one of :data:`AUDIT_ACTIONS`.
            who: user or client.
            detail: JSON mapping (no passwords).
        """
        if not isinstance(action, str) or _ACTION_RE.fullmatch(action) is None:
            raise StoreError(f"action = {action!r} must match {ACTION_PATTERN}")
        _check_who(who)
        detail_json = _check_json("detail", detail)
        now = self._clock()
        with self.transaction():
            cur = self._execute("INSERT INTO audit (time_unix_s, who, action, detail_json) "
                                "VALUES (?, ?, ?, ?)", (now, who, action, detail_json))
        assert cur.lastrowid is not None
        return int(cur.lastrowid)

    def audit_log(self, limit: int = 100, since: float | None = None, *,
                  action: str | None = None, who: str | None = None) -> list[AuditEntry]:
        """Audit entries, newest first.

        Args:
            limit: at most this many entries (1..100000).
            since: only entries at or after this time [Unix s].
            action: only this action.
            who: only this user.
        """
        limit = self._check_limit(limit)
        where: list[str] = []
        params: list[Any] = []
        if since is not None:
            where.append("time_unix_s >= ?")
            params.append(_check_number("since", since))
        if action is not None:
            where.append("action = ?")
            params.append(action)
        if who is not None:
            where.append("who = ?")
            params.append(who)
        sql = "SELECT id, time_unix_s, who, action, detail_json FROM audit"
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self._query(sql + " ORDER BY id DESC LIMIT ?", [*params, limit])
        return [AuditEntry(int(r[0]), float(r[1]), r[2], r[3], json.loads(r[4])) for r in rows]

    # -- alarm history -----------------------------------------------------------------------

    def record_alarm(self, code: str, text: str, axis: str | None = None, *,
                     raised_unix_s: float | None = None) -> int:
        """Append a raised alarm to the history; returns its id.

        Args:
            code: lowercase identifier, :data:`ALARM_CODE_PATTERN` (``drive_fault_overcurrent``).
            text: the alarm's message, at most :data:`MAX_ALARM_TEXT_CHARS` characters.
            axis: the axis it is about (``d1`` .. ``l3``), or None.
            raised_unix_s: when it was raised [Unix s]; now by default.

        Raises:
            StoreError: naming the bad field and value; nothing is written.
        """
        if not isinstance(code, str) or _ALARM_CODE_RE.fullmatch(code) is None:
            raise StoreError(f"code = {code!r} must match {ALARM_CODE_PATTERN}")
        if not isinstance(text, str) or len(text) > MAX_ALARM_TEXT_CHARS:
            raise StoreError(f"text = {text!r:.80} must be a string of at most "
                             f"{MAX_ALARM_TEXT_CHARS} characters")
        if axis is not None and axis not in AXIS_NAMES:
            raise StoreError(f"axis = {axis!r} must be None or one of {', '.join(AXIS_NAMES)}")
        raised = self._clock() if raised_unix_s is None else _check_number(
            "raised_unix_s", raised_unix_s)
        with self.transaction():
            cur = self._execute("INSERT INTO alarms (code, text, axis, raised_unix_s) "
                                "VALUES (?, ?, ?, ?)", (code, text, axis, raised))
        assert cur.lastrowid is not None
        return int(cur.lastrowid)

    def acknowledge_alarms(self, by: str, *, at_unix_s: float | None = None) -> int:
        """Every active alarm is acknowledged by ``by`` and cleared (a reset); returns how many.

        Args:
            by: the user or client whose reset it is, or :data:`CELL_ACK`.
            at_unix_s: when [Unix s]; now by default.
        """
        if not isinstance(by, str) or not 1 <= len(by) <= MAX_WHO_CHARS:
            raise StoreError(f"by = {by!r} must be a string of 1..{MAX_WHO_CHARS} characters")
        at = self._clock() if at_unix_s is None else _check_number("at_unix_s", at_unix_s)
        with self.transaction():
            return self._execute("UPDATE alarms SET acknowledged_unix_s = ?, "
                                 "acknowledged_by = ?, cleared_unix_s = ? "
                                 "WHERE cleared_unix_s IS NULL", (at, by, at)).rowcount

    def alarm_history(self, limit: int = 100, since: float | None = None) -> list[AlarmRecord]:
        """Alarms, newest first.

        Args:
            limit: at most this many (1..100000).
            since: only alarms raised at or after this time [Unix s].
        """
        limit = self._check_limit(limit)
        sql = ("SELECT id, code, text, axis, raised_unix_s, acknowledged_unix_s, "
               "acknowledged_by, cleared_unix_s FROM alarms")
        params: list[Any] = []
        if since is not None:
            sql += " WHERE raised_unix_s >= ?"
            params.append(_check_number("since", since))
        rows = self._query(sql + " ORDER BY id DESC LIMIT ?", [*params, limit])
        return [AlarmRecord(int(r[0]), r[1], r[2], r[3], float(r[4]), _float_or_none(r[5]),
                            r[6], _float_or_none(r[7])) for r in rows]

    @staticmethod
    def _check_limit(limit: Any) -> int:
        if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= 100_000:
            raise StoreError(f"limit = {limit!r} must be an integer in 1..100000")
        return limit

    # -- users -------------------------------------------------------------------------------

    def add_user(self, name: str, password: str, role: Role, *, who: str = "") -> User:
        """Create a user; the password is stored as a salted scrypt hash.

        Raises:
            StoreError: bad name, password or role, or the user exists; nothing is written.
        """
        _check_name("name", name)
        _check_password(password)
        _check_role(role)
        _check_who(who)
        hashed = hash_password(password)  # before the transaction: it takes ~50 ms
        now = self._clock()
        with self.transaction():
            if self._execute("SELECT 1 FROM users WHERE name = ?", (name,)).fetchone():
                raise StoreError(f"name = {name!r}: the user already exists")
            self._execute("INSERT INTO users (name, role, password_hash, created_unix_s, "
                          "updated_unix_s, who) VALUES (?, ?, ?, ?, ?, ?)",
                          (name, role, hashed, now, now, who))
        return User(name, role, now, now, who)

    def update_user(self, name: str, *, password: str | None = None, role: Role | None = None,
                    who: str = "") -> User:
        """Change a user's password and/or role.

        Raises:
            StoreError: unknown user or bad value; nothing is written.
        """
        _check_name("name", name)
        if password is not None:
            _check_password(password)
        if role is not None:
            _check_role(role)
        _check_who(who)
        hashed = None if password is None else hash_password(password)
        now = self._clock()
        with self.transaction():
            n = self._execute("UPDATE users SET password_hash = COALESCE(?, password_hash), "
                              "role = COALESCE(?, role), updated_unix_s = ?, who = ? "
                              "WHERE name = ?", (hashed, role, now, who, name)).rowcount
            if n == 0:
                raise StoreError(f"user {name!r} does not exist")
            row = self._execute("SELECT name, role, created_unix_s, updated_unix_s, who "
                                "FROM users WHERE name = ?", (name,)).fetchone()
        return User(row[0], row[1], float(row[2]), float(row[3]), row[4])

    def delete_user(self, name: str) -> bool:
        """Delete a user; returns whether it existed."""
        _check_name("name", name)
        with self.transaction():
            return self._execute("DELETE FROM users WHERE name = ?", (name,)).rowcount > 0

    def verify_user(self, name: str, password: str) -> Role | None:
        """The user's role if name and password match, else None (never raises on bad input).

        An unknown name costs the same hash as a known one, so timing does not tell them apart.
        """
        stored = _DUMMY_HASH
        role: Role | None = None
        if isinstance(name, str) and _NAME_RE.fullmatch(name):
            rows = self._query("SELECT role, password_hash FROM users WHERE name = ?", (name,))
            if rows:
                role, stored = rows[0][0], rows[0][1]
        if not isinstance(password, str) or len(password) > MAX_PASSWORD_CHARS:
            password = ""
            role = None
        ok = check_password(password, stored)
        return role if ok and role is not None else None

    def user_role(self, name: str) -> Role | None:
        """The role of user ``name``, or None if there is no such user."""
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            return None
        rows = self._query("SELECT role FROM users WHERE name = ?", (name,))
        return cast(Role, rows[0][0]) if rows else None

    def list_users(self) -> list[User]:
        """All users by name (without their hashes)."""
        return [User(r[0], r[1], float(r[2]), float(r[3]), r[4]) for r in self._query(
            "SELECT name, role, created_unix_s, updated_unix_s, who FROM users ORDER BY name")]

    def has_users(self) -> bool:
        """Whether any user exists (a loopback cell without users is a local pendant)."""
        return bool(self._query("SELECT EXISTS (SELECT 1 FROM users)")[0][0])
