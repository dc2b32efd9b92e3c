"""Run-time supervision against the cell: how far a jog may go, and whether a planned move
collides.

**Jogs.**
A jog moves one coordinate (a joint in ACS, one of X in MCS or a PCS) along a straight line in
that coordinate. :func:`jog_reach` samples that line ahead of the robot, a few millimetres of
body motion apart, and finds the first sample where a body of the robot (a link, the tool, the
part) comes closer to the cell (a place's wall, the barrier, the belt, the floor) than the
margin. The jog must stand still before that sample: the controller brakes it there as it
brakes at a joint's range end.

Moving away is always allowed: a robot that already stands closer than the margin (halted
there, or put there by hand) may jog wherever its clearance does not shrink further.

The samples are at most :data:`SAMPLE_TRAVEL` of body motion apart, and a sample blocks when
its clearance is under ``margin + SAMPLE_TRAVEL``: between two samples no body comes closer
than the margin.

**Moves.** :func:`path_collision` runs a planned move's samples against the cell: a move whose
path would make a body touch a wall is refused before it starts (where the robot already
overlaps a wall, a move that goes no deeper is allowed).

**Speeds in T1.** In manual reduced speed every point of the robot's bodies stays at or under
the manual speed (250 mm/s). :func:`point_gains` gives, per joint, how fast the fastest point
of the bodies (the capsules' end points: the links' joints, the wrist, the TCP, the part's
centre) moves per unit of that joint's speed; ``sum_j gain_j |qd_j|`` bounds every point's
speed (the triangle inequality over the joints' contributions). A motion's gains are their
largest over its path (:func:`motion_gains`), so one dot product per cycle supervises it.

**Recipe runs.** A recipe's check covers its path from where it was checked; every target is
fixed, so a run from elsewhere differs only in its first motion. :func:`approach` is that
motion with an exact stop at its target, which the run checks as a move before it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agebot_core.checks.collision import BODY_NAMES, CollisionModel, nearest_pair, robot_capsules
from agebot_core.frames import Frame, x_from_mcs, x_to_mcs
from agebot_core.kinematics import forward_kinematics, inverse_kinematics_codes
from agebot_core.params import RobotParams
from agebot_core.planning import Circ, Lin, MotionProgram, Nurbs, ProgramSamples, Ptp

JOG_MARGIN = 0.01
"""Default closest approach of a jog to the cell [m]."""
SAMPLE_TRAVEL = 0.002
"""Most body motion between two samples of the line [m]."""
ACS_STEP = (0.002, 0.001, 0.001, 0.002, 0.002, 0.002, 0.002)
"""Sample step per joint [m or rad]: d1 and the actuators move the bodies by as much; a
rotation of th1..th3 moves a point 2 m away 2 mm per mrad."""
X_STEP = (0.002, 0.002, 0.002, 0.001, 0.005, 0.005, 0.005)
"""Sample step per coordinate of X [m or rad]: the wrist's angles turn the tool and the part,
within 0.4 m of the wrist centre."""


JOG_GAIN_EVERY = 5
"""A jog's speed gains are taken at every this many samples of its line (10 mm of body
motion apart at most) and at its end."""


@dataclass(frozen=True)
class JogReach:
    """How far a jog of one coordinate may go."""

    limit: float
    """The coordinate's value [m or rad] the jog must stand at or before (in its direction)."""
    halt: str | None
    """Why a jog stands at the limit (``"jog halted 10 mm before washing near wall: link L3
    (O2-O3)"``); None: nothing blocks within the scanned horizon, the limit is the horizon."""
    speed_limit: float | None = None
    """The most any body point may move [m/s] (T1), or None: unlimited."""
    gains: np.ndarray | None = None
    """With a speed limit: :func:`point_gains` (7,) over the scanned line."""
    speed_cap: float | None = None
    """With a speed limit: the coordinate's speed [m/s or rad/s] at which the bound of
    :func:`speed_bound` with :attr:`gains` reaches the limit along the line."""
    pair: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    """With a halt: the body's surface point and the obstacle's point nearest each other
    where the jog stands [m, MCS], for the 3D view's mark."""


