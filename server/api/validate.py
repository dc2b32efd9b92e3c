"""Validation of API payloads: every refusal names the field, the value and what is expected."""

from __future__ import annotations

import json
import math
import reprlib
from collections.abc import Sequence
from typing import Any

from agebot_core.params import AXIS_NAMES, X_NAMES

FRAMES = ("ACS", "MCS", "PCS")
MAX_PAYLOAD_BYTES = 256 * 1024
_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist, _SHORT.maxtuple = 3, 4, 8, 8
_SHORT.maxstring, _SHORT.maxlong, _SHORT.maxother = 60, 40, 60


def show(value: Any) -> str:
    """``repr`` of a value for a message, shortened: a refusal never echoes a huge field."""
    return _SHORT.repr(value)


class ApiError(ValueError):
    """A request is refused; the message is sent back as ``error``, ``extra`` beside it."""

    def __init__(self, message: str, **extra: object) -> None:
        super().__init__(message)
        self.extra = extra


def _reject_constant(name: str) -> float:
    raise ApiError(f"payload contains {name}: numbers must be finite")


def parse_payload(raw: bytes | None) -> dict[str, Any]:
    """The JSON object of a query (empty payload = ``{}``); NaN and Infinity are refused."""
    if not raw:
        return {}
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise ApiError(f"payload is {len(raw)} bytes, over the {MAX_PAYLOAD_BYTES} byte limit")
    try:
        data = json.loads(raw, parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise ApiError(f"payload is not UTF-8 JSON: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise ApiError(f"payload is not valid JSON: {exc.msg} at line {exc.lineno} column "
                       f"{exc.colno}") from exc
    except RecursionError as exc:
        raise ApiError("payload is nested too deeply") from exc
    if not isinstance(data, dict):
        raise ApiError(f"payload must be a JSON object, got {type(data).__name__}")
    return data


def number(payload: dict[str, Any], field: str, *, default: float | None = None,
           low: float | None = None, high: float | None = None, unit: str = "",
           exclusive_low: bool = False) -> float:
    """A finite number within ``low..high`` (``unit`` for the message)."""
    value = payload.get(field, default)
    if value is None:
        raise ApiError(f"{field} is missing: expected a number{' in ' + unit if unit else ''}")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ApiError(f"{field} = {show(value)} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ApiError(f"{field} = {value} must be finite")
    u = f" {unit}" if unit else ""
    if low is not None and (value <= low if exclusive_low else value < low):
        raise ApiError(f"{field} = {value:g}{u} is outside {_range(low, high)}{u}"
                       + (" (must be > 0)" if exclusive_low and low == 0 else ""))
    if high is not None and value > high:
        raise ApiError(f"{field} = {value:g}{u} is outside {_range(low, high)}{u}")
    return value


def _range(low: float | None, high: float | None) -> str:
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return f"{lo}..{hi}"


def text(payload: dict[str, Any], field: str, *, default: str | None = None,
         choices: Sequence[str] | None = None, max_length: int = 4096) -> str:
    """A string, optionally one of ``choices``."""
    value = payload.get(field, default)
    if value is None:
        raise ApiError(f"{field} is missing: expected "
                       + (f"one of {', '.join(choices)}" if choices else "a string"))
    if not isinstance(value, str):
        raise ApiError(f"{field} = {show(value)} must be a string")
    if len(value) > max_length:
        raise ApiError(f"{field} is {len(value)} characters long, over {max_length}")
    if choices is not None and value not in choices:
        raise ApiError(f"{field} = {show(value)} is not one of {', '.join(choices)}")
    return value


def optional_text(payload: dict[str, Any], field: str) -> str | None:
    """A string or null/absent."""
    return None if payload.get(field) is None else text(payload, field)


def flag(payload: dict[str, Any], field: str, default: bool = False) -> bool:
    """A boolean."""
    value = payload.get(field, default)
    if not isinstance(value, bool):
        raise ApiError(f"{field} = {show(value)} must be true or false")
    return value


def vector(payload: dict[str, Any], field: str, length: int, names: Sequence[str] = ()
           ) -> list[float]:
    """A list of ``length`` finite numbers."""
    value = payload.get(field)
    if not isinstance(value, list):
        raise ApiError(f"{field} = {show(value)} must be a list of {length} numbers"
                       + (f" ({' '.join(names)})" if names else ""))
    if len(value) != length:
        raise ApiError(f"{field} has {len(value)} values, expected {length}"
                       + (f" ({' '.join(names)})" if names else ""))
    out = []
    for i, v in enumerate(value):
        label = f"{field}[{i}]" + (f" ({names[i]})" if names else "")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ApiError(f"{label} = {show(v)} must be a finite number")
        out.append(float(v))
    return out


def frame_and_names(payload: dict[str, Any], default: str = "ACS") -> tuple[str, str | None]:
    """``frame`` (ACS, MCS, PCS) and ``pcs`` (required for PCS)."""
    frame = text(payload, "frame", default=default, choices=FRAMES)
    pcs = optional_text(payload, "pcs")
    if frame == "PCS" and pcs is None:
        raise ApiError("pcs is missing: frame PCS needs the name of a work-object frame")
    return frame, (pcs if frame == "PCS" else None)


def axis_index(frame: str, axis: Any) -> int:
    """Index of ``axis`` among the coordinates of ``frame``."""
    names = AXIS_NAMES if frame == "ACS" else X_NAMES
    if not isinstance(axis, str) or axis not in names:
        raise ApiError(f"axis = {show(axis)} is not a {frame} coordinate "
                       f"(one of {' '.join(names)})")
    return names.index(axis)
