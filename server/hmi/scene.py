"""The 3D view: the degreasing line, the robot posed from the measured joints, frames, paths.

Everything shared by all browsers lives in ``server.scene`` (one broadcast per update); the
jog ghost and the target gizmo are per browser (``client.scene``, see :mod:`server.hmi.jog`).
All positions in the scene are SI (m) in MCS; viser's up direction is +y, as in MCS.

What the browser draws is kept cheap, because a pendant without a GPU renders it in software
and its main thread waits for every frame: a held jog button's release waits behind it (see
"The stop after a jog release" in docs/controller.md). So:

- the static line, with the MCS and PCS frames, is one unlit glTF node with its lighting
  baked into per-face colours (:func:`unlit_glb`): three draw calls and the cheapest fragment
  shader, instead of some thirty lit meshes and frames of a thousand triangles each;
- every robot part hangs below the carriage node, so a belt-axis jog moves one node per state
  publication (viser only sends the poses that changed);
- the TCP trail grows in chunks (:data:`TRAIL_CHUNK`): a state publication re-sends only the
  chunk being drawn, not the whole trail;
- the part carried hangs below the platform (it moves with the robot), a part set down is
  one node moved to its station only when its place changes (:mod:`server.hmi.part`), and a
  chamber's media (:data:`MEDIA`) are hidden nodes shown while their output is on: a hidden
  node costs the browser nothing, and viser sends only a change of visibility.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
import viser

from agebot_core.frames import Cell, Place, x_to_mcs
from agebot_core.kinematics import forward_kinematics, tcp_pose
from agebot_core.params import RobotParams
from agebot_core.units import joints_from_display, x_from_display
from server.hmi import meshes
from server.hmi.part import PART_COLOR, PartView
from server.hmi.robot_model import (
    RobotPose,
    along_belt,
    link_rotation,
    robot_pose,
    segment_pose,
    wxyz,
)

TRAIL_POINTS = 4000
"""Most TCP positions kept in the trail."""
TRAIL_CHUNK = 200
"""TCP positions per trail node: full chunks stay as they are, only the last one is re-sent."""
TRAIL_MIN_STEP = 0.002
"""A TCP position closer than this to the last one is not added to the trail [m]."""
LIGHT_DIRECTION = np.array([-0.2, 1.0, -0.2]) / np.linalg.norm([-0.2, 1.0, -0.2])
"""Where the baked light of the static line comes from (viser's main default light)."""


def _mesh(scene: viser.SceneApi, name: str, mesh: trimesh.Trimesh, color: tuple[int, int, int],
          opacity: float | None = None, **kwargs: Any) -> viser.MeshHandle:
    kwargs.setdefault("cast_shadow", False)
    kwargs.setdefault("receive_shadow", False)
    return scene.add_mesh_simple(
        name, np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32),
        color=color, opacity=opacity, flat_shading=True, side="front", **kwargs)


Part = tuple[trimesh.Trimesh, tuple[int, int, int], float | None]
"""A static mesh in MCS, its sRGB colour and its opacity (None: opaque)."""


def baked_shade(normals: np.ndarray) -> np.ndarray:
    """Brightness (0..1) of faces with unit ``normals`` (n, 3): sky light, more from above,
    plus the main light from :data:`LIGHT_DIRECTION`; a face up is its full colour."""
    sky = 0.5 * (1.0 + normals[:, 1])
    sun = np.clip(normals @ LIGHT_DIRECTION, 0.0, None)
    return np.clip(0.42 + 0.22 * sky + 0.36 * sun, 0.0, 1.0)


