"""Recipe errors: one :class:`RecipeIssue` per problem, each naming path, value and expectation.

Pure: the YAML loader in ``server.recipes`` adds the line and column of each issue; the core
fills in ``None`` for them when a recipe comes as plain data (e.g. JSON over the API).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any, TypedDict

from pydantic import ValidationError

from agebot_core.errors import AgebotError

Key = str | int
"""One step of a path into the recipe data: a mapping key or a list index."""


class RecipeIssue(TypedDict):
    """One problem of a recipe (JSON-ready).

    ``path`` is like ``steps[2].chamber.steps[0].lin.speed`` ("" for the whole recipe);
    ``line`` and ``column`` are 1-based positions in the YAML text (``None`` without text);
    ``value`` is the offending value as written (``None`` when it is missing); ``message``
    says what was expected.
    """

    path: str
    line: int | None
    column: int | None
    value: str | None
    message: str


class RecipeError(AgebotError):
    """A recipe is refused; ``errors`` lists every issue found, ``str()`` is a readable report.

    Each report line reads ``source:line:col: path = value: message``, e.g.
    ``washing.yaml:12:24: steps[2].lin.speed = -5: must be > 0 and <= 1000 mm/s``.
    """

    def __init__(self, errors: Sequence[RecipeIssue], source: str = "<recipe>") -> None:
        assert errors, "a RecipeError needs at least one issue"
        self.errors: list[RecipeIssue] = list(errors)
        self.source = source
        super().__init__(self.report())

    def report(self) -> str:
        """The issues, one per line."""
        return "\n".join(format_issue(issue, self.source) for issue in self.errors)

    def __str__(self) -> str:
        return self.report()


def format_issue(issue: RecipeIssue, source: str = "<recipe>") -> str:
    """Render one issue as ``source:line:col: path = value: message``."""
    where = source
    if issue["line"] is not None:
        where += f":{issue['line']}"
        if issue["column"] is not None:
            where += f":{issue['column']}"
    what = issue["path"]
    if issue["value"] is not None:
        what = f"{what} = {issue['value']}" if what else issue["value"]
    return f"{where}: {what}: {issue['message']}" if what else f"{where}: {issue['message']}"


_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*\Z")


def format_path(keys: Sequence[Key]) -> str:
    """``("steps", 2, "lin", "speed")`` -> ``steps[2].lin.speed``."""
    out = ""
    for key in keys:
        if isinstance(key, int):
            out += f"[{key}]"
        elif _IDENT.match(key):
            out += f".{key}" if out else key
        else:
            out += f"[{key!r}]"
    return out


def short_value(value: Any, limit: int = 60) -> str:
    """A compact, bounded rendering of a value for a report."""
    if isinstance(value, bool):
        text = "on" if value else "off"
    elif isinstance(value, int):
        text = str(value) if abs(value) < 10**30 else f"<{value.bit_length()}-bit integer>"
    elif isinstance(value, float):
        text = repr(value) if math.isfinite(value) else {"nan": ".nan", "inf": ".inf",
                                                          "-inf": "-.inf"}[repr(value)]
    elif isinstance(value, str):
        text = repr(value)
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k}: {short_value(v, limit)}" for k, v in list(value.items())[:8])
        text += ", ...}" if len(value) > 8 else "}"
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(short_value(v, limit) for v in list(value)[:8])
        text += ", ...]" if len(value) > 8 else "]"
    elif value is None:
        text = "null"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class RawIssue(TypedDict):
    """An issue before the loader has placed it: ``keys`` walk the recipe data."""

    keys: tuple[Key, ...]
    at_key: bool
    """True when the issue is about the key itself (unknown or invalid key), not its value."""
    missing: bool
    """True when the value is absent (a required key)."""
    value: Any
    message: str


_PLAIN_MESSAGES: dict[str, str] = {
    "missing": "is required",
    "finite_number": "must be a finite number (no NaN or infinity)",
    "string_type": "must be text",
    "bool_type": "must be on or off",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "dict_type": "must be a mapping",
    "model_type": "must be a mapping",
    "model_attributes_type": "must be a mapping",
    "int_type": "must be a whole number",
    "int_from_float": "must be a whole number",
    "int_parsing": "must be a whole number",
    "recursion_loop": "is nested too deeply",
}


def _message(err: dict[str, Any]) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    value = err.get("input")
    if kind == "float_type" or kind == "float_parsing":
        if isinstance(value, int) and not isinstance(value, bool):
            return "is far too large for a number"
        if isinstance(value, str):
            return "must be a number, not text"
        return "must be a number"
    if kind == "literal_error":
        return f"must be {ctx.get('expected', 'one of the allowed values')}"
    if kind in ("too_short", "too_long"):
        bound = "at least" if kind == "too_short" else "at most"
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        return f"must have {bound} {n} item{'s' if n != 1 else ''}, got {ctx.get('actual_length')}"
    if kind == "string_too_long":
        return f"must be at most {ctx.get('max_length')} characters"
    if kind in _PLAIN_MESSAGES:
        return _PLAIN_MESSAGES[kind]
    msg = str(err.get("msg", kind))
    return msg[:1].lower() + msg[1:]


def _index_in(el: Key, seq: list[Any] | tuple[Any, ...]) -> bool:
    return isinstance(el, int) and not isinstance(el, bool) and 0 <= el < len(seq)


def _real_keys(loc: Sequence[Key], data: Any, missing: bool) -> tuple[list[Key], Any, bool]:
    """Walk ``data`` along a pydantic ``loc``, dropping union tags; returns keys, value, at_key."""
    keys: list[Key] = []
    cur = data
    at_key = False
    last = len(loc) - 1
    for i, el in enumerate(loc):
        if el == "[key]":
            at_key = True
            continue
        if isinstance(cur, dict) and el in cur:
            keys.append(el)
            cur = cur[el]
        elif isinstance(cur, list | tuple) and _index_in(el, cur):
            assert isinstance(el, int)
            keys.append(el)
            cur = cur[el]
        elif missing and i == last:
            keys.append(el)
            cur = None
        # otherwise ``el`` is a union tag: it names no key in the data
    return keys, cur, at_key


def raw_issues(exc: ValidationError, data: Any) -> list[RawIssue]:
    """Convert a pydantic error on ``data`` to issues keyed by the real data path."""
    out: list[RawIssue] = []
    for err in exc.errors(include_url=False):
        ctx = err.get("ctx") or {}
        missing = err["type"] == "missing"
        keys, value, at_key = _real_keys(err["loc"], data, missing)
        subs = ctx.get("issues")
        if subs:
            for suffix, sub_value, message, sub_at_key in subs:
                out.append(RawIssue(keys=(*keys, *suffix), at_key=sub_at_key, missing=False,
                                    value=sub_value, message=message))
            continue
        out.append(RawIssue(keys=tuple(keys), at_key=at_key, missing=missing,
                            value=None if missing else err.get("input", value),
                            message=_message(dict(err))))
    return out


def issues_from_raw(raw: Sequence[RawIssue]) -> list[RecipeIssue]:
    """Issues without a position (data that did not come from YAML text)."""
    return [
        RecipeIssue(path=format_path(r["keys"]), line=None, column=None,
                    value=None if r["missing"] or r["value"] is None
                    else short_value(r["value"]),
                    message=r["message"])
        for r in raw
    ]
