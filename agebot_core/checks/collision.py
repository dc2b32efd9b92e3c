"""Collision model of the robot against the cell: capsules against axis-aligned boxes.

The robot is a set of capsules (a segment and a radius) built on
:func:`agebot_core.kinematics.geometry.link_points`:

- the arm links ``base-O2``, ``O2-O3``, ``O3-O4`` and the end offset ``O4-wrist``;
- the three actuators ``B_i-C_i`` and the three wrist links ``C_i-D_i``;
- the platform (a sphere at the wrist centre), the tool (wrist centre to TCP) and the part
  (a sphere at the TCP).

The cell is a set of axis-aligned boxes in MCS, from :class:`agebot_core.frames.Cell`: a chamber
is hollow and open at the top (four side walls and a floor, each a slab ``wall`` thick, inside
the place's outline); a station is the same by default (its top is open so that the gripper
reaches the part in its fixture; ``solid_stations=True`` makes it one solid block instead).
Over the places lies the waterproof barrier, open along its sealed slot; under them the floor;
along x = 0 the belt's beam and rails (:func:`cell_structures`). The HMI draws the same boxes.
The carriage rides the rails, so the column is exempt from the belt's boxes.

Distances are exact: along a segment ``p(t) = a + t (b - a)`` the squared distance to a box is
a piecewise quadratic in ``t`` whose pieces end where ``p(t)`` crosses one of the box's six
planes, so each piece is minimized in closed form. Everything is vectorized over samples and
a coarse pass over chunks of samples skips the pairs that are far apart.

With the reference parameters, elbow +1, ``phi = 90 deg`` and the wrist over a chamber's
centre, the default radii let the wrist centre go about 0.2 m below the chamber's top before
the link ``O2-O3`` touches the near wall at x = -0.7 m (docs/architecture.md "Default cell").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from agebot_core.frames import Cell
from agebot_core.kinematics.geometry import link_points
from agebot_core.params import DEFAULT_PARAMS, RobotParams

WALL_THICKNESS = 0.02
"""Default thickness of a chamber's walls and floor [m]."""
BARRIER_THICKNESS = 0.01
"""Thickness of the barrier plate, centred on ``Cell.barrier_y`` [m]."""
FLOOR_THICKNESS = 0.02
"""Thickness of the floor slab, its top level with the lowest place's floor [m]."""
BELT_HALF_WIDTH = 0.18
"""Half width of the belt's beam across x [m]; its rails stand at x = +-0.12."""
BELT_BEAM_TOP, BELT_RAIL_TOP = -0.12, -0.09
"""Heights of the beam's top and of the rails' top [m] (the carriage top is y = 0)."""


@dataclass(frozen=True)
class RobotRadii:
    """Radii of the robot's capsules [m]."""

    column: float = 0.08
    """Carriage column ``carriage-base`` (L1)."""
    link2: float = 0.04
    """Arm link ``base-O2`` (L2)."""
    link3: float = 0.04
    """Arm link ``O2-O3`` (L3)."""
    link4: float = 0.035
    """Arm link ``O3-O4`` (L4)."""
    offset: float = 0.035
    """End offset ``O4-wrist`` (L5)."""
    actuator: float = 0.02
    """Linear actuators ``B_i-C_i``."""
    rod: float = 0.01
    """Wrist links ``C_i-D_i``."""
    platform: float = 0.1
    """Platform, a sphere at the wrist centre."""
    tool: float = 0.03
    """Gripper, wrist centre to TCP."""
    part: float = 0.06
    """The part held at the TCP, a sphere."""


DEFAULT_RADII = RobotRadii()

BODY_NAMES: tuple[str, ...] = (
    "column", "link L2 (base-O2)", "link L3 (O2-O3)", "link L4 (O3-O4)", "offset L5 (O4-wrist)",
    "actuator l1", "actuator l2", "actuator l3", "wrist link 1", "wrist link 2",
    "wrist link 3", "platform", "tool", "part",
)
"""Names of the capsules in the order of :func:`robot_capsules`."""