def _linear(rgb: tuple[int, int, int]) -> np.ndarray:
    """sRGB 0..255 -> linear 0..1 (glTF vertex colours are linear)."""
    c = np.asarray(rgb, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def unlit_glb(parts: Sequence[Part]) -> bytes:
    """One binary glTF of static ``parts``, unlit (``KHR_materials_unlit``: three.js draws it
    with its basic material) with flat per-face colours from :func:`baked_shade`.

    One primitive per opacity: the opaque parts are one draw call, the translucent ones of an
    opacity another (blended in one go: their overlaps are not sorted, which a light tint of
    walls does not show).
    """
    groups: dict[float | None, list[Part]] = {}
    for part in parts:
        groups.setdefault(part[2], []).append(part)
    blob = bytearray()
    views: list[dict[str, Any]] = []
    accessors: list[dict[str, Any]] = []

    def accessor(values: np.ndarray, bounds: bool) -> int:
        data = np.ascontiguousarray(values, dtype="<f4").tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data),
                      "target": 34962})  # ARRAY_BUFFER
        blob.extend(data)
        acc: dict[str, Any] = {"bufferView": len(views) - 1, "componentType": 5126,  # FLOAT
                               "count": int(values.shape[0]), "type": "VEC3"}
        if bounds:
            acc["min"] = values.min(axis=0).tolist()
            acc["max"] = values.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    primitives = []
    materials: list[dict[str, Any]] = []
    for opacity in sorted(groups, key=lambda o: -1.0 if o is None else o):
        positions, colours = [], []
        for mesh, rgb, _ in groups[opacity]:
            positions.append(np.asarray(mesh.vertices)[np.asarray(mesh.faces)].reshape(-1, 3))
            shade = baked_shade(np.asarray(mesh.face_normals))
            colours.append(np.repeat(_linear(rgb)[None, :] * shade[:, None], 3, axis=0))
        material: dict[str, Any] = {
            "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, opacity or 1.0],
                                     "metallicFactor": 0.0},
            "extensions": {"KHR_materials_unlit": {}}}
        if opacity is not None:
            material["alphaMode"] = "BLEND"
        materials.append(material)
        primitives.append({"attributes": {
            "POSITION": accessor(np.concatenate(positions), bounds=True),
            "COLOR_0": accessor(np.concatenate(colours), bounds=False)},
            "material": len(materials) - 1, "mode": 4})  # TRIANGLES
    doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_materials_unlit"],
           "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": primitives}], "materials": materials,
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(blob)}]}
    head = json.dumps(doc, separators=(",", ":")).encode()
    head += b" " * (-len(head) % 4)
    body = bytes(blob) + b"\0" * (-len(blob) % 4)
    return b"".join((struct.pack("<III", 0x46546C67, 2, 28 + len(head) + len(body)),  # glTF
                     struct.pack("<II", len(head), 0x4E4F534A), head,  # JSON
                     struct.pack("<II", len(body), 0x004E4942), body))  # BIN


AXIS_COLORS = ((204, 0, 0), (0, 204, 0), (0, 0, 204))
"""x, y, z axis colours of a drawn frame (viser's)."""


def axes_parts(length: float, radius: float, pose: np.ndarray | None = None,
               origin: tuple[int, int, int] = (236, 236, 0)) -> list[Part]:
    """A coordinate frame as square bars along its x, y, z and a cube at its origin, posed
    by ``pose`` (4, 4) (default: identity).

    36 triangles a frame, against about a thousand in viser's frame (a sphere and three
    cylinders), which a software renderer has to set up one by one.
    """
    w = 2.0 * radius
    parts: list[Part] = [(meshes.box((2.0 * w, 2.0 * w, 2.0 * w), (0.0, 0.0, 0.0)), origin, None)]
    for k, colour in enumerate(AXIS_COLORS):
        ex, ey, ez = (length if i == k else w for i in range(3))
        cx, cy, cz = (length / 2.0 if i == k else 0.0 for i in range(3))
        parts.append((meshes.box((ex, ey, ez), (cx, cy, cz)), colour, None))
    if pose is not None:
        for mesh, _, _ in parts:
            mesh.apply_transform(pose)
    return parts


def _static(scene: viser.SceneApi, name: str, parts: Sequence[Part], visible: bool = True,
            pose: np.ndarray | None = None) -> viser.GlbHandle:
    """A node of ``parts`` (:func:`unlit_glb`), at ``pose`` (4, 4) in its parent."""
    pose = np.eye(4) if pose is None else pose
    return scene.add_glb(name, unlit_glb(parts), visible=visible, cast_shadow=False,
                         receive_shadow=False, position=pose[:3, 3], wxyz=wxyz(pose[:3, :3]))


MEDIA = ("spray", "rinse", "air", "dryer", "ultrasonic")
"""A chamber's outputs drawn while on (``<medium>.<chamber>`` in the state's ``io``)."""


