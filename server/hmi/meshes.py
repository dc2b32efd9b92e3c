"""Meshes of the degreasing line and of the robot, built with trimesh (SI: m, MCS frame).

Each builder returns a :class:`trimesh.Trimesh` in its part's local frame; :mod:`server.hmi.scene`
places them. Local conventions: a planar link runs along local +y from its joint, a rod along
local +z, and a place is built directly in MCS (it does not move).
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from agebot_core.checks.collision import cell_structures
from agebot_core.frames import Cell, Place
from agebot_core.params import RobotParams

WALL = 0.02
"""Thickness of the chamber walls [m]."""

PLACE_COLORS: dict[str, tuple[int, int, int]] = {
    "washing": (60, 120, 200),
    "rinsing": (70, 175, 190),
    "drying": (220, 150, 60),
}
STATION_COLOR = (150, 150, 155)
ROBOT_COLOR = (240, 125, 25)
STEEL = (175, 180, 188)
DARK = (60, 62, 70)


def _concat(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh of all ``parts``."""
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def place_color(place: Place) -> tuple[int, int, int]:
    """Display colour of a chamber or station."""
    return PLACE_COLORS.get(place.name, STATION_COLOR if place.kind == "station" else (90, 140,
                                                                                         200))


def box(extents: tuple[float, float, float], centre: tuple[float, float, float]) -> trimesh.Trimesh:
    """Axis-aligned box of ``extents`` [m] centred at ``centre`` [m]."""
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    return mesh


def place_walls(place: Place) -> trimesh.Trimesh:
    """Open-top box of a chamber or station: floor and four walls, in MCS."""
    (x0, x1), (y0, y1), (z0, z1) = place.x, place.y, place.z
    cx, cz = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
    h = y1 - y0
    parts = [
        box((x1 - x0, WALL, z1 - z0), (cx, y0 + WALL / 2, cz)),
        box((WALL, h, z1 - z0), (x0 + WALL / 2, y0 + h / 2, cz)),
        box((WALL, h, z1 - z0), (x1 - WALL / 2, y0 + h / 2, cz)),
        box((x1 - x0, h, WALL), (cx, y0 + h / 2, z0 + WALL / 2)),
        box((x1 - x0, h, WALL), (cx, y0 + h / 2, z1 - WALL / 2)),
    ]
    return _concat(parts)


TABLE_THICKNESS = 0.04
"""Thickness of a station's table top [m]."""


TABLE_DEPTH = 0.28
"""Depth of a station's table top below the station's top opening [m]: a part standing on it
is where the example recipes' gripper takes it and puts it down (the TCP 150 mm below the
opening, the part reaching 130 mm below the TCP)."""


def table_top_y(place: Place) -> float:
    """Height of the upper face of a station's table top in MCS [m] (parts stand on it)."""
    return max(place.y[1] - TABLE_DEPTH, place.y[0] + TABLE_THICKNESS)


def station_table(place: Place) -> trimesh.Trimesh:
    """Load/unload station: a table top (:func:`table_top_y`) on four legs, in MCS."""
    (x0, x1), (z0, z1), y0 = place.x, place.z, place.y[0]
    cx, cz = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
    top = table_top_y(place) - TABLE_THICKNESS / 2
    parts = [box((x1 - x0 - 0.1, TABLE_THICKNESS, z1 - z0 - 0.1), (cx, top, cz))]
    for sx in (x0 + 0.1, x1 - 0.1):
        for sz in (z0 + 0.1, z1 - 0.1):
            parts.append(box((0.05, top - y0, 0.05), (sx, y0 + (top - y0) / 2, sz)))
    return _concat(parts)


