"""Recipe YAML loader: examples load, broken recipes fail at the expected line and path."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest

from agebot_core.recipe import ChamberBlock, RecipeError, resolve_recipe
from server.recipes import (
    MAX_DEPTH,
    MAX_RECIPE_BYTES,
    RECIPES_DIR,
    example_recipes,
    load_recipe,
    load_recipe_file,
    load_recipe_located,
    parse_yaml,
)
from server.recipes import loader as loader_module

EXAMPLES = sorted(example_recipes().values())
BROKEN = sorted((RECIPES_DIR / "broken").glob("*.yaml"))
_EXPECT = re.compile(r"# expect: line=(\d+) path=(\S*) message=(.*)$")

GOOD = """\
recipe: t
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
steps:
  - ptp: {to: home, speed: 50%}
"""


def refused(text: str) -> RecipeError:
    with pytest.raises(RecipeError) as info:
        load_recipe(text, "t.yaml")
    return info.value


def test_the_three_required_examples_exist() -> None:
    assert {"degrease-housing", "paint-strip", "rinse-dry"} <= set(example_recipes())


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_every_example_loads_and_resolves(path: Path) -> None:
    loaded = load_recipe_file(path)
    assert loaded.recipe.recipe == path.stem
    resolved = loaded.resolved()
    assert resolved.tool is not None and resolved.tool[2] == pytest.approx(0.12)
    assert resolved.taught_points() == ()
    flat = list(resolved.flat())
    assert flat and all(a.action.path in loaded.positions or a.chamber_dwell for a in flat)
    assert any(isinstance(s, ChamberBlock) for s in resolved.steps)


def test_degrease_example_visits_all_three_chambers() -> None:
    resolved = load_recipe_file(example_recipes()["degrease-housing"]).resolved()
    chambers = [s.name for s in resolved.steps if isinstance(s, ChamberBlock)]
    assert chambers == ["washing", "rinsing", "drying"]


def test_paint_strip_example_has_nurbs_passes_in_the_washing_chamber() -> None:
    resolved = load_recipe_file(example_recipes()["paint-strip"]).resolved()
    nurbs = [f for f in resolved.flat() if type(f.action).__name__ == "NurbsMotion"]
    assert len(nurbs) >= 5 and {f.chamber for f in nurbs} == {"washing", "rinsing"}


def test_broken_recipes_live_outside_the_top_level() -> None:
    assert BROKEN, "recipes/broken/ holds the deliberately broken recipes"
    assert not {p.name for p in BROKEN} & {p.name for p in EXAMPLES}


@pytest.fixture(params=["libyaml", "python"])
def parser(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run a test on libyaml's parser (the default) and on PyYAML's pure-Python fallback."""
    if request.param == "python":
        monkeypatch.setattr(loader_module, "_Loader", loader_module._PyLoader)
    return str(request.param)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_both_parsers_read_the_examples_alike(path: Path, parser: str) -> None:
    assert load_recipe_file(path).recipe == load_recipe(path.read_text())


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.stem)
def test_broken_recipe_is_refused_at_the_expected_line_and_path(path: Path, parser: str) -> None:
    text = path.read_text(encoding="utf-8")
    expected = [m for m in (_EXPECT.match(line) for line in text.splitlines()) if m]
    assert expected, f"{path.name} needs a '# expect: line=N path=P message=REGEX' comment"
    with pytest.raises(RecipeError) as info:
        load_recipe_file(path)
    report = str(info.value)
    for m in expected:
        line, where, pattern = int(m[1]), m[2], m[3]
        hits = [e for e in info.value.errors
                if e["line"] == line and e["path"] == where and re.search(pattern, e["message"])]
        assert hits, f"{path.name}: expected line {line} {where!r} ~ {pattern!r}, got:\n{report}"
        assert f"{path}:{line}:" in report


def test_report_format_names_file_line_column_path_value_and_expectation() -> None:
    text = GOOD.replace("speed: 50%}", "speed: 50%}\n  - lin: {to: home, speed: -5}")
    err = refused(text)
    assert str(err) == "t.yaml:6:28: steps[1].lin.speed = -5: must be > 0 and <= 1000 mm/s"
    assert err.errors == [{"path": "steps[1].lin.speed", "line": 6, "column": 28, "value": "-5",
                           "message": "must be > 0 and <= 1000 mm/s"}]


def test_several_issues_are_all_reported_in_line_order() -> None:
    text = GOOD + "  - lin: {to: home, speed: 0}\n  - dwell: -1\n  - io: {spray: maybe}\n"
    err = refused(text)
    assert [(e["line"], e["path"]) for e in err.errors] == [
        (6, "steps[1].lin.speed"), (7, "steps[2].dwell"), (8, "steps[3].io.spray")]
    assert len(str(err).splitlines()) == 3


def test_missing_key_points_at_its_parent() -> None:
    err = refused("recipe: t\nsteps:\n  - lin:\n      speed: 100\n")
    assert err.errors[0]["path"] == "steps[0].lin.to"
    assert err.errors[0]["line"] == 3 and err.errors[0]["message"] == "is required"
    assert err.errors[0]["value"] is None


