"""Read recipe YAML safely and report every problem at its line and column.

Safety, beyond ``yaml.safe_load``: the text is capped at :data:`MAX_RECIPE_BYTES`, nesting at
:data:`MAX_DEPTH` and the node count at :data:`MAX_NODES`; anchors, aliases (billion laughs),
merge keys, explicit tags, duplicate keys, non-text keys and several documents are refused.
The document is built from the parser's event stream without recursion, so no input can
exhaust the stack. Octal-looking numbers (``010``) are refused, and ``1e5`` reads as a number
(plain PyYAML reads it as text).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import yaml
from pydantic import ValidationError

from agebot_core.recipe import Recipe, RecipeError, RecipeIssue, ResolvedRecipe, resolve_recipe
from agebot_core.recipe.errors import Key, RawIssue, format_path, raw_issues, short_value

MAX_RECIPE_BYTES = 256 * 1024
"""Largest recipe text [bytes of UTF-8]."""
MAX_DEPTH = 64
"""Deepest nesting of mappings and lists."""
MAX_NODES = 100_000
"""Most scalars, mappings and lists in one recipe."""

_STR = "tag:yaml.org,2002:str"
_TIMESTAMP = "tag:yaml.org,2002:timestamp"
_INT = "tag:yaml.org,2002:int"
_OCTAL = re.compile(r"[-+]?0[0-9_]+\Z")


class _PyLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e5`` and ``2E-3`` as numbers."""


if getattr(yaml, "__with_libyaml__", False):
    class _CLoader(yaml.CSafeLoader):
        """The same on libyaml's parser (about 15 times faster)."""

    _Loader: type[Any] = _CLoader
else:  # pragma: no cover - PyYAML built without libyaml
    _Loader = _PyLoader

_cls: type[Any]
for _cls in (_PyLoader, _Loader):
    _cls.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )


@dataclass
class _Node:
    """Where a value stands in the text."""

    line: int
    column: int
    text: str | None = None
    """Scalar as written (quoted if it was)."""
    key_line: int | None = None
    key_column: int | None = None
    children: dict[Key, _Node] | list[_Node] | None = None


class _Refused(Exception):
    def __init__(self, mark: Any, message: str) -> None:
        super().__init__(message)
        self.line = mark.line + 1 if mark is not None else None
        self.column = mark.column + 1 if mark is not None else None
        self.message = message


@dataclass
class _Open:
    value: dict[str, Any] | list[Any]
    node: _Node
    key: tuple[str, int, int] | None = None
    """Key waiting for its value: text, line, column."""
    key_lines: dict[str, int] = field(default_factory=dict)
    start_index: int = 0
    flow: bool = False


def _scalar(loader: Any, ev: yaml.ScalarEvent, as_key: bool) -> tuple[Any, str]:
    tag = loader.resolve(yaml.ScalarNode, ev.value, ev.implicit)
    text = ev.value if ev.style in (None, "", "|", ">") else f"{ev.style}{ev.value}{ev.style}"
    if len(text) > 80:
        text = text[:77] + "..."
    if as_key:
        if tag != _STR:
            kind = tag.rsplit(":", 1)[-1]
            if kind == "merge":
                raise _Refused(ev.start_mark, "merge keys (<<) are refused")
            raise _Refused(ev.start_mark, f"key {ev.value!r} reads as {kind}, not text; "
                           f"quote it: '{ev.value}'")
        return ev.value, text
    if tag == _TIMESTAMP:
        return ev.value, text
    if tag == _INT and _OCTAL.match(ev.value):
        raise _Refused(ev.start_mark, f"{ev.value} has a leading zero, which YAML 1.1 reads "
                       f"as octal; write it without the zero")
    node = yaml.ScalarNode(tag, ev.value, cast(Any, ev.start_mark), cast(Any, ev.end_mark),
                           ev.style)
    try:
        return loader.construct_object(node), text
    except (yaml.YAMLError, ValueError, OverflowError) as exc:
        raise _Refused(ev.start_mark, f"cannot read {text!r}: {exc}") from None