def body_radii(radii: RobotRadii = DEFAULT_RADII) -> np.ndarray:
    """Radius of every body of :data:`BODY_NAMES` [m], shape (14,)."""
    r = radii
    return np.array([r.column, r.link2, r.link3, r.link4, r.offset, r.actuator, r.actuator,
                     r.actuator, r.rod, r.rod, r.rod, r.platform, r.tool, r.part])


@dataclass(frozen=True)
class Box:
    """An axis-aligned obstacle in MCS [m]."""

    name: str
    """``washing near wall`` and the like."""
    place: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    exempt: tuple[str, ...] = ()
    """Bodies of :data:`BODY_NAMES` that cannot reach this box by construction (the column
    on the belt it rides): their pairs with it are not checked."""

    @property
    def extents(self) -> tuple[float, float, float]:
        """Size along x, y, z [m]."""
        return (self.hi[0] - self.lo[0], self.hi[1] - self.lo[1], self.hi[2] - self.lo[2])

    @property
    def centre(self) -> tuple[float, float, float]:
        """Centre [m]."""
        return (0.5 * (self.lo[0] + self.hi[0]), 0.5 * (self.lo[1] + self.hi[1]),
                0.5 * (self.lo[2] + self.hi[2]))

    def describe(self) -> str:
        """``washing near wall (x -720..-700, y -400..900, z 1200..2200 mm)``."""
        spans = ", ".join(f"{axis} {lo * 1e3:.0f}..{hi * 1e3:.0f}"
                          for axis, lo, hi in zip("xyz", self.lo, self.hi, strict=True))
        return f"{self.name} ({spans} mm)"


def cell_obstacles(cell: Cell, wall: float = WALL_THICKNESS,
                   solid_stations: bool = False) -> tuple[Box, ...]:
    """The boxes of the cell's places.

    Args:
        cell: the cell (places with x, y, z ranges in MCS).
        wall: thickness of walls and floors [m].
        solid_stations: model stations as solid blocks instead of open-top boxes.

    Returns:
        One box per wall and floor (or per solid station), then :func:`cell_structures`.
    """
    boxes: list[Box] = []
    for place in cell.places.values():
        (x0, x1), (y0, y1), (z0, z1) = place.x, place.y, place.z
        if place.kind == "station" and solid_stations:
            boxes.append(Box(f"{place.name} station", place.name, (x0, y0, z0), (x1, y1, z1)))
            continue
        # the near wall is the one towards the belt (x = 0)
        near_hi = abs(x1) < abs(x0)
        walls = {
            "near wall" if near_hi else "far wall": ((x1 - wall, y0, z0), (x1, y1, z1)),
            "far wall" if near_hi else "near wall": ((x0, y0, z0), (x0 + wall, y1, z1)),
            "entry wall": ((x0, y0, z0), (x1, y1, z0 + wall)),
            "exit wall": ((x0, y0, z1 - wall), (x1, y1, z1)),
            "floor": ((x0, y0, z0), (x1, y0 + wall, z1)),
        }
        for label, (lo, hi) in walls.items():
            boxes.append(Box(f"{place.name} {label}", place.name, lo, hi))
    return (*boxes, *cell_structures(cell))