def media_parts(place: Place) -> dict[str, list[Part]]:
    """What each medium of a chamber looks like while on (:data:`MEDIA`; a chamber without
    nozzles has no jets): translucent, so that the part inside stays visible."""
    out: dict[str, list[Part]] = {}
    jets = meshes.spray_jets(place)
    if jets is not None:
        out["spray"] = [(jets, (235, 248, 255), 0.55)]
        out["rinse"] = [(jets.copy(), (110, 190, 255), 0.5)]
    air = meshes.air_jets(place)
    if air is not None:
        out["air"] = [(air, (250, 250, 250), 0.35)]
    out["dryer"] = [(meshes.chamber_volume(place), (255, 140, 40), 0.18)]
    out["ultrasonic"] = [(meshes.chamber_volume(place, 0.3), (120, 200, 255), 0.3)]
    return out


def media_on(program_chamber: str | None, program_spray: Any,
             io: Mapping[str, Any] | None) -> set[tuple[str, str]]:
    """``(medium, chamber)`` pairs on: the ``io`` outputs that are on, and the spray of the
    chamber a running recipe is in while its ``spray`` field is on (bool, or a mapping of
    valve states)."""
    on = {(name.partition(".")[0], name.partition(".")[2]) for name, value in
          dict(io or {}).items() if value is True and name.partition(".")[0] in MEDIA}
    spray = (any(bool(v) for v in program_spray.values()) if isinstance(program_spray, Mapping)
             else bool(program_spray))
    if spray and program_chamber:
        on.add(("spray", program_chamber))
    return on



def gripper_length(p: RobotParams) -> float:
    """Length of the drawn gripper along the platform z [m]: the mounted tool's z
    (``robot.yaml`` ``tool``, the example recipes' gripper)."""
    return float(p.tool[2])


def part_offset(p: RobotParams) -> float:
    """Where the carried part's node sits along the platform z [m]: 30 mm inside the
    gripper's tip."""
    return gripper_length(p) - 0.03

class CellView:
    """Static line geometry, PCS frames and the chambers' live state (spray, rinse, air,
    dryer, ultrasonic; time inside)."""

    def __init__(self, scene: viser.SceneApi, cell: Cell) -> None:
        self.cell = cell
        self._media: dict[tuple[str, str], viser.GlbHandle] = {}
        self._labels: dict[str, viser.LabelHandle] = {}
        self._texts: dict[str, str] = {}
        self._active: str | None = None
        self._entered_t = 0.0
        parts: list[Part] = [(meshes.structure(cell, "floor"), (205, 205, 200), None),
                             (meshes.structure(cell, "belt"), meshes.DARK, None)]
        for name, place in cell.places.items():
            parts.append((meshes.place_walls(place), meshes.place_color(place), 0.45))
            if place.kind == "station":
                parts.append((meshes.station_table(place), meshes.STEEL, None))
            noz = meshes.nozzles(place)
            if noz is not None:
                parts.append((noz, meshes.DARK, None))
            if place.kind == "chamber":
                for medium, look in media_parts(place).items():
                    self._media[(medium, name)] = _static(scene, f"/cell/{name}/{medium}", look,
                                                          visible=False)
            top = place.top_centre
            self._labels[name] = scene.add_label(
                f"/cell/{name}/label", f"{name} ({place.kind})",
                position=(top[0], cell.free_above_y + 0.15, top[2]), anchor="bottom-center",
                font_screen_scale=1.1)
        if cell.places:
            parts += [(meshes.structure(cell, "barrier"), (120, 160, 190), 0.18),
                      (meshes.barrier_seals(cell), meshes.DARK, None)]
            zs = [v for pl in cell.places.values() for v in pl.z]
            scene.add_label("/cell/barrier_label", "waterproof barrier, sealed slot",
                            position=(-1.9, cell.barrier_y + 0.02, min(zs)), anchor="bottom-left",
                            font_screen_scale=0.8)
        # the MCS and PCS frames are static too: drawn in the same node
        parts += axes_parts(0.5, 0.012)
        scene.add_label("/frames/mcs_label", "MCS (x across, y up, z along the belt)",
                        position=(0.05, -0.05, 0.05), font_screen_scale=0.8)
        for fname, frame in cell.frames.items():
            m = frame.matrix
            parts += axes_parts(0.18, 0.007, m)
            scene.add_label(f"/frames/pcs_{fname}_label", f"PCS {fname}",
                            position=m[:3, 3] + m[:3, :3] @ np.full(3, 0.02),
                            font_screen_scale=0.7)
        _static(scene, "/cell/static", parts)

    def update_program(self, t: float, chamber: str | None, spray: Any,
                       io: Mapping[str, Any] | None = None) -> None:
        """Show the media that are on, and the time spent in the active chamber.

        Args:
            t: state time [s].
            chamber: name of the chamber the running recipe is in, or None.
            spray: the program's ``spray`` field (bool, or a mapping of valve states).
            io: the state's ``io`` field (signal name -> state), None without a line model.
        """
        if chamber != self._active:
            self._active = chamber
            self._entered_t = t
        on = media_on(chamber, spray, io)
        for key, handle in self._media.items():
            handle.visible = key in on  # viser sends only a change
        for name, label in self._labels.items():
            place = self.cell.places[name]
            media = [m for m in MEDIA if (m, name) in on]
            text = f"{name} ({place.kind})"
            if name == chamber:
                text += (f": {'spray on' if ('spray', name) in on else 'spray off'}, "
                         f"{max(0.0, t - self._entered_t):.0f} s inside")
                media = [m for m in media if m != "spray"]
            if media:
                text += f" | {', '.join(media)} on"
            if self._texts.get(name) != text:
                self._texts[name] = text
                label.text = text