def _compose(loader: Any, loader_text: str) -> tuple[Any, _Node]:
    """Build the one document of the stream as plain data plus a tree of positions."""
    ev = loader.get_event()
    assert isinstance(ev, yaml.StreamStartEvent)
    if loader.check_event(yaml.StreamEndEvent):
        raise _Refused(None, "the recipe is empty")
    loader.get_event()  # DocumentStart
    stack: list[_Open] = []
    count = 0
    while True:
        ev = loader.get_event()
        if isinstance(ev, yaml.AliasEvent):
            raise _Refused(ev.start_mark, f"aliases (*{ev.anchor}) are refused")
        if isinstance(ev, yaml.NodeEvent):
            if ev.anchor is not None:
                raise _Refused(ev.start_mark, f"anchors (&{ev.anchor}) are refused")
            tag = getattr(ev, "tag", None)
            if tag is not None:
                raise _Refused(ev.start_mark, f"tags ({tag}) are refused")
            count += 1
            if count > MAX_NODES:
                raise _Refused(ev.start_mark, f"the recipe has more than {MAX_NODES} values")
        mark = ev.start_mark
        parent = stack[-1] if stack else None
        as_key = parent is not None and isinstance(parent.value, dict) and parent.key is None
        if isinstance(ev, yaml.MappingStartEvent | yaml.SequenceStartEvent):
            if as_key:
                raise _Refused(mark, "keys must be text, not mappings or lists")
            if len(stack) >= MAX_DEPTH:
                raise _Refused(mark, f"nesting is deeper than {MAX_DEPTH} levels")
            is_map = isinstance(ev, yaml.MappingStartEvent)
            node = _Node(mark.line + 1, mark.column + 1, children={} if is_map else [])
            stack.append(_Open({} if is_map else [], node, start_index=mark.index,
                               flow=bool(ev.flow_style)))
            continue
        if isinstance(ev, yaml.ScalarEvent):
            value, text = _scalar(loader, ev, as_key)
            node = _Node(mark.line + 1, mark.column + 1, text=text)
        elif isinstance(ev, yaml.MappingEndEvent | yaml.SequenceEndEvent):
            done = stack.pop()
            value, node = done.value, done.node
            parent = stack[-1] if stack else None
            start = done.start_index
            end = ev.end_mark.index if ev.end_mark is not None else start
            if done.flow and 0 <= start < end and end - start <= 80 \
                    and "\n" not in loader_text[start:end]:
                node.text = loader_text[start:end]
        else:
            raise _Refused(mark, f"unexpected YAML event {type(ev).__name__}")
        if parent is None:
            break
        if isinstance(parent.value, list):
            parent.value.append(value)
            assert isinstance(parent.node.children, list)
            parent.node.children.append(node)
        elif parent.key is None:
            if value in parent.value:
                first = parent.key_lines[value]
                raise _Refused(mark, f"duplicate key {value!r} (first at line {first})")
            parent.key = (value, node.line, node.column)
            parent.key_lines[value] = node.line
        else:
            key, node.key_line, node.key_column = parent.key
            parent.value[key] = value
            assert isinstance(parent.node.children, dict)
            parent.node.children[key] = node
            parent.key = None
    loader.get_event()  # DocumentEnd
    if not loader.check_event(yaml.StreamEndEvent):
        raise _Refused(loader.peek_event().start_mark,
                       "a recipe is one YAML document; found a second one")
    return value, node


def _line_col(text: str, index: int) -> tuple[int, int]:
    before = text[:index]
    return before.count("\n") + 1, index - (before.rfind("\n") + 1) + 1


def _parse(text: str, source: str) -> tuple[Any, _Node]:
    if not isinstance(text, str):
        raise RecipeError([RecipeIssue(path="", line=None, column=None, value=None,
                                       message=f"recipe text must be str, got "
                                       f"{type(text).__name__}")], source)
    size = len(text.encode("utf-8", "surrogatepass")) if len(text) <= MAX_RECIPE_BYTES else \
        len(text)
    if size > MAX_RECIPE_BYTES:
        raise RecipeError([RecipeIssue(path="", line=None, column=None, value=None,
                                       message=f"the recipe is {size} bytes; at most "
                                       f"{MAX_RECIPE_BYTES} are accepted")], source)
    loader: Any = None
    try:
        loader = _Loader(text)
        return _compose(loader, text)
    except _Refused as exc:
        line, col, message = exc.line, exc.column, exc.message
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        col = mark.column + 1 if mark is not None else None
        message = f"YAML syntax: {exc.problem or exc.context}"
        if exc.context and exc.problem:
            message += f" ({exc.context})"
    except yaml.reader.ReaderError as exc:
        line, col = _line_col(text, exc.position)
        char = exc.character
        code = char if isinstance(char, int) else ord(str(char)[:1] or "?")
        message = f"YAML text: {exc.reason} (character #x{code:04x})"
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        line = col = None
        message = f"YAML: {exc}"
    finally:
        if loader is not None:
            loader.dispose()
    raise RecipeError([RecipeIssue(path="", line=line, column=col, value=None,
                                   message=message)], source)