def cell_structures(cell: Cell) -> tuple[Box, ...]:
    """The barrier (two plates beside its slot), the floor and the belt's beam and rails.

    The barrier and the floor span the places (the floor 0.5 m beyond the belt's ends, from
    1 m past the places' far side to 1.3 m across the belt); a cell without places has only
    the belt and the floor under it.
    """
    xs = [v for pl in cell.places.values() for v in pl.x] or [-1.0, 0.0]
    zs = [v for pl in cell.places.values() for v in pl.z] or list(cell.belt)
    x0, x1, z0, z1 = min(xs), max(xs), min(zs), max(zs)
    floor_top = min((pl.y[0] for pl in cell.places.values()), default=-0.4)
    belt_z = (cell.belt[0] - 0.25, cell.belt[1] + 0.25)
    y, half = cell.barrier_y, 0.5 * BARRIER_THICKNESS
    out: list[Box] = []
    if cell.places:
        s0, s1 = cell.barrier_slot
        if s0 > x0:
            out.append(Box("barrier (far of the slot)", "barrier", (x0, y - half, z0),
                           (s0, y + half, z1)))
        if s1 < x1:
            out.append(Box("barrier (near of the slot)", "barrier", (s1, y - half, z0),
                           (x1, y + half, z1)))
    out.append(Box("floor", "floor", (x0 - 1.0, floor_top - FLOOR_THICKNESS,
                                      cell.belt[0] - 0.5),
                   (1.3, floor_top, cell.belt[1] + 0.5)))
    column = ("column",)
    out.append(Box("belt beam", "belt", (-BELT_HALF_WIDTH, floor_top, belt_z[0]),
                   (BELT_HALF_WIDTH, BELT_BEAM_TOP, belt_z[1]), column))
    for side, xc in (("left", -0.12), ("right", 0.12)):
        out.append(Box(f"belt {side} rail", "belt", (xc - 0.02, BELT_BEAM_TOP, belt_z[0]),
                       (xc + 0.02, BELT_RAIL_TOP, belt_z[1]), column))
    return tuple(out)