class RobotView:
    """The robot's nodes in one scene; :meth:`update` poses them from a :class:`RobotPose`.

    Every part is a child of the carriage node (which only translates, along the belt), posed
    relative to it: moving the belt axis alone moves that node alone.
    """

    def __init__(self, scene: viser.SceneApi, p: RobotParams, prefix: str = "/robot",
                 opacity: float | None = None, tint: tuple[int, int, int] | None = None) -> None:
        self.p = p
        self.prefix = prefix
        self._scene = scene

        def col(c: tuple[int, int, int]) -> tuple[int, int, int]:
            return tint or c

        root = f"{prefix}/carriage"
        self.carriage = _mesh(scene, root, meshes.carriage(), col(meshes.DARK), opacity)
        _mesh(scene, f"{root}/column", meshes.arm_column(p), col(meshes.ROBOT_COLOR), opacity)
        widths = (0.14, 0.11, 0.08, 0.06)
        lengths = (p.L2, p.L3, p.L4, p.L5)
        self.links = [
            _mesh(scene, f"{root}/link{i + 2}", meshes.planar_link(length, width),
                  col(meshes.ROBOT_COLOR), opacity)
            for i, (length, width) in enumerate(zip(lengths, widths, strict=True))]
        self.pm_base = _mesh(scene, f"{root}/pm_base", meshes.pm_base_plate(p),
                             col(meshes.DARK), opacity)
        lo = min(a.min_position for a in p.axes[4:7])
        hi = max(a.max_position for a in p.axes[4:7])
        base, _ = p.pm_vertices
        self.sliders = []
        for i, (bx, by) in enumerate(base):
            _mesh(scene, f"{root}/pm_base/rail{i + 1}", meshes.actuator_rail((lo, hi)),
                  col(meshes.STEEL), opacity, position=(bx, by, 0.0))
            self.sliders.append(_mesh(scene, f"{root}/pm_base/slider{i + 1}",
                                      meshes.actuator_slider(), col(meshes.ROBOT_COLOR), opacity,
                                      position=(bx, by, 0.0)))
        self.wrist_links = [
            _mesh(scene, f"{root}/wrist_link{i + 1}", meshes.rod(1.0, 0.008), col(meshes.STEEL),
                  opacity) for i in range(3)]
        self.platform = _mesh(scene, f"{root}/platform", meshes.platform_plate(p),
                              col(meshes.ROBOT_COLOR), opacity)
        if gripper_length(p) > 0.0:
            _mesh(scene, f"{root}/platform/gripper", meshes.gripper(gripper_length(p)),
                  col(meshes.DARK), opacity)
        self.part = _mesh(scene, f"{root}/platform/part", meshes.part(), col(PART_COLOR),
                          opacity, position=(0.0, 0.0, part_offset(p)))
        """The part carried (shown while the line has it in the gripper, :mod:`part`)."""
        self.tcp = _static(scene, f"{root}/tcp", axes_parts(0.12, 0.006))
        self._b_local = np.array(base)

    def update(self, pose: RobotPose) -> None:
        """Move every node to ``pose`` (viser sends only the poses that changed)."""
        origin = pose.carriage
        self.carriage.position = origin
        for k, link in enumerate(self.links):
            link.position = pose.joints[k] - origin
            link.wxyz = wxyz(link_rotation(float(pose.link_angles[k])))
        self.pm_base.position = pose.pm_base[:3, 3] - origin
        self.pm_base.wxyz = wxyz(pose.pm_base[:3, :3])
        # C_i in the base frame: (B_i, l_i); recover l_i from the tips for the slider positions
        local_tips = (pose.actuator_tips - pose.pm_base[:3, 3]) @ pose.pm_base[:3, :3]
        for k, slider in enumerate(self.sliders):
            slider.position = local_tips[k]
        for k, rod_handle in enumerate(self.wrist_links):
            pos, q, length = segment_pose(pose.actuator_tips[k], pose.platform_vertices[k])
            rod_handle.position = pos - origin
            rod_handle.wxyz = q
            rod_handle.scale = (1.0, 1.0, max(length, 1e-6))
        self.platform.position = pose.platform[:3, 3] - origin
        self.platform.wxyz = wxyz(pose.platform[:3, :3])
        self.tcp.position = pose.tcp[:3, 3] - origin
        self.tcp.wxyz = wxyz(pose.tcp[:3, :3])

    def set_visible(self, visible: bool) -> None:
        """Show or hide the whole robot."""
        for handle in (self.carriage, *self.links, self.pm_base, *self.sliders,
                       *self.wrist_links, self.platform, self.tcp):
            handle.visible = visible