def test_value_is_shown_as_written() -> None:
    err = refused(GOOD.replace("50%", "'fast'"))
    assert err.errors[0]["value"] == "'fast'"
    err = refused(GOOD.replace("joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]",
                               "joints: [600, 0, 60]"))
    assert err.errors[0]["value"] == "[600, 0, 60]" and err.errors[0]["line"] == 3


def test_positions_of_a_loaded_recipe() -> None:
    loaded = load_recipe_located(GOOD + "  - chamber:\n      name: washing\n      steps:\n"
                                 "        - dwell: 2\n", "t.yaml")
    assert loaded.position("steps[0]") == (5, 5)
    assert loaded.position("steps[1].chamber.steps[0]") == (9, 11)
    assert loaded.position("steps[1].chamber.steps[0].dwell") == (9, 11)
    assert loaded.position("steps[1].chamber.steps[7].lin") == (8, 7)
    assert loaded.position("nowhere") == (1, 1)
    block = resolve_recipe(loaded.recipe).steps[1]
    assert isinstance(block, ChamberBlock) and loaded.position(block.steps[0].path) == (9, 11)


# --------------------------------------------------------------------------- YAML safety

def test_size_cap() -> None:
    text = GOOD + "# " + "x" * MAX_RECIPE_BYTES + "\n"
    err = refused(text)
    assert f"at most {MAX_RECIPE_BYTES}" in str(err)


def test_size_cap_counts_utf8_bytes() -> None:
    text = GOOD + "# " + "é" * (MAX_RECIPE_BYTES // 2) + "\n"
    assert len(text) < MAX_RECIPE_BYTES
    assert "bytes; at most" in str(refused(text))


def test_file_size_cap(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    big.write_bytes(GOOD.encode() + b"#" * (MAX_RECIPE_BYTES + 10))
    with pytest.raises(RecipeError, match="larger than"):
        load_recipe_file(big)


def test_non_utf8_file(tmp_path: Path) -> None:
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(GOOD.encode() + b"description: caf\xe9\n")
    with pytest.raises(RecipeError, match=r"latin1.yaml:6: the file is not UTF-8"):
        load_recipe_file(bad)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecipeError, match="cannot read the file"):
        load_recipe_file(tmp_path / "none.yaml")


def test_billion_laughs_is_refused_before_expansion() -> None:
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 9) + "]")
    err = refused("\n".join(lines) + "\n")
    assert err.errors[0]["line"] == 1 and "anchors (&a) are refused" in str(err)


def test_alias_without_anchor_is_refused() -> None:
    with pytest.raises(RecipeError, match=r"t.yaml:1:14: .*(aliases \(\*x\) are refused|"
                                          r"found undefined alias)"):
        load_recipe("description: *x\n", "t.yaml")


@pytest.mark.parametrize("text", [
    "recipe: !!python/object/apply:os.system ['echo hi']\n",
    "recipe: !!str t\n",
    "recipe: !custom t\n",
    "steps: !!seq []\n",
])
def test_tags_are_refused(text: str) -> None:
    assert "are refused" in str(refused(text))


def test_merge_keys_are_refused() -> None:
    err = refused("recipe: t\ndefaults:\n  <<: {speed: 50%}\nsteps: [{dwell: 1}]\n")
    assert err.errors[0]["line"] == 3 and "merge keys (<<) are refused" in str(err)


def test_duplicate_keys_are_refused() -> None:
    err = refused("recipe: t\nsteps: [{dwell: 1}]\nrecipe: u\n")
    assert str(err) == "t.yaml:3:1: duplicate key 'recipe' (first at line 1)"


@pytest.mark.parametrize(("text", "kind"), [
    ("recipe: t\nsteps: [{io: {on: 1}}]\n", "bool"),
    ("recipe: t\n1: x\nsteps: [{dwell: 1}]\n", "int"),
    ("recipe: t\nnull: x\nsteps: [{dwell: 1}]\n", "null"),
    ("recipe: t\n3.5: x\nsteps: [{dwell: 1}]\n", "float"),
])
def test_non_text_keys_are_refused(text: str, kind: str) -> None:
    assert f"reads as {kind}, not text; quote it" in str(refused(text))


def test_complex_keys_are_refused() -> None:
    assert "keys must be text" in str(refused("? [a, b]\n: 1\n"))


def test_two_documents_are_refused() -> None:
    err = refused(GOOD + "---\n" + GOOD)
    assert "one YAML document" in str(err) and err.errors[0]["line"] == 6


@pytest.mark.parametrize("text", ["", "# only a comment\n", "   \n"])
def test_empty_text_is_refused(text: str) -> None:
    assert "empty" in str(refused(text))


def test_null_document_is_not_a_mapping() -> None:
    assert "must be a mapping" in str(refused("---\n...\n"))


