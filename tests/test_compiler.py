"""Recipe compiler: targets to MCS and joints, events, chamber spans, refusals with paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.recipe import validate_recipe
from agebot_core.recipe.compiler import (
    CompiledEvent,
    CompiledMotion,
    CompileError,
    compile_recipe,
    tcp_of,
)
from server.bus.config import load_cell_config, load_robot_config
from server.recipes import example_recipes, load_recipe_file

PARAMS, _ = load_robot_config()
CELL = load_cell_config()
HOME = [600, 0, 60, 30, 63.639, 63.639, 63.639]


def recipe(steps: list[object], **extra: object) -> object:
    data = {"recipe": "t", "tool": {"z": 120},
            "points": {"home": {"frame": "ACS", "joints": HOME}}, "steps": steps}
    data.update(extra)
    return validate_recipe(data)


def refused(r: object, **kw: object) -> CompileError:
    with pytest.raises(CompileError) as info:
        compile_recipe(r, CELL, PARAMS, **kw)  # type: ignore[arg-type]
    return info.value


@pytest.mark.parametrize("name", sorted(example_recipes()))
def test_every_example_compiles_to_one_segment_per_item(name: str) -> None:
    loaded = load_recipe_file(example_recipes()[name])
    compiled = compile_recipe(loaded.recipe, CELL, PARAMS)
    flat = list(loaded.resolved().flat())
    assert len(compiled.items) == len(flat)
    assert [i.path for i in compiled.items] == [f.action.path for f in flat]
    program = compiled.program()
    assert len(program.segments) == len(compiled.items)
    assert compiled.params.tool[2] == pytest.approx(0.12)
    for m in compiled.motions:  # every target on the start's elbow branch, joints consistent
        assert m.target.elbow == 1
        assert np.allclose(forward_kinematics(m.target.joints_array, compiled.params),
                           m.target.x_array, atol=1e-9)


def test_chamber_spans_of_the_degreasing_example() -> None:
    compiled = compile_recipe(load_recipe_file(example_recipes()["degrease-housing"]).recipe,
                              CELL, PARAMS)
    assert [(s.name, s.max_time) for s in compiled.chambers] == [
        ("washing", 120.0), ("rinsing", 60.0), ("drying", 60.0)]
    wash = compiled.chambers[0]
    inside = compiled.items[wash.first: wash.last + 1]
    assert all(i.chamber == "washing" for i in inside)
    assert isinstance(inside[-1], CompiledEvent) and inside[-1].chamber_dwell
    assert compiled.items[wash.first - 1].chamber is None
    durations = [1.0] * len(compiled.items)
    times = compiled.chamber_times(durations)
    assert times == {"washing": float(len(inside)), "rinsing": pytest.approx(
        compiled.chambers[1].last - compiled.chambers[1].first + 1.0),
        "drying": pytest.approx(compiled.chambers[2].last - compiled.chambers[2].first + 1.0)}


def test_a_repeated_chamber_block_is_one_span_per_pass() -> None:
    r = recipe([{"ptp": {"to": "home"}},
                {"repeat": {"times": 2, "steps": [{"chamber": {"name": "washing", "steps": [
                    {"dwell": 1.0}, {"repeat": {"times": 3, "steps": [{"dwell": 0.5}]}}]}}]}}])
    compiled = compile_recipe(r, CELL, PARAMS)
    assert [(s.name, s.first, s.last) for s in compiled.chambers] == [
        ("washing", 1, 4), ("washing", 5, 8)]
    durations = [0.0] + [float(getattr(i, "duration", 0.0)) for i in compiled.items[1:]]
    assert compiled.chamber_times(durations) == {"washing": pytest.approx(5.0)}


def test_pcs_targets_are_tcp_poses_in_the_chamber_frame() -> None:
    r = recipe([{"ptp": {"to": "home"}},
                {"chamber": {"name": "washing", "steps": [
                    {"lin": {"to": {"frame": "PCS", "X": [-100, -150, 50, 90, 0, 0, 0]}}}]}}])
    compiled = compile_recipe(r, CELL, PARAMS)
    lin = compiled.items[1]
    assert isinstance(lin, CompiledMotion) and lin.kind == "lin" and lin.chamber == "washing"
    # washing's PCS origin is the centre of its top opening: (-1300, 900, 1700) mm
    assert np.allclose(tcp_of(lin.target.x_array, compiled.params), [-1.4, 0.75, 1.75])
    # phi = 90 deg: the tool points down, the wrist centre is 120 mm above the TCP
    assert np.allclose(lin.target.x[:3], [-1.4, 0.87, 1.75])
    assert lin.start == compiled.items[0].target  # type: ignore[union-attr]


def test_taught_points_in_acs_mcs_and_pcs() -> None:
    x_wash = [-100.0, 870.0, 0.0, 90.0, 0.0, 0.0, 0.0]  # robot X (wrist centre) in washing PCS
    points = {
        "park": {"frame": "ACS", "pcs": None, "values": HOME, "elbow": 1},
        "over": {"frame": "MCS", "pcs": None, "values": [-1300, 1100, 600, 90, 0, 0, 0],
                 "elbow": 1},
        "dip": {"frame": "PCS", "pcs": "washing", "values": [-100, -30, 0, 90, 0, 0, 0],
                "elbow": None},
        "floating": {"frame": "PCS", "pcs": None, "values": x_wash, "elbow": 1},
    }
    r = recipe([{"ptp": {"to": "park"}}, {"ptp": {"to": "over"}},
                {"chamber": {"name": "washing", "steps": [{"lin": {"to": "dip"}}]}}])
    compiled = compile_recipe(r, CELL, PARAMS, points=points)
    park, over, dip = compiled.motions
    assert np.allclose(park.target.joints_array[[0, 2]], [0.6, math.radians(60)])
    assert np.allclose(over.target.x[:3], [-1.3, 1.1, 0.6])  # taught X is the wrist centre
    assert np.allclose(dip.target.x[:3], [-1.4, 0.87, 1.7])
    bad = recipe([{"chamber": {"name": "washing", "steps": [{"ptp": {"to": "floating"}}]}},
                  {"ptp": {"to": "floating"}}])
    err = refused(bad, points={**points, "floating": {**points["floating"],
                                                      "values": [0, 9000, 0, 90, 0, 0, 0]}})
    assert [e["path"] for e in err.errors] == ["steps[0].chamber.steps[0].ptp.to",
                                               "steps[1].ptp.to"]
    assert "unreachable" in err.errors[0]["message"]
    assert "in PCS without a frame" in err.errors[1]["message"]


def test_unknown_chamber_frame_and_point_are_refused_with_their_paths() -> None:
    r = recipe([{"ptp": {"to": "nowhere"}},
                {"lin": {"to": {"frame": "PCS", "pcs": "pickling", "X": [0, 0, 0, 90, 0, 0, 0]}}},
                {"chamber": {"name": "load", "steps": [{"dwell": 1}]}},
                {"chamber": {"name": "etching", "steps": []}}])
    err = refused(r)
    by_path = {e["path"]: e["message"] for e in err.errors}
    assert "neither a point of the recipe nor a taught point" in by_path["steps[0].ptp.to"]
    assert "pcs = 'pickling' is not a frame of the cell" in by_path["steps[1].lin.to"]
    assert "'load' is a station, not a chamber" in by_path["steps[2].chamber.name"]
    assert "steps[3].chamber.name" not in by_path  # an empty block has nothing to run


def test_unreachable_and_out_of_range_targets_are_refused() -> None:
    r = recipe([{"ptp": {"to": {"frame": "MCS", "X": [-3000, 800, 1700, 90, 0, 0, 0]}}},
                {"ptp": {"to": {"frame": "ACS", "joints": [600, 0, 60, 30, 63.6, 63.6, 300]}}}])
    err = refused(r)
    assert [e["path"] for e in err.errors] == ["steps[0].ptp.to", "steps[1].ptp.to"]
    assert "unreachable" in err.errors[0]["message"]
    assert "l3 = 300.0 mm is outside -100..250 mm" in err.errors[1]["message"]


def test_a_nurbs_must_start_where_the_robot_is() -> None:
    steps: list[object] = [{"ptp": {"to": "home"}}, {"chamber": {"name": "washing", "steps": [
        {"lin": {"to": {"frame": "PCS", "X": [-200, -150, -100, 90, 0, 0, 0]}}},
        {"nurbs": {"degree": 2, "control_points": [[-200, -150, -100], [0, -150, 0],
                                                   [-100, -150, 100]], "end": {"beta": 5}}}]}}]
    compiled = compile_recipe(recipe(steps), CELL, PARAMS)
    nurbs = compiled.items[-1]
    assert isinstance(nurbs, CompiledMotion) and nurbs.kind == "nurbs"
    assert np.allclose(nurbs.control_points[0], tcp_of(nurbs.start.x_array, compiled.params))
    assert nurbs.target.x[5] == pytest.approx(math.radians(5.0))
    assert np.allclose(tcp_of(nurbs.target.x_array, compiled.params), [-1.4, 0.75, 1.8])
    steps[1]["chamber"]["steps"][1]["nurbs"]["control_points"][0] = [-200, -150, -90]  # type: ignore[index]
    err = refused(recipe(steps))
    assert err.errors[0]["path"] == "steps[1].chamber.steps[1].nurbs.control_points[0]"
    assert "10.0 mm from where the robot is" in err.errors[0]["message"]


def test_a_cp_move_keeps_the_elbow_branch() -> None:
    x = np.array([-1.3, 1.0, 1.7, math.pi / 2, 0, 0, 0])
    for elbow in (1, -1):
        inverse_kinematics(x, PARAMS, elbow)  # reachable on both branches
    r = recipe([{"ptp": {"to": {"frame": "MCS", "X": [-1300, 880, 1700, 90, 0, 0, 0]}}},
                {"lin": {"to": {"frame": "MCS", "elbow": -1,
                                "X": [-1300, 880, 1800, 90, 0, 0, 0]}}}])
    compiled = compile_recipe(r, CELL, PARAMS)
    assert compiled.motions[1].target.elbow == 1
    assert [w["path"] for w in compiled.warnings] == ["steps[1].lin.to"]
    assert "keeps its branch" in compiled.warnings[0]["message"]


def test_bad_start_joints_are_refused() -> None:
    err = refused(recipe([{"dwell": 1}]), start_joints=[0.0] * 6)
    assert "start joints" in err.errors[0]["message"]


def test_io_and_wait_become_program_markers() -> None:
    r = recipe([{"io": {"gripper": "close", "air": "on"}},
                {"wait": {"signal": "part_present", "timeout": 5}}, {"dwell": 2.5}])
    compiled = compile_recipe(r, CELL, PARAMS)
    assert compiled.motions == ()
    segs = compiled.program().segments
    assert [type(s).__name__ for s in segs] == ["IoEvent", "IoEvent", "Dwell"]
    assert segs[0].value == "air=on gripper=close"
    assert segs[1].name == "wait" and segs[1].value == "part_present=on timeout=5"
    assert segs[2].duration == 2.5