def _polyline(points: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N - 1, 2, 3) segments."""
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


class PathView:
    """Planned path (before it runs), recipe preview and the TCP trail (while it runs).

    The trail is a row of line-segment nodes of up to :data:`TRAIL_CHUNK` points each (each
    starts at the last point of the one before): a flush sends the last, growing chunk only.
    """

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self._lock = threading.Lock()
        self._handles: dict[str, viser.LineSegmentsHandle] = {}
        self._trail: deque[_TrailChunk] = deque()
        """The trail's chunks, oldest first; the last one grows."""
        self._trail_serial = 0
        self._motion_id: Any = None

    def _set(self, key: str, points_m: np.ndarray | None, color: tuple[int, int, int],
             thickness: float) -> None:
        with self._lock:
            old = self._handles.pop(key, None)
            if old is not None:
                old.remove()
            if points_m is None or len(points_m) < 2:
                return
            self._handles[key] = self._scene.add_line_segments(
                f"/paths/{key}", _polyline(np.asarray(points_m, dtype=float)), color,
                thickness=thickness, thickness_units="screen")

    def set_planned(self, path_mm: Sequence[Sequence[float]] | None) -> None:
        """Draw the planned TCP path of the current move or recipe ([x, y, z] in mm, MCS)."""
        pts = None if not path_mm else np.asarray(path_mm, dtype=float)[:, :3] / 1000.0
        self._set("planned", pts, (0, 170, 255), 3.0)

    def set_preview(self, path_mm: Sequence[Sequence[float]] | None) -> None:
        """Draw a recipe's whole path as previewed before running ([x, y, z] mm, MCS)."""
        pts = None if not path_mm else np.asarray(path_mm, dtype=float)[:, :3] / 1000.0
        self._set("preview", pts, (170, 0, 220), 2.5)

    def add_trail(self, position_m: np.ndarray, motion_id: Any) -> None:
        """Add a TCP position to the trail; a new motion starts a new trail."""
        if motion_id != self._motion_id:
            self._motion_id = motion_id
            self._clear_trail()
        last = self._trail[-1].points[-1] if self._trail else None
        if last is not None and np.linalg.norm(last - position_m) < TRAIL_MIN_STEP:
            return
        if not self._trail or len(self._trail[-1].points) >= TRAIL_CHUNK:
            self._trail.append(_TrailChunk([] if last is None else [last]))
        self._trail[-1].points.append(np.array(position_m, dtype=float))
        while len(self._trail) > 1 and sum(len(c.points) for c in self._trail) > TRAIL_POINTS:
            old = self._trail.popleft()
            if old.node is not None:
                old.node.remove()

    def _clear_trail(self) -> None:
        for chunk in self._trail:
            if chunk.node is not None:
                chunk.node.remove()
        self._trail.clear()

    def flush_trail(self) -> None:
        """Send the trail's chunks that grew (called at a few Hz: the last one, or the last
        two when one has just been filled)."""
        for chunk in reversed(self._trail):
            if chunk.sent == len(chunk.points):
                break
            chunk.sent = len(chunk.points)
            if chunk.sent < 2:
                continue
            segments = _polyline(np.array(chunk.points))
            if chunk.node is None:
                self._trail_serial += 1
                chunk.node = self._scene.add_line_segments(
                    f"/paths/trail/{self._trail_serial}", segments, (235, 60, 40),
                    thickness=3.0, thickness_units="screen")
            else:
                chunk.node.points = segments