def test_deep_nesting_is_refused_without_recursion() -> None:
    depth = 50_000
    err = refused("a: " + "[" * depth + "]" * depth + "\n")
    # libyaml stops at its own limit (1000) first; the pure-Python parser meets ours
    assert re.search(f"nesting is deeper than {MAX_DEPTH} levels|maximum nesting depth",
                     str(err))
    err = refused("a: " + "[" * (MAX_DEPTH + 5) + "]" * (MAX_DEPTH + 5) + "\n")
    assert f"nesting is deeper than {MAX_DEPTH} levels" in str(err)
    err = refused("a: " + "{b: " * 200 + "1" + "}" * 200 + "\n")
    assert "nesting is deeper" in str(err)


def test_syntax_error_has_line_and_column() -> None:
    err = refused("recipe: t\nsteps:\n  - ptp: {to: home\n  - dwell: 1\n")
    issue = err.errors[0]
    assert issue["line"] is not None and issue["line"] >= 3
    assert issue["message"].startswith("YAML syntax:")


def test_control_characters_are_refused_with_position() -> None:
    err = refused("recipe: t\ndescription: a\x07b\n")
    assert err.errors[0]["line"] == 2 and err.errors[0]["column"] == 15
    assert re.fullmatch(r"YAML text: (special|control) characters are not allowed "
                        r"\(character #x0007\)", err.errors[0]["message"])


def test_octal_looking_numbers_are_refused() -> None:
    err = refused(GOOD.replace("[600, 0, 60,", "[600, 0, 060,"))
    assert "leading zero" in str(err) and err.errors[0]["line"] == 3


def test_exponent_numbers_read_as_numbers() -> None:
    data = parse_yaml("a: 1e3\nb: 2.5E-2\nc: -1e+2\nd: 1.0e+999\ne: 1_000\n")
    assert data == {"a": 1000.0, "b": 0.025, "c": -100.0, "d": float("inf"), "e": 1000}
    err = refused(GOOD.replace("speed: 50%}", "speed: 50%}\n  - lin: {to: home, speed: 1e9}"))
    assert err.errors[0]["value"] == "1e9"


def test_huge_integers_are_refused_cleanly() -> None:
    err = refused(GOOD.replace("[600, 0,", "[" + "9" * 5000 + ", 0,"))
    assert err.errors[0]["line"] == 3


def test_dates_stay_text() -> None:
    recipe = load_recipe(GOOD + "description: 2024-05-01\n")
    assert recipe.description == "2024-05-01"


def test_on_off_read_as_booleans_for_io() -> None:
    recipe = load_recipe("recipe: t\nsteps:\n  - io: {spray: on, air: off, gripper: close}\n")
    io = recipe.steps[0].io
    assert io is not None and io.signals() == {"spray": True, "air": False, "gripper": "close"}


def test_non_text_input_is_refused() -> None:
    with pytest.raises(RecipeError, match="recipe text must be str"):
        load_recipe(b"recipe: t\n")  # type: ignore[arg-type]


def _example_poses(path: Path) -> tuple[list[str], Any]:
    """Every MCS/PCS target and NURBS control point of an example, in MCS [m, rad]."""
    import numpy as np
    import yaml

    from agebot_core import Cell, x_to_mcs
    from agebot_core.recipe import NurbsMotion, PoseGoal

    cell = Cell.from_config(yaml.safe_load((RECIPES_DIR.parent / "server" / "bus" /
                                            "cell.yaml").read_text()))
    labels, xs = [], []
    for item in load_recipe_file(path).resolved().flat():
        a = item.action
        for goal in (getattr(a, "via", None), getattr(a, "target", None)):
            if isinstance(goal, PoseGoal):
                x = np.array(goal.X)
                xs.append(x if goal.frame == "MCS" else x_to_mcs(x, cell.frame(goal.frame)))
                labels.append(a.path)
        if isinstance(a, NurbsMotion):
            for c in a.control_points:
                x = np.array([*c, math.pi / 2, 0.0, 0.0, 0.0])
                xs.append(x if a.frame == "MCS" else x_to_mcs(x, cell.frame(a.frame)))
                labels.append(f"{a.path}.control_points")
    return labels, np.array(xs)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_targets_are_reachable_with_elbow_plus_1(path: Path) -> None:
    """A guard for the examples until the pre-flight check exists: X read as the wrist centre
    or as the TCP (tool 120 mm down the platform axis), every pose has an IK solution."""
    import numpy as np

    from agebot_core import DEFAULT_PARAMS, inverse_kinematics_codes, tcp_pose

    labels, x = _example_poses(path)
    tool = np.array(load_recipe_file(path).recipe.tool.si()[:3])  # type: ignore[union-attr]
    wrist_if_tcp = x.copy()
    wrist_if_tcp[:, :3] = x[:, :3] - tcp_pose(x, DEFAULT_PARAMS)[..., :3, :3] @ tool
    for centres in (x, wrist_if_tcp):
        theta, status = inverse_kinematics_codes(centres, DEFAULT_PARAMS, elbow=1)
        bad = [labels[i] for i in np.flatnonzero(status)]
        assert not bad, f"unreachable: {bad}"
        assert np.all(np.sin(theta[:, 2]) >= 0)
