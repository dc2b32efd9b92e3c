"""The workpiece of the simulated line in the 3D view: where it is and its scene node.

The state publication says where the part is (``line.part``): ``none``, ``load`` (on the
load station's table), ``gripper`` (carried at the TCP) or ``unload`` (set down on the unload
station's table). The part carried is the node below the robot's platform (it moves with the
robot without a message of its own); a part set down is one node of the line, moved to its
station's table. At most one of the two is visible, and the HMI sends a message only when the
part's place changes (SI: m, MCS).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import viser

from agebot_core.frames import Cell, Place
from server.hmi import meshes
from server.hmi.robot_model import wxyz

PART_PLACES = ("none", "load", "gripper", "unload")
"""The values of ``line.part`` in the state publication."""
PART_COLOR = (120, 125, 135)
"""sRGB colour of the workpiece."""
SET_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
"""Rotation of a part set down (MCS <- part): as the gripper holds it with the wrist pointing
down (``phi`` = 90 deg, the wrist angles 0, as the recipes pick and place), its local +z, away
from the gripper, pointing down (-y): picking it up or putting it down does not turn it."""


def station_of(cell: Cell, place: str) -> Place | None:
    """The station a part at ``place`` (``load`` or ``unload``) stands on, or None.

    The place of that name when the cell has one; else the first (``load``) or last
    (``unload``) station along the belt.
    """
    if place not in ("load", "unload"):
        return None
    named = cell.places.get(place)
    if named is not None:
        return named
    stations = sorted((p for p in cell.places.values() if p.kind == "station"),
                      key=lambda p: p.z[0])
    if not stations:
        return None
    return stations[0] if place == "load" else stations[-1]


def set_down_pose(station: Place, part_height: float) -> np.ndarray:
    """MCS pose (4, 4) [m] of the part's node standing on ``station``'s table.

    Args:
        station: the load or unload station.
        part_height: how far the part's mesh reaches along its local +z [m] (its far face
            rests on the table).
    """
    pose = np.eye(4)
    pose[:3, :3] = SET_DOWN
    (x0, x1), (z0, z1) = station.x, station.z
    pose[:3, 3] = (0.5 * (x0 + x1), meshes.table_top_y(station) + part_height, 0.5 * (z0 + z1))
    return pose


def part_place(line: Any) -> str | None:
    """``line.part`` of a state publication when it is one of :data:`PART_PLACES`, else None
    (a cell without a line model, or a value the HMI does not know)."""
    if not isinstance(line, Mapping):
        return None
    place = line.get("part")
    return place if isinstance(place, str) and place in PART_PLACES else None


class PartView:
    """Shows the part where the line has it: on a station, at the TCP, or nowhere.

    Args:
        scene: the shared scene.
        cell: the line (its stations).
        carried: the part's node below the robot's platform (the same mesh).
    """

    def __init__(self, scene: viser.SceneApi, cell: Cell, carried: Any) -> None:
        self.cell = cell
        self.carried = carried
        mesh = meshes.part()
        self.part_height = float(mesh.bounds[1][2])
        """Reach of the part's mesh along its local +z [m]."""
        self.placed = scene.add_mesh_simple(
            "/cell/part", np.asarray(mesh.vertices, dtype=np.float32),
            np.asarray(mesh.faces, dtype=np.uint32), color=PART_COLOR, flat_shading=True,
            side="front", cast_shadow=False, receive_shadow=False, visible=False)
        self.place: str | None = None
        """The place shown (None: the state has said nothing yet: the part is at the TCP)."""

    def update(self, line: Any) -> bool:
        """Show the part at the place ``line`` (the state's ``line`` field) says; returns True
        if it moved. A state without a line model leaves the part where it is."""
        place = part_place(line)
        if place is None or place == self.place:
            return False
        self.place = place
        station = station_of(self.cell, place)
        if station is not None:
            pose = set_down_pose(station, self.part_height)
            self.placed.position = pose[:3, 3]
            self.placed.wxyz = wxyz(pose[:3, :3])
        self.placed.visible = station is not None
        self.carried.visible = place == "gripper"
        return True