@dataclass
class _TrailChunk:
    """Up to :data:`TRAIL_CHUNK` consecutive TCP positions of the trail and their node."""

    points: list[np.ndarray]
    """TCP positions [m] (the first one is the last of the chunk before)."""
    node: viser.LineSegmentsHandle | None = None
    """Its line-segment node, once it has two points and was flushed."""
    sent: int = 0
    """How many points the node shows."""


class PointsView:
    """Taught points as labelled frames (at their X position and wrist orientation)."""

    def __init__(self, scene: viser.SceneApi, p: RobotParams, cell: Cell) -> None:
        self._scene = scene
        self.p = p
        self.cell = cell
        self._nodes: dict[str, tuple[viser.GlbHandle, viser.LabelHandle]] = {}
        self._key: tuple[Any, ...] = ()

    def pose_of(self, point: Mapping[str, Any]) -> np.ndarray | None:
        """MCS pose (4, 4) [m] of a point as the API lists it, or None if it cannot be drawn."""
        frame = str(point.get("frame", "MCS")).upper()
        values = point.get("values", point.get("joints", point.get("X")))
        if isinstance(values, Mapping):
            values = list(values.values())
        if values is None or len(values) != 7:
            return None
        try:
            if frame == "ACS":
                x = forward_kinematics(joints_from_display(list(values)), self.p)
            else:
                x = x_from_display(list(values))
                if frame == "PCS":
                    x = x_to_mcs(x, self.cell.frame(str(point.get("pcs"))))
            pose = tcp_pose(np.concatenate([x[:3], x[3:]]), self.p.with_tool((0.0,) * 6))
        except ValueError:
            return None
        return pose

    def update(self, points: Sequence[Mapping[str, Any]]) -> None:
        """Show exactly ``points`` (a list as returned by ``list_points``)."""
        key = tuple((str(pt.get("name")), str(pt.get("frame")), str(pt.get("pcs")),
                     str(pt.get("values", pt.get("joints", pt.get("X"))))) for pt in points)
        if key == self._key:
            return
        self._key = key
        for frame_h, label_h in self._nodes.values():
            label_h.remove()
            frame_h.remove()
        self._nodes.clear()
        for pt in points:
            name = str(pt.get("name"))
            pose = self.pose_of(pt)
            if pose is None:
                continue
            safe = "".join(ch if ch.isalnum() or ch in "_-." else "_" for ch in name)
            fh = _static(self._scene, f"/points/{safe}",
                         axes_parts(0.08, 0.004, origin=(255, 200, 0)), pose=pose)
            where = str(pt.get("frame"))
            if where.upper() == "PCS":
                where = f"PCS {pt.get('pcs')}"
            lh = self._scene.add_label(f"/points/{safe}/label", f"{name} [{where}]",
                                       position=(0.0, 0.03, 0.0), font_screen_scale=0.7)
            self._nodes[name] = (fh, lh)