def nozzle_positions(place: Place) -> list[tuple[np.ndarray, np.ndarray]]:
    """Spray nozzles of a chamber: ``(position, inward direction)`` pairs in MCS [m].

    They alternate between the two long walls (x min and x max), evenly along z, at 40 % of
    the chamber height.
    """
    (x0, x1), (y0, y1), (z0, z1) = place.x, place.y, place.z
    out = []
    n = place.nozzles
    y = y0 + 0.4 * (y1 - y0)
    for k in range(n):
        z = z0 + (z1 - z0) * (k // 2 + 1) / (math.ceil(n / 2) + 1)
        left = k % 2 == 0
        x = x0 + WALL if left else x1 - WALL
        direction = np.array([1.0 if left else -1.0, 0.35, 0.0])
        out.append((np.array([x, y, z]), direction / np.linalg.norm(direction)))
    return out


def _oriented(mesh: trimesh.Trimesh, direction: np.ndarray, position: np.ndarray
              ) -> trimesh.Trimesh:
    """Rotate a mesh built along +z onto ``direction`` and move it to ``position``."""
    t = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], direction)
    t[:3, 3] = position
    mesh = mesh.copy()
    mesh.apply_transform(t)
    return mesh


def nozzles(place: Place) -> trimesh.Trimesh | None:
    """Nozzle bodies of a chamber (small cylinders pointing inwards), in MCS."""
    parts = []
    for pos, direction in nozzle_positions(place):
        body = trimesh.creation.cylinder(radius=0.02, height=0.08, sections=12)
        body.apply_translation((0.0, 0.0, 0.04))
        parts.append(_oriented(body, direction, pos))
    return _concat(parts) if parts else None


def spray_jets(place: Place, length: float = 0.45) -> trimesh.Trimesh | None:
    """Spray cones of a chamber's nozzles (shown while the spray is on), in MCS."""
    parts = []
    for pos, direction in nozzle_positions(place):
        cone = trimesh.creation.cone(radius=0.12, height=length, sections=16)
        cone.apply_transform(trimesh.transformations.rotation_matrix(math.pi, [1, 0, 0]))
        cone.apply_translation((0.0, 0.0, length + 0.08))
        parts.append(_oriented(cone, direction, pos))
    return _concat(parts) if parts else None


def air_jets(place: Place, length: float = 0.6) -> trimesh.Trimesh | None:
    """Blow-off air of a chamber's nozzles: slim, long cones (shown while the air is on), MCS."""
    parts = []
    for pos, direction in nozzle_positions(place):
        cone = trimesh.creation.cone(radius=0.05, height=length, sections=8)
        cone.apply_transform(trimesh.transformations.rotation_matrix(math.pi, [1, 0, 0]))
        cone.apply_translation((0.0, 0.0, length + 0.08))
        parts.append(_oriented(cone, direction, pos))
    return _concat(parts) if parts else None


def chamber_volume(place: Place, height: float = 1.0) -> trimesh.Trimesh:
    """The inside of a chamber from its floor up to ``height`` (fraction of its depth), in
    MCS: drawn tinted while its dryer heats (whole depth) or its ultrasonic bath runs."""
    (x0, x1), (y0, y1), (z0, z1) = place.x, place.y, place.z
    inner = 2.0 * WALL
    h = (y1 - y0 - inner) * height
    return box((x1 - x0 - 2 * inner, h, z1 - z0 - 2 * inner),
               (0.5 * (x0 + x1), y0 + inner + h / 2, 0.5 * (z0 + z1)))


def structure(cell: Cell, kind: str) -> trimesh.Trimesh:
    """The boxes of the collision model's ``kind`` (``barrier``, ``floor`` or ``belt``), MCS:
    the HMI draws what the supervisor checks (:func:`agebot_core.checks.cell_structures`)."""
    return _concat([box(b.extents, b.centre) for b in cell_structures(cell) if b.place == kind])


def barrier_seals(cell: Cell) -> trimesh.Trimesh:
    """Seal lips along both edges of the barrier slot, MCS."""
    zs = [v for pl in cell.places.values() for v in pl.z]
    z0, z1 = min(zs), max(zs)
    return _concat([
        box((0.03, 0.03, z1 - z0), (x, cell.barrier_y, 0.5 * (z0 + z1)))
        for x in cell.barrier_slot])


def carriage() -> trimesh.Trimesh:
    """Belt carriage, local frame at the carriage top centre (y = 0)."""
    return box((0.42, 0.09, 0.5), (0.0, -0.045, 0.0))


