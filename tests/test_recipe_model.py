"""Recipe model: validation messages, SI resolution, JSON Schema (pure core, no YAML)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from typing import Any

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.recipe import (
    ChamberBlock,
    DwellAction,
    IoAction,
    JointGoal,
    LinMotion,
    NurbsMotion,
    PoseGoal,
    PtpMotion,
    RecipeError,
    RepeatBlock,
    TaughtGoal,
    WaitAction,
    recipe_json_schema,
    resolve_recipe,
    validate_recipe,
)
from server.recipes import SCHEMA_FILE, example_recipes, parse_yaml, schema_text

HOME = [600, 0, 60, 30, 63.639, 63.639, 63.639]


def base(**extra: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "recipe": "t",
        "points": {"home": {"frame": "ACS", "joints": list(HOME)}},
        "steps": [{"ptp": {"to": "home"}}],
    }
    data.update(extra)
    return data


def issues(data: Any) -> list[dict[str, Any]]:
    with pytest.raises(RecipeError) as info:
        validate_recipe(data)
    return [dict(i) for i in info.value.errors]


def one_issue(data: Any) -> dict[str, Any]:
    found = issues(data)
    assert len(found) == 1, found
    return found[0]


def test_minimal_recipe_gets_the_defaults() -> None:
    r = validate_recipe(base())
    assert r.units.length == "mm" and r.units.angle == "deg"
    assert r.defaults.speed == 50.0 and r.defaults.cp_speed == 200.0
    assert r.defaults.blend == 0.0 and r.defaults.elbow == 1
    assert r.tool is None and r.steps[0].kind == "ptp"


def test_issue_example_format_is_accepted() -> None:
    data = {
        "recipe": "degrease-housing",
        "description": "free text",
        "units": {"length": "mm", "angle": "deg"},
        "tool": {"x": 0, "y": 0, "z": 120},
        "defaults": {"speed": "50%", "cp_speed": 200, "blend": 0},
        "points": {
            "above_wash": {"frame": "MCS", "X": [-1300, 1050, 1700, 90, 0, 0, 0]},
            "home": {"frame": "ACS", "joints": HOME},
        },
        "steps": [
            {"ptp": {"to": "above_wash", "speed": "80%"}},
            {"chamber": {"name": "washing", "steps": [
                {"lin": {"to": {"frame": "PCS", "X": [0, -300, 0, 0, 0, 0, 0]}, "speed": 150}},
                {"io": {"spray": True}},
                {"circ": {"via": {"frame": "PCS", "X": [100, -300, 100, 0, 0, 0, 0]},
                          "to": {"frame": "PCS", "X": [0, -300, 200, 0, 0, 0, 0]},
                          "speed": 150}},
                {"nurbs": {"degree": 3, "control_points": [[0, -300, 200], [100, -300, 100],
                                                           [0, -300, 0], [-100, -300, 100]],
                           "weights": [1, 1, 1, 1], "speed": 100}},
                {"dwell": 5.0},
                {"repeat": {"times": 3, "steps": [{"dwell": 1}]}},
                {"io": {"spray": False}},
            ]}},
            {"ptp": {"to": "home"}},
        ],
    }
    r = validate_recipe(data)
    assert [s.kind for s in r.steps] == ["ptp", "chamber", "ptp"]
    assert r.tool is not None and r.tool.si() == (0.0, 0.0, 0.12, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(("speed", "expected"), [("50%", 0.5), ("100 %", 1.0), ("12.5%", 0.125),
                                                 (" .5%", 0.005)])
def test_ptp_speed_percent_is_a_fraction_after_resolution(speed: str, expected: float) -> None:
    r = resolve_recipe(validate_recipe(base(steps=[{"ptp": {"to": "home", "speed": speed}}])))
    step = r.steps[0]
    assert isinstance(step, PtpMotion)
    assert step.speed == pytest.approx(expected)


@pytest.mark.parametrize(("speed", "message"), [
    (80, "must be a percent with a % sign"),
    ("0%", r"must be > 0% and <= 100%"),
    ("150%", r"must be > 0% and <= 100%"),
    ("fast", "must be a percent of the axis maximum"),
    (True, "must be a percent"),
])
def test_bad_ptp_speed_is_refused(speed: Any, message: str) -> None:
    found = one_issue(base(steps=[{"ptp": {"to": "home", "speed": speed}}]))
    assert found["path"] == "steps[0].ptp.speed"
    assert message in found["message"]


@pytest.mark.parametrize("speed", [-5, 0, 1000.5, 1e9, "150", "50%", True])
def test_bad_cp_speed_is_refused(speed: Any) -> None:
    found = one_issue(base(steps=[{"lin": {"to": "home", "speed": speed}}]))
    assert found["path"] == "steps[0].lin.speed"
    assert found["value"] is not None


def test_cp_speed_message_names_path_value_and_limit() -> None:
    with pytest.raises(RecipeError, match=r"steps\[0\]\.lin\.speed = -5: must be > 0 and <= "
                       r"1000 mm/s"):
        validate_recipe(base(steps=[{"lin": {"to": "home", "speed": -5}}]))


@settings(max_examples=60, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_cp_speed_range_is_exactly_0_to_1000(speed: float) -> None:
    data = base(steps=[{"lin": {"to": "home", "speed": speed}}])
    if math.isfinite(speed) and 0 < speed <= 1000:
        r = resolve_recipe(validate_recipe(data))
        step = r.steps[0]
        assert isinstance(step, LinMotion) and step.speed == pytest.approx(speed / 1000)
    else:
        assert one_issue(data)["path"] == "steps[0].lin.speed"


@settings(max_examples=40, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_blend_and_dwell_ranges(value: float) -> None:
    blend = base(steps=[{"lin": {"to": "home", "blend": value}}])
    dwell = base(steps=[{"dwell": value}])
    for data, path, ok in ((blend, "steps[0].lin.blend", 0 <= value <= 500),
                           (dwell, "steps[0].dwell", 0 <= value <= 3600)):
        if ok:
            validate_recipe(data)
        else:
            assert one_issue(data)["path"] == path


def test_unknown_key_suggests_the_close_one() -> None:
    found = one_issue(base(steps=[{"lin": {"to": "home", "sped": 100}}]))
    assert found["path"] == "steps[0].lin.sped"
    assert found["message"].startswith("unknown key (did you mean speed?)")


def test_unknown_key_suggestion_ignores_case() -> None:
    found = one_issue(base(steps=[{"lin": {"to": {"frame": "MCS", "x": [0] * 7}}}]))
    assert found["path"] == "steps[0].lin.to.x"
    assert "did you mean X?" in found["message"]


@pytest.mark.parametrize("where", ["top", "units", "tool", "defaults", "point", "chamber"])
def test_unknown_keys_are_refused_everywhere(where: str) -> None:
    data = base()
    if where == "top":
        data["colour"] = "red"
    elif where == "units":
        data["units"] = {"length": "mm", "angle": "deg", "time": "s"}
    elif where == "tool":
        data["tool"] = {"z": 120, "w": 1}
    elif where == "defaults":
        data["defaults"] = {"acc": 1}
    elif where == "point":
        data["points"]["home"]["X"] = [0] * 7
    else:
        data["steps"] = [{"chamber": {"name": "washing", "steps": [], "door": "open"}}]
    assert "unknown key" in one_issue(data)["message"]


def test_null_values_are_refused() -> None:
    found = one_issue(base(steps=[{"ptp": {"to": "home", "speed": None}}]))
    assert found["path"] == "steps[0].ptp.speed"
    assert "has no value" in found["message"]


@pytest.mark.parametrize("units", [{"length": "m"}, {"angle": "rad"}, {"length": "inch",
                                                                       "angle": "deg"}])
def test_units_other_than_mm_deg_are_refused(units: dict[str, str]) -> None:
    found = one_issue(base(units=units))
    assert found["path"].startswith("units.")
    assert "must be 'mm'" in found["message"] or "must be 'deg'" in found["message"]


@pytest.mark.parametrize("name", ["Degrease", "with space", "", "x" * 65, "tab\t", "ü", "t\n"])
def test_recipe_names_are_lowercase_slugs(name: str) -> None:
    found = one_issue(base(recipe=name))
    assert found["path"] == "recipe" and "must be a recipe name" in found["message"]


def test_io_name_lists_match_the_model() -> None:
    from typing import get_args

    from agebot_core.recipe import IO_INPUTS, IO_OUTPUTS, Io, Wait

    assert tuple(Io.model_fields) == IO_OUTPUTS
    assert get_args(Wait.model_fields["signal"].annotation) == IO_INPUTS


def test_target_forms() -> None:
    data = base(steps=[
        {"ptp": {"to": {"frame": "ACS", "joints": HOME}}},
        {"lin": {"to": {"frame": "MCS", "X": [-1300, 1050, 1700, 90, 5, -5, 10], "elbow": -1}}},
        {"lin": {"to": {"frame": "PCS", "pcs": "washing", "X": [0, -150, 0, 90, 0, 0, 0]}}},
        {"ptp": {"to": "taught_in_store"}},
    ])
    r = resolve_recipe(validate_recipe(data))
    a, b, c, d = r.steps
    assert isinstance(a, PtpMotion) and isinstance(a.target, JointGoal)
    assert a.target.joints[0] == pytest.approx(0.6)
    assert a.target.joints[2] == pytest.approx(math.radians(60))
    assert isinstance(b, LinMotion) and isinstance(b.target, PoseGoal)
    assert b.target.frame == "MCS" and b.target.elbow == -1
    assert b.target.X[:3] == pytest.approx((-1.3, 1.05, 1.7))
    assert b.target.X[3:] == pytest.approx(tuple(math.radians(v) for v in (90, 5, -5, 10)))
    assert isinstance(c, LinMotion) and isinstance(c.target, PoseGoal)
    assert c.target.frame == "washing" and c.target.elbow == 1
    assert isinstance(d, PtpMotion) and d.target == TaughtGoal("taught_in_store", None, 1)
    assert r.taught_points() == ("taught_in_store",)


@pytest.mark.parametrize(("target", "path", "message"), [
    (42, "steps[0].ptp.to", "must be a point name, {frame: ACS"),
    ([1, 2], "steps[0].ptp.to", "must be a point name"),
    ({"frame": "XYZ", "X": [0] * 7}, "steps[0].ptp.to.frame", "must be 'MCS' or 'PCS'"),
    ({"frame": "ACS", "joints": [0] * 6}, "steps[0].ptp.to.joints",
     r"must have 7 values [d1, th1, th2, th3, l1, l2, l3], got 6"),
    ({"frame": "MCS", "X": [0] * 8}, "steps[0].ptp.to.X", "got 8"),
    ({"frame": "MCS", "X": [0, 0, 0, 400, 0, 0, 0]}, "steps[0].ptp.to.X[3]",
     "phi must be within -360..360 deg"),
    ({"frame": "ACS", "joints": [1e6, 0, 0, 0, 0, 0, 0]}, "steps[0].ptp.to.joints[0]",
     "d1 must be within -100000..100000 mm"),
    ({"frame": "MCS", "pcs": "washing", "X": [0] * 7}, "steps[0].ptp.to.pcs",
     "pcs is only for frame PCS"),
    ({"frame": "MCS", "X": [0] * 7, "elbow": 0}, "steps[0].ptp.to.elbow", "must be 1 or -1"),
    ({"frame": "MCS", "X": [0] * 7, "elbow": True}, "steps[0].ptp.to.elbow", "must be 1 or -1"),
    ({"frame": "MCS", "X": [0, 0, float("nan"), 0, 0, 0, 0]}, "steps[0].ptp.to.X[2]",
     "finite"),
    ({"frame": "MCS", "X": [0, 0, "1", 0, 0, 0, 0]}, "steps[0].ptp.to.X[2]", "must be a number"),
    ("bad name!", "steps[0].ptp.to", "must be a point name"),
])
def test_bad_targets(target: Any, path: str, message: str) -> None:
    found = issues(base(steps=[{"ptp": {"to": target}}]))
    assert any(f["path"] == path and message in f["message"] for f in found), found


def test_pcs_target_needs_a_frame_outside_chambers() -> None:
    pcs = {"frame": "PCS", "X": [0, -150, 0, 90, 0, 0, 0]}
    found = one_issue(base(steps=[{"lin": {"to": pcs}}]))
    assert found["path"] == "steps[0].lin.to.frame"
    assert "frame PCS needs a PCS frame" in found["message"]
    # inside a chamber, with defaults.pcs, or with pcs it is fine
    validate_recipe(base(steps=[{"chamber": {"name": "washing", "steps": [{"lin": {"to": pcs}}]}}]))
    r = resolve_recipe(validate_recipe(base(defaults={"pcs": "rinsing"},
                                            steps=[{"lin": {"to": pcs}}])))
    step = r.steps[0]
    assert isinstance(step, LinMotion) and isinstance(step.target, PoseGoal)
    assert step.target.frame == "rinsing"


def test_floating_pcs_point_takes_the_frame_where_it_is_used() -> None:
    points = {"dip": {"frame": "PCS", "X": [0, -150, 0, 90, 0, 0, 0]}}
    steps = [{"chamber": {"name": "washing", "steps": [{"lin": {"to": "dip"}}]}},
             {"chamber": {"name": "drying", "steps": [{"lin": {"to": "dip"}}]}}]
    r = resolve_recipe(validate_recipe(base(points=points, steps=steps)))
    frames = []
    for block in r.steps:
        assert isinstance(block, ChamberBlock)
        step = block.steps[0]
        assert isinstance(step, LinMotion) and isinstance(step.target, PoseGoal)
        assert step.target.point == "dip"
        frames.append(step.target.frame)
    assert frames == ["washing", "drying"]
    found = one_issue(base(points=points, steps=[{"lin": {"to": "dip"}}]))
    assert found["path"] == "steps[0].lin.to"
    assert "point dip is in PCS without pcs" in found["message"]


def test_chambers_do_not_nest() -> None:
    inner = {"chamber": {"name": "rinsing", "steps": [{"dwell": 1}]}}
    data = base(steps=[{"chamber": {"name": "washing", "steps": [
        {"repeat": {"times": 2, "steps": [{"dwell": 1}, inner]}}]}}])
    found = one_issue(data)
    assert found["path"] == "steps[0].chamber.steps[0].repeat.steps[1].chamber"
    assert found["message"] == "chambers do not nest: this one is inside chamber washing"


def test_chamber_dwell_must_fit_max_time() -> None:
    data = base(steps=[{"chamber": {"name": "drying", "dwell": 50, "max_time": 10}}])
    found = one_issue(data)
    assert found["path"] == "steps[0].chamber.dwell"
    assert found["message"] == "dwell = 50 s is longer than max_time = 10 s"


@pytest.mark.parametrize(("step", "path", "message"), [
    ({}, "steps[0]", "got none"),
    ({"ptp": {"to": "home"}, "dwell": 1}, "steps[0]", "got ptp, dwell"),
    ({"comment": "only a comment"}, "steps[0]", "got none"),
    ({"jump": {}}, "steps[0].jump", "unknown key; expected one of: ptp, lin"),
    ({"repeat": {"times": 0, "steps": [{"dwell": 1}]}}, "steps[0].repeat.times", "1..1000"),
    ({"repeat": {"times": 1001, "steps": [{"dwell": 1}]}}, "steps[0].repeat.times", "1..1000"),
    ({"repeat": {"times": 2.5, "steps": [{"dwell": 1}]}}, "steps[0].repeat.times",
     "whole number"),
    ({"repeat": {"times": 2, "steps": []}}, "steps[0].repeat.steps", "at least 1 item"),
    ({"io": {}}, "steps[0].io", "sets no output"),
    ({"io": {"spray": "maybe"}}, "steps[0].io.spray", "must be on or off"),
    ({"io": {"gripper": "on"}}, "steps[0].io.gripper", "must be 'open' or 'close'"),
    ({"io": {"laser": True}}, "steps[0].io.laser", "unknown key"),
    ({"wait": {"signal": "door"}}, "steps[0].wait.signal", "must be 'part_present'"),
    ({"wait": {"signal": "part_present", "timeout": 0}}, "steps[0].wait.timeout", "> 0"),
    ({"dwell": 3601}, "steps[0].dwell", "must be >= 0 and <= 3600 s"),
    ({"dwell": -1}, "steps[0].dwell", "must be >= 0 and <= 3600 s"),
    ({"dwell": "5 s"}, "steps[0].dwell", "must be a number, not text"),
])
def test_bad_steps(step: dict[str, Any], path: str, message: str) -> None:
    found = issues(base(steps=[step]))
    assert any(f["path"] == path and message in f["message"] for f in found), found


def _nurbs(**kw: Any) -> dict[str, Any]:
    body: dict[str, Any] = {"control_points": [[0, 0, 0], [100, 0, 0], [100, 100, 0],
                                               [0, 100, 0], [0, 200, 0]]}
    body.update(kw)
    return base(steps=[{"nurbs": body}])


@pytest.mark.parametrize(("kw", "path", "message"), [
    ({"degree": 0}, "steps[0].nurbs.degree", "must be 1..7"),
    ({"degree": 8}, "steps[0].nurbs.degree", "must be 1..7"),
    ({"degree": 5}, "steps[0].nurbs.control_points", "a degree 5 NURBS needs at least 6"),
    ({"weights": [1, 1, 1, 1]}, "steps[0].nurbs.weights", "one weight per control point (5)"),
    ({"weights": [1, 1, -1, 1, 1]}, "steps[0].nurbs.weights[2]", "must be > 0"),
    ({"weights": [1, 1, 0, 1, 1]}, "steps[0].nurbs.weights[2]", "must be > 0"),
    ({"knots": [0, 0, 0, 0, 1, 1, 1, 1]}, "steps[0].nurbs.knots",
     "needs n_control + degree + 1 = 5 + 3 + 1 = 9 knots, got 8"),
    ({"knots": [0, 0, 0, 0, 0.6, 0.5, 1, 1, 1]}, "steps[0].nurbs.knots[5]",
     "knots must be non-decreasing: knots[5] = 0.5 is below knots[4] = 0.6"),
    ({"knots": [0, 0, 0, 0, 0, 0, 0, 0, 0]}, "steps[0].nurbs.knots", "is empty"),
    ({"degree": 1, "knots": [0, 0, 0.5, 0.5, 0.7, 1, 1]}, "steps[0].nurbs.knots[2]",
     "inner knot 0.5 repeats 2 times; at most degree (1)"),
    ({"knots": [0, 0, 0, 0, 0, 1, 1, 1, 1]}, "steps[0].nurbs.knots[0]",
     "knot 0 repeats 5 times; at most degree + 1 (4)"),
    ({"control_points": [[0, 0]] * 5}, "steps[0].nurbs.control_points[0]", "must have 3 values"),
    ({"control_points": [[0, 0, 0]]}, "steps[0].nurbs.control_points", "at least 2 items"),
    ({"frame": "ACS"}, "steps[0].nurbs.frame", "must be 'MCS' or 'PCS'"),
    ({"frame": "MCS", "pcs": "washing"}, "steps[0].nurbs.pcs", "pcs is only for frame PCS"),
    ({"frame": "PCS"}, "steps[0].nurbs.frame", "frame PCS needs a PCS frame"),
    ({"end": {"psi": 3}}, "steps[0].nurbs.end.psi", "unknown key"),
])
def test_bad_nurbs(kw: dict[str, Any], path: str, message: str) -> None:
    found = issues(_nurbs(**kw))
    assert any(f["path"] == path and message in f["message"] for f in found), found


def test_nurbs_default_knots_are_clamped_uniform() -> None:
    r = resolve_recipe(validate_recipe(_nurbs(end={"beta": 10}, speed=100)))
    step = r.steps[0]
    assert isinstance(step, NurbsMotion)
    assert step.knots == pytest.approx((0, 0, 0, 0, 0.5, 1, 1, 1, 1))
    assert step.weights == (1.0,) * 5 and step.frame == "MCS" and step.speed == 0.1
    assert step.control_points[2] == pytest.approx((0.1, 0.1, 0.0))
    assert step.end[0] is None and step.end[2] == pytest.approx(math.radians(10))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 12), p=st.integers(1, 7), data=st.data())
def test_nurbs_knot_count_rule(n: int, p: int, data: st.DataObject) -> None:
    count = data.draw(st.integers(0, n + p + 4))
    knots = [min(1.0, max(0.0, (i - p) / max(1, n - p))) for i in range(count)]
    recipe = base(steps=[{"nurbs": {"degree": p, "control_points": [[i, 0, 0] for i in range(n)],
                                    "knots": knots}}])
    if n >= p + 1 and count == n + p + 1:
        validate_recipe(recipe)
    else:
        found = one_issue(recipe)
        assert found["path"].startswith("steps[0].nurbs.")


def test_repeat_expansion_is_capped() -> None:
    inner = {"repeat": {"times": 1000, "steps": [{"dwell": 0}]}}
    found = one_issue(base(steps=[{"repeat": {"times": 1000, "steps": [inner]}}]))
    assert found["path"] == "steps" and "expands to more than 100000 steps" in found["message"]


def test_resolution_of_chambers_repeats_io_and_wait() -> None:
    data = base(defaults={"speed": "40%", "cp_speed": 250, "blend": 5},
                steps=[{"chamber": {"name": "washing", "dwell": 2, "max_time": 60, "steps": [
                    {"io": {"spray": "on", "gripper": "close"}},
                    {"wait": {"signal": "chamber_ready"}},
                    {"repeat": {"times": 3, "steps": [
                        {"lin": {"to": {"frame": "PCS", "X": [0, -150, 0, 90, 0, 0, 0]}}},
                        {"dwell": 0.5}]}},
                ]}}, {"ptp": {"to": "home"}}])
    r = resolve_recipe(validate_recipe(data))
    block = r.steps[0]
    assert isinstance(block, ChamberBlock)
    assert (block.name, block.dwell, block.max_time) == ("washing", 2.0, 60.0)
    io, wait, rep = block.steps
    assert isinstance(io, IoAction) and io.signals == (("spray", True), ("gripper", "close"))
    assert io.chamber == "washing" and io.path == "steps[0].chamber.steps[0]"
    assert isinstance(wait, WaitAction) and wait.state is True and wait.timeout == 60.0
    assert isinstance(rep, RepeatBlock) and rep.times == 3
    lin = rep.steps[0]
    assert isinstance(lin, LinMotion)
    assert lin.path == "steps[0].chamber.steps[2].repeat.steps[0]"
    assert (lin.speed, lin.blend) == (pytest.approx(0.25), pytest.approx(0.005))
    ptp = r.steps[1]
    assert isinstance(ptp, PtpMotion) and ptp.speed == pytest.approx(0.4)
    flat = list(r.flat())
    assert len(flat) == 2 + 3 * 2 + 1 + 1
    assert [f.iteration for f in flat[2:8]] == [(0,), (0,), (1,), (1,), (2,), (2,)]
    soak = flat[8]
    assert soak.chamber_dwell and isinstance(soak.action, DwellAction)
    assert soak.action.duration == 2.0 and soak.chamber == "washing"
    assert flat[9].chamber is None
    assert r.frames() == ("washing",)


def test_model_dump_validates_back_to_the_same_recipe() -> None:
    for path in example_recipes().values():
        recipe = validate_recipe(parse_yaml(path.read_text(), str(path)))
        again = validate_recipe(json.loads(json.dumps(recipe.model_dump(mode="json",
                                                                         exclude_none=True))))
        assert again == recipe


def test_errors_without_text_have_no_position() -> None:
    found = one_issue(base(recipe="Bad"))
    assert found["line"] is None and found["column"] is None and found["value"] == "'Bad'"


def test_the_top_level_must_be_a_mapping() -> None:
    for data in ([1, 2], "text", 3, None):
        assert one_issue(data)["message"] == "must be a mapping"


def test_validation_does_not_modify_its_input() -> None:
    data = base(steps=[{"chamber": {"name": "washing", "steps": [{"dwell": 1}]}}])
    before = copy.deepcopy(data)
    validate_recipe(data)
    assert data == before


# --------------------------------------------------------------------------- JSON Schema

def test_schema_file_equals_the_model_export() -> None:
    assert SCHEMA_FILE.read_text(encoding="utf-8") == schema_text(), (
        "recipes/schema.json is stale: run python -m server.recipes.schema")


def test_schema_check_entry_point_passes() -> None:
    result = subprocess.run([sys.executable, "-m", "server.recipes.schema", "--check"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_examples_validate_against_the_json_schema() -> None:
    validator = jsonschema.Draft202012Validator(recipe_json_schema())
    for path in example_recipes().values():
        data = parse_yaml(path.read_text(), str(path))
        errors = list(validator.iter_errors(data))
        assert not errors, f"{path}: {errors[0].message}"


@pytest.mark.parametrize(("mutate", "fragment"), [
    (lambda d: d["steps"][0]["ptp"].update(speed="fast"), "does not match"),
    (lambda d: d["steps"][0]["ptp"].update(sped="50%"), "Additional properties"),
    (lambda d: d["steps"].append({"ptp": {"to": "home"}, "dwell": 1}), "valid under each"),
    (lambda d: d["steps"].append({"lin": {"to": "home", "speed": 2000}}), "maximum"),
    (lambda d: d.update(units={"length": "inch"}), "'mm' was expected"),
])
def test_json_schema_catches_what_an_editor_should_flag(mutate: Any, fragment: str) -> None:
    data = base()
    jsonschema.validate(data, recipe_json_schema())
    mutate(data)
    errors = list(jsonschema.Draft202012Validator(recipe_json_schema()).iter_errors(data))
    assert errors
    text = " ".join(e.message for e in errors) + " ".join(
        c.message for e in errors for c in (e.context or []))
    assert fragment in text


def test_core_recipe_package_stays_pure() -> None:
    code = ("import sys, agebot_core.recipe; bad = [m for m in ('yaml', 'zenoh', 'viser', "
            "'sqlite3', 'server') if m in sys.modules]; print(bad); assert not bad")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