def state_arrays(state: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    """Measured joints and X from a state publication, in SI (m, rad).

    Returns:
        ``(theta, x)``; ``x`` is None when the state carries no X.
    """
    theta = joints_from_display(list(state["joints"]))
    x_raw = state.get("X")
    x = None if x_raw is None or len(x_raw) != 7 else x_from_display(list(x_raw))
    return theta, x


HALT_COLOR = (224, 49, 49)
"""Colour of the mark between a halted jog's nearest body point and obstacle point."""


class HaltMark:
    """The nearest pair of a jog the cell halted (the state's ``jog_pair_mm``): a red line
    from the robot's body to the obstacle, a dot at each end; hidden otherwise."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self.line: viser.LineSegmentsHandle | None = None
        self.dots = [scene.add_icosphere(f"/halt/dot{i}", radius=0.025, color=HALT_COLOR,
                                         subdivisions=1, cast_shadow=False,
                                         receive_shadow=False, visible=False)
                     for i in range(2)]
        self.shown: list[list[float]] | None = None
        """The pair drawn [mm], None when hidden."""

    def update(self, pair: Any) -> None:
        """Show ``pair`` (two points in mm) or hide the mark (None)."""
        if pair == self.shown:
            return
        try:
            ends = np.asarray(pair, dtype=float).reshape(2, 3) / 1e3 if pair else None
        except (TypeError, ValueError):
            ends = None
        self.shown = pair if ends is not None else None
        if ends is None:
            for dot in self.dots:
                dot.visible = False
            if self.line is not None:
                self.line.visible = False
            return
        for dot, end in zip(self.dots, ends, strict=True):
            dot.position = tuple(end)
            dot.visible = True
        if self.line is not None:
            self.line.remove()
        self.line = self._scene.add_line_segments("/halt/line", ends[None], HALT_COLOR,
                                                  thickness=6.0, thickness_units="screen")


class SceneView:
    """The shared scene: cell, robot, paths, taught points; fed from state publications."""

    def __init__(self, server: viser.ViserServer, p: RobotParams, cell: Cell) -> None:
        self.server = server
        self.p = p
        self.cell = cell
        scene = server.scene
        scene.set_up_direction("+y")
        # image-based lighting and shadow maps cost most of a frame on a pendant without a GPU
        # (software WebGL): plain lights keep the view fluid and the hold-to-run timers on time
        scene.configure_environment_map(None)
        scene.configure_default_lights(cast_shadow=False)
        scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255),
                                   ground_color=(150, 150, 140), intensity=1.6)
        scene.world_axes.visible = False
        self.cells = CellView(scene, cell)
        self.robot = RobotView(scene, p)
        self.paths = PathView(scene)
        self.points = PointsView(scene, p, cell)
        self.part = PartView(scene, cell, self.robot.part)
        self.halt = HaltMark(scene)
        self.updates = 0
        """Number of state publications the scene was posed from."""
        self._pose: RobotPose | None = None
        self._pose_key: tuple[bytes, bytes | None] | None = None
        self._last_t: Any = None
        self._last_trail_flush = 0.0
        self._last_path: Any = None

    def apply_state(self, state: Mapping[str, Any]) -> bool:
        """Pose the robot from one state publication; returns True if the scene changed."""
        t = state.get("t")
        if t is not None and t == self._last_t:
            return False
        self._last_t = t
        try:
            theta, x = state_arrays(state)
            pose, belt_only = self._robot_pose(theta, x)
        except (KeyError, TypeError, ValueError):
            return False
        program = state.get("program") or {}
        with self.server.atomic():
            if belt_only:  # the parts hang below the carriage: they move with it
                self.robot.carriage.position = pose.carriage
            else:
                self.robot.update(pose)
            if "path_mm" in program and program.get("path_mm") != self._last_path:
                self._last_path = program.get("path_mm")
                self.paths.set_planned(self._last_path)
            if state.get("state") == "moving":
                self.paths.add_trail(pose.tcp[:3, 3], (program.get("motion_id"),
                                                       program.get("recipe")))
            self.cells.update_program(float(t or 0.0), program.get("chamber"),
                                      program.get("spray", False), state.get("io"))
            self.part.update(state.get("line"))
            self.halt.update(state.get("jog_pair_mm"))
        now = time.monotonic()
        if now - self._last_trail_flush > 0.25:
            self._last_trail_flush = now
            self.paths.flush_trail()
        # send it now: viser otherwise holds a window up to 1/60 s after the last one, which
        # drops every other pose of a 50 Hz state stream
        self.server.flush()
        self.updates += 1
        return True


    def _robot_pose(self, theta: np.ndarray, x: np.ndarray | None) -> tuple[RobotPose, bool]:
        """The robot's pose at ``theta`` (and measured ``x``), and whether only ``d1`` changed
        since the last full pose: then (a belt jog) it is that one moved along the belt,
        without the kinematics."""
        key = (theta[1:].tobytes(), None if x is None else x[4:].tobytes())
        if self._pose is not None and key == self._pose_key:
            dz = float(theta[0]) - float(self._pose.carriage[2])
            return along_belt(self._pose, dz), True
        pose = robot_pose(theta, self.p, x)
        self._pose, self._pose_key = pose, key
        return pose, False


def default_camera(server: viser.ViserServer) -> None:
    """Initial view: from the belt's +x side, slightly above, over the whole line."""
    cam = server.initial_camera
    cam.position = (2.3, 2.0, -1.2)
    cam.look_at = (-0.5, 0.5, 1.3)
    cam.up = (0.0, 1.0, 0.0)
