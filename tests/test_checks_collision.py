"""Collision model: exact capsule-box distances, the cell's boxes, the DESIGN calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.checks.collision import (
    BODY_NAMES,
    CollisionModel,
    RobotRadii,
    cell_obstacles,
    cell_structures,
    robot_capsules,
    segment_box_distance,
)
from agebot_core.kinematics import inverse_kinematics, inverse_kinematics_codes
from agebot_core.params import DEFAULT_PARAMS
from server.bus.config import load_cell_config

CELL = load_cell_config()
MODEL = CollisionModel.for_cell(CELL, DEFAULT_PARAMS)

coord = st.floats(-1.0, 1.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)


def brute_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    pts = a + t * (b - a)
    excess = np.maximum(np.maximum(lo - pts, pts - hi), 0.0)
    return float(np.sqrt((excess**2).sum(axis=1)).min())


@settings(max_examples=150, deadline=None)
@given(vec, vec, vec, st.tuples(*[st.floats(0.0, 0.8)] * 3))
def test_segment_box_distance_matches_dense_sampling(a: tuple[float, ...], b: tuple[float, ...],
                                                     lo: tuple[float, ...],
                                                     size: tuple[float, ...]) -> None:
    a_, b_, lo_ = np.array(a), np.array(b), np.array(lo)
    hi_ = lo_ + np.array(size)
    got = float(segment_box_distance(a_, b_, lo_, hi_))
    # dense sampling can only over-estimate, by at most half a step of the segment
    ref = brute_distance(a_, b_, lo_, hi_)
    step = float(np.linalg.norm(b_ - a_)) / 20000
    assert got <= ref + 1e-9
    assert got >= ref - step - 1e-9


def test_distance_of_points_and_crossing_segments() -> None:
    lo, hi = np.zeros(3), np.ones(3)
    # a point (degenerate segment) off a corner
    assert segment_box_distance([2.0, 2.0, 2.0], [2.0, 2.0, 2.0], lo, hi) == pytest.approx(
        math.sqrt(3.0))
    # a segment through the box touches it
    assert segment_box_distance([-1.0, 0.5, 0.5], [2.0, 0.5, 0.5], lo, hi) == 0.0
    # parallel to a face at 0.25 from it
    assert segment_box_distance([-1.0, 1.25, 0.5], [2.0, 1.25, 0.5], lo, hi) == pytest.approx(0.25)
    # batched: shapes broadcast
    top = np.zeros((4, 3)) + np.array([0.5, 2.0, 0.5])
    d = segment_box_distance(top, top + np.array([0.0, 1.0, 0.0]), lo, hi)
    assert d.shape == (4,) and np.allclose(d, 1.0)


def test_cell_boxes_are_walls_and_floors_of_open_top_places() -> None:
    boxes = cell_obstacles(CELL)
    assert len(boxes) == 5 * len(CELL.places) + len(cell_structures(CELL))
    near = next(b for b in boxes if b.name == "washing near wall")
    assert near.lo[0] == pytest.approx(-0.72) and near.hi[0] == pytest.approx(-0.70)
    assert near.hi[1] == pytest.approx(0.9)
    floor = next(b for b in boxes if b.name == "drying floor")
    assert floor.lo[1] == pytest.approx(-0.4) and floor.hi[1] == pytest.approx(-0.38)
    # nothing stands above the chamber tops but the barrier plate lying on them
    assert max(b.hi[1] for b in boxes if b.place != "barrier") == pytest.approx(0.9)
    solid = cell_obstacles(CELL, solid_stations=True)
    assert [b.name for b in solid if b.place == "load"] == ["load station"]


def test_barrier_floor_and_belt_are_obstacles_and_the_column_rides_the_belt() -> None:
    names = {b.name: b for b in cell_structures(CELL)}
    far, near = names["barrier (far of the slot)"], names["barrier (near of the slot)"]
    assert (far.hi[0], near.lo[0]) == pytest.approx(CELL.barrier_slot)
    assert far.lo[1] < CELL.barrier_y < far.hi[1]
    assert names["floor"].hi[1] == pytest.approx(-0.4)
    assert {b.place for b in cell_structures(CELL)} == {"barrier", "floor", "belt"}
    # an arm link brought down onto the barrier plate is a contact with it, not with a wall
    seg = np.array([[-0.85, 0.9, 1.7], [-0.75, 0.9, 1.7]])
    d = segment_box_distance(seg[0], seg[1], np.array(near.lo), np.array(near.hi))
    assert d == 0.0
    # the column stands on the belt's carriage: its pairs with the belt are not checked
    home = np.array([0.1, 0.0, math.pi / 2, 0.0, 0.0636, 0.0636, 0.0636])
    clear = MODEL.clearances(home[None])[0]
    column = BODY_NAMES.index("column")
    belt = [k for k, b in enumerate(MODEL.obstacles) if b.place == "belt"]
    assert np.all(np.isinf(clear[column, belt]))
    assert np.all(np.isfinite(np.delete(clear, belt, axis=1)))


def wrist_depth_at_first_contact(x: float) -> tuple[float, str, str]:
    """Lower the wrist centre over the washing chamber (phi = 90 deg) until a body touches."""
    ys = np.arange(0.95, 0.40, -0.005)
    poses = np.array([[x, y, 1.7, math.pi / 2, 0.0, 0.0, 0.0] for y in ys])
    theta, status = inverse_kinematics_codes(poses, DEFAULT_PARAMS, 1)
    assert not status.any()
    clear = MODEL.clearances(theta, poses[:, 4:])
    k = int(np.argmax(clear.min(axis=(1, 2)) < 0))
    assert k > 0, "the first pose must be clear"
    body, box = np.unravel_index(np.argmin(clear[k]), clear[k].shape)
    return 0.9 - float(ys[k]), BODY_NAMES[body], MODEL.obstacles[box].name


def test_wrist_reaches_about_100_mm_below_the_top_before_link_l3_meets_the_barrier() -> None:
    # docs/architecture.md "Default cell": reference parameters, elbow +1, over the chamber's centre
    depth, body, box = wrist_depth_at_first_contact(-1.3)
    assert 0.09 <= depth <= 0.12
    assert body == "link L3 (O2-O3)" and box == "barrier (near of the slot)"


def test_the_barrier_limits_the_depth_more_the_nearer_the_wrist_is_to_the_belt() -> None:
    near, _, _ = wrist_depth_at_first_contact(-1.2)
    far, _, _ = wrist_depth_at_first_contact(-1.6)
    assert near < 0.12 < far


@settings(max_examples=15, deadline=None)
@given(st.floats(-1.7, -1.0), st.floats(0.55, 1.2), st.floats(1.3, 4.4),
       st.floats(-0.2, 0.2), st.floats(-0.2, 0.2))
def test_culled_contacts_agree_with_the_full_clearance_matrix(x: float, y: float, z: float,
                                                             alpha: float, beta: float) -> None:
    poses = np.array([[x, y + 0.01 * k, z + 0.02 * k, math.pi / 2, alpha, beta, 0.0]
                      for k in range(40)])
    theta, status = inverse_kinematics_codes(poses, DEFAULT_PARAMS, 1)
    ok = status == 0
    if not ok.any():
        return
    theta, wrist = theta[ok], poses[ok, 4:]
    full = MODEL.clearances(theta, wrist)
    threshold = 0.05
    contacts = MODEL.contacts(theta, wrist, threshold=threshold, chunk=8)
    expected = {(BODY_NAMES[b], MODEL.obstacles[o].name)
                for b, o in zip(*np.nonzero((full < threshold).any(axis=0)), strict=True)}
    assert {(c.body, c.obstacle.name) for c in contacts} == expected
    for c in contacts:
        b = BODY_NAMES.index(c.body)
        o = MODEL.obstacles.index(c.obstacle)
        assert c.clearance == pytest.approx(float(full[:, b, o].min()), abs=1e-12)
        assert c.samples == int((full[:, b, o] < threshold).sum())


def test_capsules_follow_the_tool() -> None:
    p = DEFAULT_PARAMS.with_tool((0.0, 0.0, 0.12, 0.0, 0.0, 0.0))
    x = np.array([-1.3, 0.87, 1.7, math.pi / 2, 0.0, 0.0, 0.0])
    theta = inverse_kinematics(x, p, 1)
    a, b = robot_capsules(theta[None], p)
    tool = BODY_NAMES.index("tool")
    # phi = 90 deg: the platform's z points down, the TCP hangs 120 mm below the wrist centre
    assert np.allclose(a[0, tool], x[:3], atol=1e-9)
    assert np.allclose(b[0, tool], x[:3] + np.array([0.0, -0.12, 0.0]), atol=1e-9)


def test_bigger_radii_mean_smaller_clearances() -> None:
    x = np.array([[-1.3, 0.8, 1.7, math.pi / 2, 0.0, 0.0, 0.0]])
    theta = inverse_kinematics(x, DEFAULT_PARAMS, 1)
    thin = MODEL.min_clearance(theta, x[:, 4:])
    fat = CollisionModel.for_cell(CELL, DEFAULT_PARAMS, RobotRadii(link3=0.12)).min_clearance(
        theta, x[:, 4:])
    assert fat[0] < thin[0] and thin[0] > 0 > fat[0]
