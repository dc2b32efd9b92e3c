"""Fuzzing the recipe loader: random YAML and mutated good recipes only ever give RecipeError.

A recipe that survives a mutation must also resolve to finite SI values. A watchdog turns a
hang into a failure (the caps of the loader bound the work; this is not a timing test).
"""

from __future__ import annotations

import copy
import math
import signal
from collections.abc import Iterator
from dataclasses import fields, is_dataclass
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agebot_core.recipe import RecipeError, resolve_recipe, validate_recipe
from server.recipes import example_recipes, load_recipe, parse_yaml

TEXTS = {name: path.read_text(encoding="utf-8") for name, path in example_recipes().items()}
DATA = {name: parse_yaml(text, name) for name, text in TEXTS.items()}
WATCHDOG_S = 60

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(autouse=True)
def watchdog() -> Iterator[None]:
    """Fail instead of hanging forever."""
    def timeout(signum: int, frame: Any) -> None:
        raise AssertionError(f"the loader did not return within {WATCHDOG_S} s")
    old = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(WATCHDOG_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _finite(obj: Any) -> bool:
    if isinstance(obj, bool) or obj is None or isinstance(obj, str | int):
        return True
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, tuple | list):
        return all(_finite(v) for v in obj)
    if is_dataclass(obj):
        return all(_finite(getattr(obj, f.name)) for f in fields(obj))
    return True


def check_text(text: str) -> None:
    """The property: a recipe or a RecipeError, and what loads resolves cleanly."""
    try:
        recipe = load_recipe(text, "fuzz.yaml")
    except RecipeError as exc:
        assert exc.errors
        for issue in exc.errors:
            assert set(issue) == {"path", "line", "column", "value", "message"}
            assert issue["message"]
            assert issue["line"] is None or issue["line"] >= 1
        assert str(exc)
        return
    resolved = resolve_recipe(recipe)
    assert _finite(resolved)
    for _ in zip(range(200_000), resolved.flat(), strict=False):
        pass


def check_data(data: Any) -> None:
    try:
        recipe = validate_recipe(data)
    except RecipeError as exc:
        assert exc.errors and str(exc)
        return
    assert _finite(resolve_recipe(recipe))


# --------------------------------------------------------------------------- random YAML

_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789 -_:,.[]{}#&*!|>'\"%@`?\n\t\\~=<+^$"
_TOKENS = ["recipe", "steps", "ptp", "lin", "to", "speed", ".nan", ".inf", "&a", "*a",
           "!!python/object", "<<", "---", "- ", ": ", "\u00e9", "\x00"]
YAML_ALPHABET = st.sampled_from([*_CHARS, *_TOKENS])


@SETTINGS
@given(st.lists(YAML_ALPHABET, max_size=300).map("".join))
def test_random_text_never_crashes(text: str) -> None:
    check_text(text)


@SETTINGS
@given(st.text(max_size=400))
def test_random_unicode_never_crashes(text: str) -> None:
    check_text(text)


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(-(10**400), 10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.sampled_from(["50%", "on", "off", "ACS", "MCS", "PCS", "home", "washing", "open"]),
)
keys = st.one_of(st.sampled_from(["recipe", "steps", "points", "ptp", "lin", "circ", "nurbs",
                                  "to", "via", "speed", "blend", "frame", "X", "joints",
                                  "chamber", "name", "repeat", "times", "io", "spray", "dwell",
                                  "defaults", "units", "tool", "control_points", "knots"]),
                 st.text(max_size=8))
documents = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(keys, inner, max_size=6)), max_leaves=40)


@SETTINGS
@given(documents, st.booleans())
def test_random_yaml_documents_never_crash(doc: Any, flow: bool) -> None:
    check_text(yaml.safe_dump(doc, default_flow_style=flow, allow_unicode=True))
    check_data(doc)


@SETTINGS
@given(st.dictionaries(keys, documents, max_size=8), st.sampled_from(sorted(DATA)))
def test_random_top_level_keys_never_crash(extra: dict[str, Any], name: str) -> None:
    data = copy.deepcopy(DATA[name])
    data.update(extra)
    check_data(data)
    check_text(yaml.safe_dump(data))


# --------------------------------------------------------------------------- mutations

def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


PATHS = {name: list(_paths(data))[1:] for name, data in DATA.items()}


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for key in path:
        node = node[key]
    return node


def _deep(depth: int) -> Any:
    node: Any = 1
    for i in range(depth):
        node = [node] if i % 2 else {"steps": node}
    return node


replacements = st.one_of(
    scalars,
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 10**30,
                     10**4000, 0, -1, 1001, "", "x" * 3000, [], {}, [[]], {"": None}]),
    st.integers(10, 80).map(_deep),
    documents,
)


@st.composite
def mutated(draw: st.DrawFn) -> Any:
    name = draw(st.sampled_from(sorted(DATA)))
    data = copy.deepcopy(DATA[name])
    for _ in range(draw(st.integers(1, 4))):
        paths = list(_paths(data))[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        key = path[-1]
        action = draw(st.sampled_from(["delete", "replace", "swap_type", "duplicate", "rename",
                                       "wrap"]))
        if action == "delete":
            del parent[key]
        elif action == "replace":
            parent[key] = draw(replacements)
        elif action == "swap_type":
            value = parent[key]
            parent[key] = ([value] if not isinstance(value, list)
                           else {"x": value} if draw(st.booleans()) else str(value))
        elif action == "duplicate" and isinstance(parent, list):
            parent.insert(key, copy.deepcopy(parent[key]))
        elif action == "rename" and isinstance(parent, dict):
            parent[draw(keys)] = parent.pop(key)
        elif action == "wrap":
            parent[key] = {"repeat": {"times": draw(st.integers(-5, 2000)),
                                      "steps": [parent[key]]}}
    return data


@SETTINGS
@given(mutated())
def test_mutated_good_recipes_never_crash(data: Any) -> None:
    check_data(data)
    check_text(yaml.safe_dump(data, allow_unicode=True, sort_keys=False))


@st.composite
def text_mutations(draw: st.DrawFn) -> str:
    name = draw(st.sampled_from(sorted(TEXTS)))
    lines = TEXTS[name].splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["delete", "duplicate", "indent", "dedent", "insert",
                                       "truncate", "swap"]))
        if action == "delete":
            del lines[i]
        elif action == "duplicate":
            lines.insert(i, lines[i])
        elif action == "indent":
            lines[i] = "  " + lines[i]
        elif action == "dedent":
            lines[i] = lines[i][draw(st.integers(1, 4)):]
        elif action == "insert":
            line = lines[i]
            at = draw(st.integers(0, len(line)))
            lines[i] = line[:at] + draw(st.lists(YAML_ALPHABET, max_size=6).map("".join)) + \
                line[at:]
        elif action == "truncate":
            lines = lines[:i]
        else:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        if not lines:
            break
    return "".join(lines)


@SETTINGS
@given(text_mutations())
def test_mutated_recipe_text_never_crashes(text: str) -> None:
    check_text(text)


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 30), st.integers(1, 9))
def test_alias_bombs_of_any_shape_are_refused(levels: int, width: int) -> None:
    lines = ["a0: &a0 lol"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    with pytest.raises(RecipeError, match="are refused"):
        load_recipe("\n".join(lines) + "\n")


def test_examples_pass_the_property_unmutated() -> None:
    for text in TEXTS.values():
        load_recipe(text)
        check_text(text)