def parse_yaml(text: str, source: str = "<recipe>") -> Any:
    """The YAML text as plain data (dicts, lists, str, int, float, bool), read safely.

    Raises:
        RecipeError: on a syntax error or a refused construct, with its line and column.
    """
    return _parse(text, source)[0]


def _place(root: _Node, raw: RawIssue) -> RecipeIssue:
    node: _Node | None = root
    found = True
    for key in raw["keys"]:
        assert node is not None
        children = node.children
        child: _Node | None = None
        if isinstance(children, dict) and isinstance(key, str):
            child = children.get(key)
        elif isinstance(children, list) and isinstance(key, int) and 0 <= key < len(children):
            child = children[key]
        if child is None:
            found = False
            break
        node = child
    assert node is not None
    use_key = (raw["at_key"] or not found or node.children is not None) \
        and node.key_line is not None
    line = node.key_line if use_key else node.line
    column = node.key_column if use_key else node.column
    value: str | None = None
    if not raw["missing"] and raw["value"] is not None:
        value = node.text if found and node.text is not None else short_value(raw["value"])
    return RecipeIssue(path=format_path(raw["keys"]), line=line, column=column, value=value,
                       message=raw["message"])


def _positions(root: _Node) -> dict[str, tuple[int, int]]:
    out: dict[str, tuple[int, int]] = {"": (root.line, root.column)}
    todo: list[tuple[tuple[Key, ...], _Node]] = [((), root)]
    while todo:
        keys, node = todo.pop()
        children = node.children
        items = children.items() if isinstance(children, dict) else \
            enumerate(children) if isinstance(children, list) else ()
        for k, child in items:
            sub = (*keys, k)
            if child.key_line is not None and child.key_column is not None:
                out[format_path(sub)] = (child.key_line, child.key_column)
            else:
                out[format_path(sub)] = (child.line, child.column)
            todo.append((sub, child))
    return out


@dataclass(frozen=True)
class LoadedRecipe:
    """A recipe with its text and the position of every path in it."""

    recipe: Recipe
    source: str
    text: str
    positions: Mapping[str, tuple[int, int]]
    """``path -> (line, column)``, 1-based, for every key and list item."""

    def position(self, path: str) -> tuple[int, int] | None:
        """Line and column of ``path`` or of its nearest enclosing part that is in the text."""
        while True:
            if path in self.positions:
                return self.positions[path]
            cut = max(path.rfind("."), path.rfind("["))
            if cut <= 0:
                return self.positions.get("")
            path = path[:cut]

    def resolved(self) -> ResolvedRecipe:
        """The recipe in SI with defaults applied (see ``agebot_core.recipe.resolve``)."""
        return resolve_recipe(self.recipe)


def load_recipe_located(text: str, source: str = "<recipe>") -> LoadedRecipe:
    """Like :func:`load_recipe`, keeping the text positions for later reports."""
    data, root = _parse(text, source)
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as exc:
        issues = [_place(root, r) for r in raw_issues(exc, data)]
        issues.sort(key=lambda i: (i["line"] or 0, i["column"] or 0))
        raise RecipeError(issues, source) from None
    return LoadedRecipe(recipe, source, text, _positions(root))


def load_recipe(text: str, source: str = "<recipe>") -> Recipe:
    """Parse and validate recipe YAML text.

    Args:
        text: the YAML (at most :data:`MAX_RECIPE_BYTES` bytes as UTF-8).
        source: name used in the report, e.g. the file name.

    Raises:
        RecipeError: ``.errors`` holds ``{path, line, column, value, message}`` per issue.
    """
    return load_recipe_located(text, source).recipe


def read_recipe_text(path: str | Path) -> str:
    """Read a recipe file as UTF-8 text, refusing files over the size cap."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = f.read(MAX_RECIPE_BYTES + 1)
    except OSError as exc:
        raise RecipeError([RecipeIssue(path="", line=None, column=None, value=None,
                                       message=f"cannot read the file: {exc.strerror}")],
                          str(path)) from None
    if len(data) > MAX_RECIPE_BYTES:
        raise RecipeError([RecipeIssue(path="", line=None, column=None, value=None,
                                       message=f"the file is larger than {MAX_RECIPE_BYTES} "
                                       "bytes")], str(path))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise RecipeError([RecipeIssue(path="", line=line, column=None, value=None,
                                       message=f"the file is not UTF-8 (byte {exc.start})")],
                          str(path)) from None


def load_recipe_file(path: str | Path) -> LoadedRecipe:
    """Read and validate a recipe file; the report names the file."""
    return load_recipe_located(read_recipe_text(path), str(path))