def jog_reach(model: CollisionModel, theta: np.ndarray, frame: str, axis: int,
              direction: float, horizon: float, margin: float = JOG_MARGIN,
              pcs: Frame | None = None, elbow: int = 1,
              speed_limit: float | None = None) -> JogReach:
    """The farthest value the jogged coordinate may reach from joints ``theta``.

    Args:
        model: the robot's bodies and the cell's obstacles.
        theta: the commanded joints now [m, rad], shape (7,).
        frame: ``"ACS"``, ``"MCS"`` or ``"PCS"`` (then ``pcs`` is the frame).
        axis: the coordinate's index (0..6).
        direction: the jog's sign (> 0: up the coordinate).
        horizon: how far ahead to look [m or rad]; beyond it nothing is known, so the limit is
            the horizon when nothing blocks before.
        margin: closest approach allowed [m].
        elbow: the elbow of a Cartesian jog's IK.
        speed_limit: the most any body point may move [m/s] (T1), or None.

    Returns:
        The limit, with what blocks there (and the speed cap when ``speed_limit`` is given).
    """
    sign = 1.0 if direction > 0 else -1.0
    th0 = np.asarray(theta, dtype=float).reshape(7)
    step = (ACS_STEP if frame == "ACS" else X_STEP)[axis]
    n = max(1, math.ceil(horizon / step))
    offsets = sign * step * np.arange(1, n + 1)
    if frame == "ACS":
        start = float(th0[axis])
        samples = np.repeat(th0[None], n, axis=0)
        samples[:, axis] += offsets
        wrist = None
        valid = n
    else:
        x0 = forward_kinematics(th0, model.params)
        x_frame = x0 if pcs is None else x_from_mcs(x0, pcs)
        start = float(x_frame[axis])
        xs = np.repeat(x_frame[None], n, axis=0)
        xs[:, axis] += offsets
        x_mcs = xs if pcs is None else x_to_mcs(xs, pcs)
        samples, status = inverse_kinematics_codes(x_mcs, model.params, elbow)
        bad = np.flatnonzero(status != 0)
        valid = int(bad[0]) if bad.size else n
        samples, wrist = samples[:valid], x_mcs[:valid, 4:7]
    gains = cap = None
    if speed_limit is not None:
        line = np.vstack([th0[None], samples])
        sparse = np.vstack([line[::JOG_GAIN_EVERY], line[-1:]])
        gains = GAIN_MARGIN * point_gains(model.params, sparse).max(axis=0)
        # joint speeds per unit of the coordinate's speed, between neighbouring samples
        rates = np.abs(np.diff(line, axis=0)) / step if line.shape[0] > 1 else np.eye(7)[[axis]]
        per_unit = float(np.max(rates @ gains)) if frame != "ACS" else float(gains[axis])
        cap = speed_limit / max(per_unit, 1e-9)
    here = float(model.min_clearance(th0[None])[0])
    threshold = min(margin + SAMPLE_TRAVEL, here - 1e-6)
    contacts = model.contacts(samples, wrist, threshold=threshold) if valid else []
    if contacts:
        first = min(contacts, key=lambda c: c.first_sample)
        k = first.first_sample
        limit = start + (float(offsets[k - 1]) if k > 0 else 0.0)
        stand = th0 if k == 0 else samples[k - 1]
        ends = robot_capsules(stand[None], model.params)
        body = BODY_NAMES.index(first.body)
        near, far = nearest_pair(ends[0][0, body], ends[1][0, body], model.radius(body),
                                 np.array(first.obstacle.lo), np.array(first.obstacle.hi))
        return JogReach(limit, f"jog halted {margin * 1e3:.0f} mm before "
                        f"{first.obstacle.name}: {first.body}", speed_limit, gains, cap,
                        (tuple(near.tolist()), tuple(far.tolist())))
    # past a pose the IK cannot reach the jog stops on its own, saying why
    return JogReach(start + float(offsets[-1]), None, speed_limit, gains, cap)


PATH_EVERY = 2
"""A move's samples checked: every second one (1 ms apart at 2 kHz, at most 2 mm of body
motion at the axes' top speeds)."""


