"""Kinematics of chapter II: round trips, Jacobians, observer, bad input."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core import KinematicsError, KinStatus
from agebot_core.kinematics import (
    PMObserver,
    check_joint_limits,
    elbow_of,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_codes,
    pm_forward,
    pm_forward_codes,
    pm_inverse,
    pm_inverse_jacobian,
    sm_forward,
    sm_inverse,
    sm_jacobian,
    tcp_pose,
    x_from_tcp_pose,
)
from agebot_core.params import DEFAULT_PARAMS, RobotParams

P = DEFAULT_PARAMS
wrist_angle = st.floats(-0.35, 0.35)


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.arctan2(np.sin(a - b), np.cos(a - b)))


def assert_x_close(x1: np.ndarray, x2: np.ndarray, tol: float) -> None:
    assert np.max(np.abs(x1[..., :3] - x2[..., :3])) < tol
    assert np.max(angle_diff(x1[..., 3:], x2[..., 3:])) < tol


@st.composite
def joint_vectors(draw: st.DrawFn, elbow: int) -> np.ndarray:
    """Joints in range on the given elbow branch, with a reachable wrist."""
    d1 = draw(st.floats(0.0, 6.0))
    th1 = draw(st.floats(-2.5, 2.5))
    th2 = elbow * draw(st.floats(0.05, 2.5))
    th3 = draw(st.floats(-2.5, 2.5))
    wrist = [draw(wrist_angle) for _ in range(3)]
    lengths = pm_inverse(wrist)
    return np.array([d1, th1, th2, th3, *lengths])


@pytest.mark.parametrize("elbow", [1, -1])
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fk_ik_round_trip_both_elbows(elbow: int, data: st.DataObject) -> None:
    theta = data.draw(joint_vectors(elbow))
    x = forward_kinematics(theta)
    assert elbow_of(theta) == elbow
    theta2 = inverse_kinematics(x, elbow=elbow)
    assert np.max(angle_diff(theta2[1:4], theta[1:4])) < 1e-9
    assert np.max(np.abs(theta2[[0, 4, 5, 6]] - theta[[0, 4, 5, 6]])) < 1e-9
    assert_x_close(forward_kinematics(theta2), x, 1e-9)


def test_batch_matches_single() -> None:
    rng = np.random.default_rng(1)
    thetas = np.column_stack([rng.uniform(0, 6, 50), rng.uniform(-1, 1, 50),
                              rng.uniform(0.2, 2, 50), rng.uniform(-1, 1, 50),
                              pm_inverse(rng.uniform(-0.3, 0.3, (50, 3)))])
    xs = forward_kinematics(thetas)
    assert xs.shape == (50, 7)
    for k in range(0, 50, 7):
        np.testing.assert_allclose(xs[k], forward_kinematics(thetas[k]), atol=1e-12)
    back = inverse_kinematics(xs)
    np.testing.assert_allclose(back, inverse_kinematics(xs.reshape(5, 10, 7)).reshape(50, 7))
    assert_x_close(forward_kinematics(back), xs, 1e-9)


@settings(max_examples=300, deadline=None)
@given(st.lists(wrist_angle, min_size=3, max_size=3))
def test_pm_forward_inverts_pm_inverse(x: list[float]) -> None:
    lengths = pm_inverse(x)
    result = pm_forward_codes(lengths)
    assert result.status == 0
    assert result.residual <= 1e-12
    np.testing.assert_allclose(pm_forward(lengths), x, atol=1e-10, rtol=0)


@settings(max_examples=200, deadline=None)
@given(st.lists(wrist_angle, min_size=3, max_size=3))
def test_pm_inverse_jacobian_matches_central_differences(x: list[float]) -> None:
    eps = 1e-6
    xa = np.array(x)
    numeric = np.column_stack([(pm_inverse(xa + eps * e) - pm_inverse(xa - eps * e)) / (2 * eps)
                               for e in np.eye(3)])
    np.testing.assert_allclose(pm_inverse_jacobian(xa), numeric, atol=1e-6, rtol=0)


def test_sm_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        th = np.array([rng.uniform(0, 6), *rng.uniform(-2, 2, 3)])
        eps = 1e-6
        numeric = np.column_stack([(sm_forward(th + eps * e)[0] - sm_forward(th - eps * e)[0])
                                   / (2 * eps) for e in np.eye(4)])
        np.testing.assert_allclose(sm_jacobian(th), numeric, atol=1e-8)


def test_home_lengths_match_the_reference_robot() -> None:  # kinematics note 10
    np.testing.assert_allclose(pm_inverse([0.0, 0.0, 0.0]), [0.063639] * 3, atol=5e-7)


def test_general_psi_keeps_round_trip() -> None:
    p = RobotParams(psi=math.radians(-40.0))
    x = np.array([0.1, -0.2, 0.15])
    np.testing.assert_allclose(pm_forward(pm_inverse(x, p), p), x, atol=1e-10)
    assert not np.allclose(pm_inverse(x, p), pm_inverse(x))


def test_sm_forward_matches_homogeneous_transform_product() -> None:
    """Eq. (5) equals the product of eq. (4) (docs/kinematics.md, notes 1 and 8)."""
    th = np.array([1.2, 0.3, 0.9, -0.4])
    x_s, t = sm_forward(th)

    def link(theta: float, length: float) -> np.ndarray:
        c, s = math.cos(theta), math.sin(theta)
        return np.array([[c, -s, 0, length * c], [s, c, 0, length * s], [0, 0, 1, 0],
                         [0, 0, 0, 1]])

    t1 = np.array([[0, -1, 0, 0], [1, 0, 0, P.L1], [0, 0, 1, th[0]], [0, 0, 0, 1]])
    te = np.array([[1, 0, 0, 0], [0, 0, 1, P.L5], [0, -1, 0, 0], [0, 0, 0, 1]])
    product = t1 @ link(th[1], P.L2) @ link(th[2], P.L3) @ link(th[3], P.L4) @ te
    np.testing.assert_allclose(t, product, atol=1e-12)
    np.testing.assert_allclose(x_s[:3], product[:3, 3], atol=1e-12)
    np.testing.assert_allclose(sm_inverse(x_s, elbow=1), th, atol=1e-12)


def test_observer_converges_from_offset_and_tracks_moving_wrist() -> None:
    dt = 0.0005
    obs = PMObserver(P, x0=(0.1, -0.1, 0.1), dt=dt)
    errors = []
    for k in range(4000):
        t = k * dt
        x = np.array([0.3 * math.sin(2.0 * t), 0.2 * math.sin(3.0 * t), 0.3 * math.cos(1.5 * t)])
        xd = np.array([0.6 * math.cos(2.0 * t), 0.6 * math.cos(3.0 * t), -0.45 * math.sin(1.5 * t)])
        lengths = pm_inverse(x)
        rates = pm_inverse_jacobian(x) @ xd
        est = obs.update(tuple(lengths), tuple(rates))
        errors.append(np.max(np.abs(np.array(est) - x)))
    assert errors[0] > 1e-3
    assert max(errors[10:]) < 1e-8


def test_tcp_pose_round_trip_with_tool() -> None:
    p = P.with_tool((0.0, 0.0, 0.12, 0.0, 0.1, 0.0))
    x = np.array([-1.2, 0.8, 2.0, 1.5, 0.1, -0.2, 0.25])
    pose = tcp_pose(x, p)
    assert pose.shape == (4, 4)
    np.testing.assert_allclose(x_from_tcp_pose(pose, x[3], p), x, atol=1e-12)
    # phi = 90 deg, wrist at home: the platform z axis points down (-y of MCS)
    down = tcp_pose(np.array([-1.2, 0.8, 2.0, math.pi / 2, 0, 0, 0]), p.with_tool((0,) * 6))
    np.testing.assert_allclose(down[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)


# --- bad input -------------------------------------------------------------------------------

def test_nan_is_refused_with_field() -> None:
    with pytest.raises(KinematicsError, match=r"X\[3\] = nan is not a finite number"):
        inverse_kinematics([0.0, 1.0, 1.0, math.nan, 0, 0, 0])
    theta, status = inverse_kinematics_codes([0.0, 1.0, 1.0, math.nan, 0, 0, 0])
    assert status == KinStatus.INVALID and np.all(np.isfinite(theta))


def test_wrong_shape_is_refused() -> None:
    with pytest.raises(KinematicsError, match=r"shape \(6,\), expected \(\.\.\., 7\)"):
        inverse_kinematics([0.0] * 6)
    with pytest.raises(KinematicsError, match="expected"):
        forward_kinematics(np.zeros((2, 3)))


def test_unreachable_pose_says_unreachable() -> None:
    far = [-3.0, 0.5, 1.0, 1.57, 0, 0, 0]
    with pytest.raises(KinematicsError, match="unreachable") as info:
        inverse_kinematics(far)
    assert info.value.status == KinStatus.UNREACHABLE_SM
    assert "-3000" in str(info.value)
    _, status = inverse_kinematics_codes(np.array([far, far]))
    assert np.all(status == KinStatus.UNREACHABLE_SM)


# With the reference parameters |bd_xy| <= (a1 + a2) / sqrt(3) < l: eq. (16) always closes and
# only the strokes limit the wrist. A shorter link shows the unreachable and singular cases.
SHORT_LINK = RobotParams(l=0.2)
WIDE_STROKES = replace(SHORT_LINK, axes=SHORT_LINK.axes[:4] + tuple(
    replace(a, min_position=-1.0, max_position=1.0) for a in SHORT_LINK.axes[4:]))


def test_unreachable_wrist_says_unreachable_never_nan() -> None:
    with pytest.raises(KinematicsError, match="unreachable: link") as info:
        pm_inverse([0.0, 0.0, -1.2], SHORT_LINK)
    assert info.value.status == KinStatus.UNREACHABLE_PM
    theta, status = inverse_kinematics_codes(np.array([[-1.2, 0.8, 2.0, 1.5, 0, 0, -1.2]]),
                                             SHORT_LINK)
    assert status[0] == KinStatus.UNREACHABLE_PM and np.all(np.isfinite(theta))
    with pytest.raises(KinematicsError, match="unreachable"):
        inverse_kinematics([-1.2, 0.8, 2.0, 1.5, 0, 0, -1.2], SHORT_LINK)


def test_singular_wrist_is_refused() -> None:
    gammas = np.linspace(0.0, -1.2, 24001)
    poses = np.column_stack([np.full((24001, 6), [-1.2, 0.8, 2.0, 1.5, 0.0, 0.0]), gammas])
    _, status = inverse_kinematics_codes(poses, WIDE_STROKES)
    first_bad = int(np.argmax(status != 0))
    assert first_bad > 0
    assert status[first_bad] == KinStatus.SINGULAR_PM
    with pytest.raises(KinematicsError, match="near-singular: link") as info:
        pm_inverse([0.0, 0.0, gammas[first_bad]], SHORT_LINK)
    assert info.value.status == KinStatus.SINGULAR_PM


def test_stroke_out_of_range_is_a_joint_limit() -> None:
    with pytest.raises(KinematicsError, match=r"l\d = -?\d+\.\d mm is outside -100\.\.250 mm"):
        inverse_kinematics([-1.2, 0.8, 2.0, 1.5, 0.0, 0.0, -0.5], SHORT_LINK)


def test_joint_limit_message_names_axis_value_and_range() -> None:
    theta = np.array([1.0, 0.2, math.radians(171.0), 0.1, 0.06, 0.06, 0.06])
    with pytest.raises(KinematicsError, match=r"th2 = 171\.0 deg is outside -150\.\.150 deg"):
        check_joint_limits(theta)
    x = forward_kinematics(theta)
    with pytest.raises(KinematicsError, match=r"th2 = 171\.0 deg is outside") as info:
        inverse_kinematics(x, elbow=1)
    assert info.value.status == KinStatus.JOINT_LIMIT
    np.testing.assert_allclose(inverse_kinematics(x, elbow=1, check_limits=False), theta,
                               atol=1e-9)
    with pytest.raises(KinematicsError, match=r"d1 = 6500\.0 mm is outside 0\.\.6000 mm"):
        check_joint_limits([6.5, 0, 0.5, 0, 0.06, 0.06, 0.06])


def test_bad_elbow_is_refused() -> None:
    with pytest.raises(KinematicsError, match="elbow = 0 must be"):
        inverse_kinematics([-1.2, 0.8, 2.0, 1.5, 0, 0, 0], elbow=0)


def test_pm_forward_reports_impossible_lengths() -> None:
    with pytest.raises(KinematicsError, match="PM forward kinematics failed"):
        pm_forward([0.3, -0.1, 0.3])
    assert pm_forward_codes([0.3, -0.1, 0.3]).status != 0


def _ik_by_formulas(x: list[float], p: RobotParams, elbow: int) -> tuple[list[float], int]:
    """The single-pose IK composed from the shared xp formulas (the reference)."""
    from agebot_core.kinematics._xp import SCALAR
    from agebot_core.kinematics.pm import pm_inverse_xp, pm_status_xp
    from agebot_core.kinematics.sm import sm_inverse_xp

    d1, t1, t2, t3, c2 = sm_inverse_xp(x[0], x[1], x[2], x[3], p, elbow, SCALAR)
    if c2 > 1.0 or c2 < -1.0:
        return [0.0] * 7, int(KinStatus.UNREACHABLE_SM)
    lengths, margins, discs, _ = pm_inverse_xp(x[4], x[5], x[6], p, SCALAR)
    status = int(pm_status_xp(margins, discs, p, SCALAR))
    if status:
        return [0.0] * 7, status
    theta = [d1, t1, t2, t3, *lengths]
    bad = any(v < lo - 1e-12 or v > hi + 1e-12
              for v, (lo, hi) in zip(theta, p.position_limits, strict=True))
    return theta, int(KinStatus.JOINT_LIMIT) if bad else 0


def test_inlined_scalar_ik_equals_the_shared_formulas() -> None:
    from agebot_core.kinematics.robot import _ik_scalar

    rng = np.random.default_rng(5)
    n = 3000
    seen = set()
    for params in (P, WIDE_STROKES, replace(P, psi=math.radians(-40.0))):
        arm, _ = sm_forward(np.column_stack([rng.uniform(-0.5, 6.5, n),
                                             rng.uniform(-3.0, 3.0, (n, 3))]), params)
        xs = np.column_stack([arm[:, :3] + rng.normal(0.0, 0.3, (n, 3)), arm[:, 3],
                              rng.uniform(-2.0, 2.0, (n, 3))])
        # a sweep of gamma through the thin near-singular band before the wrist cannot close
        band = [[-1.2, 0.8, 2.0, 1.5, 0.0, 0.0, g] for g in np.linspace(0.0, -1.2, 2401)]
        for elbow in (1, -1):
            for x in xs.tolist() + band:
                got = _ik_scalar(x, params, elbow)
                assert got == _ik_by_formulas(x, params, elbow)
                seen.add(got[1])
    assert seen == {0, int(KinStatus.UNREACHABLE_SM), int(KinStatus.UNREACHABLE_PM),
                    int(KinStatus.SINGULAR_PM), int(KinStatus.JOINT_LIMIT)}