def arm_column(p: RobotParams) -> trimesh.Trimesh:
    """Column from the carriage to the arm base (L1 along +y), local carriage frame."""
    col = trimesh.creation.cylinder(radius=0.09, height=p.L1, sections=24)
    col.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))
    col.apply_translation((0.0, p.L1 / 2, 0.0))
    return col


def planar_link(length: float, width: float) -> trimesh.Trimesh:
    """A planar link along local +y from 0 to ``length``, with round joint housings."""
    body = box((width, length, width * 0.8), (0.0, length / 2, 0.0))
    parts = [body]
    for y in (0.0, length):
        hub = trimesh.creation.cylinder(radius=width * 0.6, height=width * 1.1, sections=20)
        hub.apply_translation((0.0, y, 0.0))
        parts.append(hub)
    return _concat(parts)


def pm_base_plate(p: RobotParams) -> trimesh.Trimesh:
    """PM base: triangular plate through the ``B_i`` with a housing, local PM base frame."""
    base, _ = p.pm_vertices
    r = p.a1 / math.sqrt(3.0) * 1.25
    plate = trimesh.creation.cylinder(radius=r, height=0.03, sections=3)
    plate.apply_transform(trimesh.transformations.rotation_matrix(
        math.atan2(base[2][1], base[2][0]), [0, 0, 1]))
    plate.apply_translation((0.0, 0.0, -0.03))
    housing = trimesh.creation.cylinder(radius=0.07, height=0.12, sections=20)
    housing.apply_translation((0.0, 0.0, -0.09))
    return _concat([plate, housing])


def actuator_rail(stroke: tuple[float, float]) -> trimesh.Trimesh:
    """Guide of one linear actuator along local +z over its ``stroke`` [m]."""
    lo, hi = stroke
    rail = trimesh.creation.cylinder(radius=0.012, height=hi - lo + 0.04, sections=12)
    rail.apply_translation((0.0, 0.0, 0.5 * (lo + hi)))
    return rail


def actuator_slider() -> trimesh.Trimesh:
    """Moving block of a linear actuator, centred on its tip ``C_i``."""
    return box((0.05, 0.05, 0.04), (0.0, 0.0, 0.0))


def rod(length: float, radius: float) -> trimesh.Trimesh:
    """Rod along local +z from 0 to ``length``."""
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=10)
    mesh.apply_translation((0.0, 0.0, length / 2))
    return mesh


def platform_plate(p: RobotParams) -> trimesh.Trimesh:
    """Moving platform: triangle through the ``D_i``, local platform frame."""
    _, plat = p.pm_vertices
    r = p.a2 / math.sqrt(3.0) * 1.2
    plate = trimesh.creation.cylinder(radius=r, height=0.02, sections=3)
    plate.apply_transform(trimesh.transformations.rotation_matrix(
        math.atan2(plat[2][1], plat[2][0]), [0, 0, 1]))
    return plate


def gripper(length: float) -> trimesh.Trimesh:
    """Gripper on the platform: a stem along local +z and two fingers, ``length`` [m] long."""
    length = max(length, 0.06)
    stem = trimesh.creation.cylinder(radius=0.025, height=length - 0.04, sections=16)
    stem.apply_translation((0.0, 0.0, (length - 0.04) / 2))
    palm = box((0.12, 0.03, 0.02), (0.0, 0.0, length - 0.04))
    fingers = [box((0.015, 0.025, 0.05), (sx, 0.0, length - 0.01)) for sx in (-0.05, 0.05)]
    return _concat([stem, palm, *fingers])


def part() -> trimesh.Trimesh:
    """The workpiece (a gearbox housing) held at the TCP, local TCP frame."""
    shell = box((0.22, 0.16, 0.14), (0.0, 0.0, 0.09))
    flange = trimesh.creation.cylinder(radius=0.06, height=0.03, sections=20)
    flange.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    flange.apply_translation((0.125, 0.0, 0.09))
    return _concat([shell, flange])