PATH_TOUCH = 1e-4
"""Overlap a move's path may have [m]: a body that only touches a wall is no collision (from
the drives' home, a move along the belt keeps the platform exactly level with the chambers'
tops); 0.1 mm or more is."""


def path_collision(model: CollisionModel, samples: ProgramSamples, dt: float = 0.0005
                   ) -> str | None:
    """Why a planned move collides (``"collision: platform hits load entry wall (...),
    overlap 12.3 mm at t = 0.41 s into the move"``), or None when it does not."""
    positions = samples.position[::PATH_EVERY]
    if positions.shape[0] == 0:
        return None
    here = float(model.min_clearance(positions[:1])[0])
    contacts = model.contacts(positions, threshold=min(-PATH_TOUCH, here - 1e-6))
    if not contacts:
        return None
    first = min(contacts, key=lambda c: c.first_sample)
    return f"{first.message()} at t = {first.first_sample * PATH_EVERY * dt:.2f} s into the move"


def approach(program: MotionProgram) -> tuple[int, MotionProgram] | None:
    """The index of ``program``'s first motion and that motion alone, with an exact stop at
    its target: the part of a run whose path depends on where the robot stands. None: the
    program does not move."""
    for k, seg in enumerate(program.segments):
        if isinstance(seg, Ptp | Lin | Circ | Nurbs):
            return k, MotionProgram((replace(seg, blend=0.0),))
    return None


GAIN_STEP = 1e-5
"""Finite-difference step of :func:`point_gains` [m or rad]."""
GAIN_MARGIN = 1.02
"""Factor on gains taken over sampled poses, for the poses between the samples [-]."""
GAIN_EVERY = 20
"""A motion's gains are taken every this many of its 2 kHz samples (10 ms)."""


def point_gains(params: RobotParams, theta: np.ndarray) -> np.ndarray:
    """Speed of the fastest body point per unit speed of each joint, at joints ``theta``.

    Args:
        params: robot parameters (``params.tool`` places the TCP and the part).
        theta: joints [m, rad], shape (n, 7).

    Returns:
        Shape (n, 7) [m/s per m/s or per rad/s]: the largest ``|dp/dq_j|`` over the
        capsules' end points (forward differences).
    """
    th = np.asarray(theta, dtype=float).reshape(-1, 7)
    n = th.shape[0]
    poses = np.repeat(th[:, None, :], 8, axis=1)
    poses[:, 1:, :] += GAIN_STEP * np.eye(7)
    a, b = robot_capsules(poses.reshape(-1, 7), params)
    points = np.concatenate([a, b], axis=1).reshape(n, 8, -1, 3)
    moved = np.linalg.norm(points[:, 1:] - points[:, :1], axis=-1) / GAIN_STEP
    return np.asarray(moved.max(axis=-1))


def speed_bound(gains: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Bound on every body point's speed [m/s] for joint speeds ``velocity`` (..., 7) [m/s,
    rad/s] with ``gains`` (7,) from :func:`point_gains`."""
    return np.asarray(np.abs(velocity) @ gains)


def motion_gains(params: RobotParams, samples: ProgramSamples) -> np.ndarray:
    """The gains (7,) that bound a planned motion's point speeds all along its path: the
    largest of :func:`point_gains` over its samples, with :data:`GAIN_MARGIN`."""
    positions = samples.position[::GAIN_EVERY]
    if positions.shape[0] == 0:
        return np.zeros(7)
    return GAIN_MARGIN * point_gains(params, np.vstack([positions, samples.position[-1:]])
                                     ).max(axis=0)


def scaled(program: MotionProgram, factor: float) -> MotionProgram:
    """``program`` with every motion's speed times ``factor`` (0, 1]: a PTP is the same move,
    only slower (ruckig scales its velocity, acceleration and jerk); a CP move's programmed
    TCP speed is lowered."""
    return MotionProgram(tuple(replace(seg, speed=seg.speed * factor)
                               if isinstance(seg, Ptp | Lin | Circ | Nurbs) else seg
                               for seg in program.segments))
