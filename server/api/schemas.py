"""JSON Schemas of every API payload (requests, replies, publications).

``python -m server.api.schemas`` writes them to ``server/api/schemas/*.json``; a test checks
that the files are current and validates real replies against them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"
DRAFT = "https://json-schema.org/draft/2020-12/schema"

NUM = {"type": "number"}
INT = {"type": "integer"}
STR = {"type": "string"}
BOOL = {"type": "boolean"}
VEC7 = {"type": "array", "items": NUM, "minItems": 7, "maxItems": 7}
VEC3 = {"type": "array", "items": NUM, "minItems": 3, "maxItems": 3}
NULLABLE_STR = {"type": ["string", "null"]}
NULLABLE_NUM = {"type": ["number", "null"]}


def _obj(props: dict[str, Any], required: list[str] | None = None, extra: bool = True
         ) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": required or list(props),
            "additionalProperties": extra}


ALARM = _obj({"code": STR, "text": STR, "t": NUM, "axis": NULLABLE_STR})
DRIVE = _obj({
    "axis": {"enum": ["d1", "th1", "th2", "th3", "l1", "l2", "l3"]}, "alive": BOOL,
    "state": STR, "statusword": INT, "fault": NULLABLE_STR, "fault_code": INT,
    "position": NULLABLE_NUM, "velocity": NULLABLE_NUM, "current": NULLABLE_NUM,
    "following_error": NULLABLE_NUM, "underruns": INT, "late": INT,
})
STATE = _obj({
    "schema": {"const": "agebot.state/1"}, "t": NUM, "robot_id": STR,
    "mode": {"enum": ["auto", "t1"]},
    "state": {"enum": ["disabled", "standby", "moving", "stopping", "error_stop", "estop"]},
    "units": _obj({"length": {"const": "mm"}, "angle": {"const": "deg"}, "time": {"const": "s"}},
                  ["length", "angle", "time"]),
    "joints": VEC7, "joints_cmd": VEC7, "joint_velocities": VEC7, "X": VEC7, "X_cmd": VEC7,
    "tcp": _obj({"position": VEC3, "rotation_xyz": VEC3}),
    "elbow": {"enum": [1, -1]}, "override": {"type": "number", "minimum": 0, "maximum": 100},
    "estop": BOOL, "enabled": BOOL,
    "control": _obj({"holder": NULLABLE_STR}),
    "program": _obj({"kind": STR, "paused": BOOL}, ["kind"]),
    "drives": {"type": "array", "items": DRIVE, "minItems": 7, "maxItems": 7},
    "alarms": {"type": "array", "items": ALARM},
    "deadline_misses": INT,
    "io": {"type": "object", "additionalProperties": BOOL},
    "io_forced": {"type": "array", "items": STR},
    "jog_message": NULLABLE_STR,
    "jog_pair_mm": {"oneOf": [{"type": "null"},
                              {"type": "array", "items": VEC3, "minItems": 2, "maxItems": 2}]},
    "line": _obj({"cycles": INT, "parts_per_hour": NULLABLE_NUM,
                  "part": {"enum": ["none", "load", "gripper", "unload"]}}),
}, ["schema", "t", "robot_id", "mode", "state", "units", "joints", "joint_velocities", "X",
    "tcp", "override", "estop", "enabled", "program", "drives", "alarms"])
EVENT = _obj({"schema": {"const": "agebot.event/1"}, "t": NUM, "kind": STR}, None)
ERROR = _obj({"ok": {"const": False}, "error": {"type": "string", "minLength": 3},
              "check": {"type": "object"},  # recipes/upload, recipes/check: the report
              "run": {"type": "object"}},  # recipes/run with wait: the run record
             ["ok", "error"], extra=False)
SIGNAL = _obj({"name": STR, "direction": {"enum": ["input", "output"]}, "state": BOOL,
               "forced": BOOL, "source": {"enum": ["simulated", "forced", "program"]}},
              extra=False)
FORCED = {"signal": STR, "state": BOOL, "forced": BOOL}
ALARM_RECORD = _obj({"id": INT, "code": STR, "text": STR, "axis": NULLABLE_STR,
                     "raised_unix_s": NUM, "acknowledged_unix_s": NULLABLE_NUM,
                     "acknowledged_by": NULLABLE_STR, "cleared_unix_s": NULLABLE_NUM},
                    extra=False)
AUDIT_ENTRY = _obj({"id": INT, "time_unix_s": NUM, "who": STR, "action": STR,
                    "detail": {"type": "object"}}, extra=False)
POINT = _obj({"name": STR, "frame": {"enum": ["ACS", "MCS", "PCS"]}, "pcs": NULLABLE_STR,
              "values": VEC7, "elbow": {"enum": [1, -1]}}, ["name", "frame", "values"])


def _ok(props: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    schema = _obj({"ok": {"const": True}, **props},
                  ["ok", *(required if required is not None else list(props))])
    return schema


REPLIES: dict[str, dict[str, Any]] = {
    "state": _ok({"state": STATE}),
    "enable": _ok({"state": {"const": "standby"}}),
    "disable": _ok({"state": STR}),
    "reset": _ok({"state": {"const": "disabled"}}),
    "stop": _ok({"state": STR}),
    "estop": _ok({"state": {"const": "estop"}}),
    "override": _ok({"override": {"type": "number", "minimum": 0, "maximum": 1}}),
    "mode": _ok({"mode": {"enum": ["auto", "t1"]}}),
    "jog": _ok({"jogging": BOOL}, []),
    "move": _ok({"motion_id": STR}),
    "control/acquire": _ok({"holder": STR, "lease": STR, "ttl_s": NUM}),
    "control/release": _ok({"released": STR}),
    "points/list": _ok({"points": {"type": "array", "items": POINT}}),
    "points/get": _ok({"point": POINT}),
    "points/save": _ok({"point": POINT, "replaced": BOOL}),
    "points/delete": _ok({"deleted": STR}),
    "kinematics/forward": _ok({"X": VEC7}),
    "kinematics/inverse": _ok({"joints": VEC7}),
    "alarms/history": _ok({"alarms": {"type": "array", "items": ALARM_RECORD}}),
    "audit/list": _ok({"entries": {"type": "array", "items": AUDIT_ENTRY}}),
    "io/list": _ok({"signals": {"type": "array", "items": SIGNAL}}),
    "io/force": _ok(FORCED),
    "io/release": _ok(FORCED),
}


def all_schemas() -> dict[str, dict[str, Any]]:
    """File name -> schema."""
    out = {"state.json": STATE, "event.json": EVENT, "error.json": ERROR}
    for verb, schema in REPLIES.items():
        out[f"reply.{verb.replace('/', '.')}.json"] = schema
    return {name: {"$schema": DRAFT, "$id": f"agebot/{name}", **schema}
            for name, schema in out.items()}


def write(directory: Path = SCHEMA_DIR) -> list[Path]:
    """Write every schema file."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, schema in all_schemas().items():
        path = directory / name
        path.write_text(json.dumps(schema, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        paths.append(path)
    return paths


def stale(directory: Path = SCHEMA_DIR) -> list[str]:
    """Names of schema files that differ from :func:`all_schemas`."""
    bad = []
    for name, schema in all_schemas().items():
        path = directory / name
        text = json.dumps(schema, indent=2, sort_keys=True) + "\n"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            bad.append(name)
    return bad


if __name__ == "__main__":
    if "--check" in sys.argv:
        missing = stale()
        print("schemas current" if not missing else f"stale: {', '.join(missing)}")
        raise SystemExit(1 if missing else 0)
    for written in write():
        print(written)