def robot_capsules(theta: np.ndarray, p: RobotParams = DEFAULT_PARAMS,
                   wrist: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Segment ends of every body of :data:`BODY_NAMES` for joints ``theta`` (n, 7).

    Args:
        theta: joints [m, rad], shape (n, 7).
        p: robot parameters (``p.tool`` places the TCP).
        wrist: ``[alpha, beta, gamma]`` [rad], shape (n, 3), if known.

    Returns:
        ``(a, b)``, each of shape (n, 14, 3) [m].
    """
    th = np.asarray(theta, dtype=float).reshape(-1, 7)
    lp = link_points(th, p, wrist=None if wrist is None else np.asarray(wrist).reshape(-1, 3))
    tool = np.asarray(p.tool[:3])
    tcp = lp.wrist + np.einsum("nij,j->ni", lp.platform_rotation, tool)
    a = np.stack([lp.carriage, lp.base, lp.o2, lp.o3, lp.o4, lp.b[:, 0], lp.b[:, 1], lp.b[:, 2],
                  lp.c[:, 0], lp.c[:, 1], lp.c[:, 2], lp.wrist, lp.wrist, tcp], axis=1)
    b = np.stack([lp.base, lp.o2, lp.o3, lp.o4, lp.wrist, lp.c[:, 0], lp.c[:, 1], lp.c[:, 2],
                  lp.d[:, 0], lp.d[:, 1], lp.d[:, 2], lp.wrist, tcp, tcp], axis=1)
    return a, b


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray,
                         hi: np.ndarray) -> np.ndarray:
    """Exact distance [m] from segments ``a-b`` (..., 3) to boxes ``[lo, hi]`` (..., 3).

    0 where the segment touches or enters the box. Everything broadcasts.
    """
    a, b, lo, hi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (a, b, lo, hi)))
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_lo = np.where(d != 0.0, (lo - a) / d, -1.0)
        t_hi = np.where(d != 0.0, (hi - a) / d, -1.0)
    cuts = np.concatenate([np.zeros((*a.shape[:-1], 1)), np.ones((*a.shape[:-1], 1)),
                           np.clip(t_lo, 0.0, 1.0), np.clip(t_hi, 0.0, 1.0)], axis=-1)
    cuts.sort(axis=-1)
    t0, t1 = cuts[..., :-1], cuts[..., 1:]  # (..., 7) intervals
    mid = 0.5 * (t0 + t1)
    pm = a[..., None, :] + mid[..., None] * d[..., None, :]  # (..., 7, 3)
    below = pm < lo[..., None, :]
    above = pm > hi[..., None, :]
    bound = np.where(below, lo[..., None, :], hi[..., None, :])
    active = below | above
    c = np.where(active, a[..., None, :] - bound, 0.0)
    dd = np.where(active, d[..., None, :], 0.0)
    qa = np.sum(dd * dd, axis=-1)
    qb = 2.0 * np.sum(c * dd, axis=-1)
    qc = np.sum(c * c, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_star = np.where(qa > 0.0, -qb / (2.0 * np.where(qa > 0.0, qa, 1.0)), t0)
    t_star = np.clip(t_star, t0, t1)
    f = (qa * t_star + qb) * t_star + qc
    return np.sqrt(np.maximum(np.min(f, axis=-1), 0.0))


def nearest_pair(a: np.ndarray, b: np.ndarray, radius: float, lo: np.ndarray, hi: np.ndarray,
                 samples: int = 65) -> tuple[np.ndarray, np.ndarray]:
    """The nearest points of a capsule (segment ``a-b`` (3,), ``radius``) and a box [m]: its
    surface point towards the box and the box's point, from ``samples`` points along the
    segment (for a mark in the 3D view, within a 64th of the segment)."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    along = np.asarray(a, dtype=float) + t * (np.asarray(b, dtype=float) - np.asarray(a))
    on_box = np.clip(along, lo, hi)
    gap = np.linalg.norm(along - on_box, axis=1)
    k = int(np.argmin(gap))
    towards = (on_box[k] - along[k]) / gap[k] if gap[k] > 0.0 else np.zeros(3)
    return along[k] + radius * towards, on_box[k]


@dataclass(frozen=True)
class Contact:
    """The closest approach of one body to one obstacle over a trajectory."""

    body: str
    obstacle: Box
    sample: int
    """Index of the sample with the smallest clearance."""
    clearance: float
    """Distance between the capsule's surface and the box [m]; negative: overlap."""
    first_sample: int
    """First sample where the clearance is below the threshold asked for."""
    samples: int
    """How many samples are below the threshold."""

    def message(self) -> str:
        """Readable description (mm)."""
        if self.clearance < 0:
            return (f"collision: {self.body} hits {self.obstacle.describe()}, overlap "
                    f"{-self.clearance * 1e3:.1f} mm")
        return (f"{self.body} passes {self.clearance * 1e3:.1f} mm from "
                f"{self.obstacle.describe()}")


@dataclass(frozen=True)
class CollisionModel:
    """The robot's capsules and the cell's boxes; see the module docstring."""

    obstacles: tuple[Box, ...]
    radii: RobotRadii = DEFAULT_RADII
    params: RobotParams = DEFAULT_PARAMS

    @classmethod
    def for_cell(cls, cell: Cell, params: RobotParams = DEFAULT_PARAMS,
                 radii: RobotRadii = DEFAULT_RADII, wall: float = WALL_THICKNESS,
                 solid_stations: bool = False) -> CollisionModel:
        """The model of ``cell`` (see :func:`cell_obstacles`)."""
        return cls(cell_obstacles(cell, wall, solid_stations), radii, params)

    @cached_property
    def _lo(self) -> np.ndarray:
        return np.array([o.lo for o in self.obstacles]).reshape(-1, 3)

    @cached_property
    def _hi(self) -> np.ndarray:
        return np.array([o.hi for o in self.obstacles]).reshape(-1, 3)

    @cached_property
    def _r(self) -> np.ndarray:
        return body_radii(self.radii)

    @cached_property
    def _checked(self) -> np.ndarray:
        """(bodies, obstacles): False for a body exempt from a box."""
        return np.array([[name not in o.exempt for o in self.obstacles] for name in BODY_NAMES],
                        dtype=bool).reshape(len(BODY_NAMES), len(self.obstacles))

    def radius(self, body: int) -> float:
        """Radius [m] of body ``body`` of :data:`BODY_NAMES`."""
        return float(self._r[body])

    def clearances(self, theta: np.ndarray, wrist: np.ndarray | None = None) -> np.ndarray:
        """Clearance [m] of every body to every obstacle, shape (n, bodies, obstacles).

        Exact for every pair (no culling): for small batches, plots and tests.
        """
        a, b = robot_capsules(theta, self.params, wrist)
        dist = segment_box_distance(a[:, :, None, :], b[:, :, None, :],
                                    self._lo[None, None], self._hi[None, None])
        return np.where(self._checked[None], dist - self._r[None, :, None], np.inf)

    def min_clearance(self, theta: np.ndarray, wrist: np.ndarray | None = None) -> np.ndarray:
        """Smallest clearance over bodies and obstacles per sample [m], shape (n,)."""
        if not self.obstacles:
            return np.full(np.asarray(theta).reshape(-1, 7).shape[0], np.inf)
        return self.clearances(theta, wrist).min(axis=(1, 2))

    def contacts(self, theta: np.ndarray, wrist: np.ndarray | None = None,
                 threshold: float = 0.0, chunk: int = 256) -> list[Contact]:
        """Every (body, obstacle) pair that comes closer than ``threshold`` [m].

        Args:
            theta: joints [m, rad] of the samples, shape (n, 7).
            wrist: ``[alpha, beta, gamma]`` [rad] per sample, if known (saves the PM Newton).
            threshold: clearance below which a pair is reported (0: only overlaps).
            chunk: samples per coarse bounding box.

        Returns:
            One :class:`Contact` per pair, worst first.
        """
        th = np.asarray(theta, dtype=float).reshape(-1, 7)
        n = th.shape[0]
        if n == 0 or not self.obstacles:
            return []
        a, b = robot_capsules(th, self.params, wrist)
        r = self._r + threshold
        lo_s = np.minimum(a, b) - r[None, :, None]  # (n, m, 3)
        hi_s = np.maximum(a, b) + r[None, :, None]
        n_chunks = (n + chunk - 1) // chunk
        pad = n_chunks * chunk - n
        if pad:
            lo_c = np.concatenate([lo_s, np.repeat(lo_s[-1:], pad, axis=0)])
            hi_c = np.concatenate([hi_s, np.repeat(hi_s[-1:], pad, axis=0)])
        else:
            lo_c, hi_c = lo_s, hi_s
        lo_c = lo_c.reshape(n_chunks, chunk, -1, 3).min(axis=1)
        hi_c = hi_c.reshape(n_chunks, chunk, -1, 3).max(axis=1)
        near = np.all((lo_c[:, :, None, :] <= self._hi[None, None])
                      & (hi_c[:, :, None, :] >= self._lo[None, None]), axis=-1)
        near &= self._checked[None]
        out: list[Contact] = []
        for body, obstacle in zip(*np.nonzero(near.any(axis=0)), strict=True):
            chunks = np.flatnonzero(near[:, body, obstacle])
            idx = (chunks[:, None] * chunk + np.arange(chunk)[None, :]).reshape(-1)
            idx = idx[idx < n]
            box_lo, box_hi = self._lo[obstacle], self._hi[obstacle]
            fine = np.all((lo_s[idx, body] <= box_hi) & (hi_s[idx, body] >= box_lo), axis=-1)
            idx = idx[fine]
            if idx.size == 0:
                continue
            clear = segment_box_distance(a[idx, body], b[idx, body], box_lo,
                                         box_hi) - self._r[body]
            below = clear < threshold
            if not np.any(below):
                continue
            worst = int(np.argmin(clear))
            out.append(Contact(BODY_NAMES[body], self.obstacles[obstacle], int(idx[worst]),
                               float(clear[worst]), int(idx[below][0]), int(np.sum(below))))
        out.sort(key=lambda c: c.clearance)
        return out


__all__ = [
    "BODY_NAMES",
    "DEFAULT_RADII",
    "WALL_THICKNESS",
    "Box",
    "CollisionModel",
    "Contact",
    "RobotRadii",
    "body_radii",
    "cell_obstacles",
    "cell_structures",
    "nearest_pair",
    "robot_capsules",
    "segment_box_distance",
]
