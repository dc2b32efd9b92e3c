"""The 3D view: the degreasing line, the robot posed from the measured joints, frames, paths.

Everything shared by all browsers lives in ``server.scene`` (one broadcast per update); the
jog ghost and the target gizmo are per browser (``client.scene``, see :mod:`server.hmi.jog`).
All positions in the scene are SI (m) in MCS; viser's up direction is +y, as in MCS.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import trimesh
import viser

from agebot_core.frames import Cell, x_to_mcs
from agebot_core.kinematics import forward_kinematics, tcp_pose
from agebot_core.params import RobotParams
from agebot_core.units import joints_from_display, x_from_display
from server.hmi import meshes
from server.hmi.robot_model import RobotPose, link_rotation, robot_pose, segment_pose, wxyz

GRIPPER_LENGTH = 0.12
"""Length of the drawn gripper along the platform z [m] (the recipes' tool is 120 mm)."""
TRAIL_POINTS = 4000
"""Most TCP positions kept in the trail."""
TRAIL_MIN_STEP = 0.002
"""A TCP position closer than this to the last one is not added to the trail [m]."""


def _mesh(scene: viser.SceneApi, name: str, mesh: trimesh.Trimesh, color: tuple[int, int, int],
          opacity: float | None = None, **kwargs: Any) -> viser.MeshHandle:
    kwargs.setdefault("cast_shadow", False)
    kwargs.setdefault("receive_shadow", False)
    return scene.add_mesh_simple(
        name, np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32),
        color=color, opacity=opacity, flat_shading=True, side="front", **kwargs)


class CellView:
    """Static line geometry, PCS frames and the chambers' live state (spray, time inside)."""

    def __init__(self, scene: viser.SceneApi, cell: Cell) -> None:
        self.cell = cell
        self._spray: dict[str, viser.MeshHandle] = {}
        self._labels: dict[str, viser.LabelHandle] = {}
        self._active: str | None = None
        self._entered_t = 0.0
        fl = meshes.floor(cell)
        _mesh(scene, "/cell/floor", fl, (205, 205, 200))
        _mesh(scene, "/cell/belt", meshes.belt_rail(cell, float(fl.bounds[1][1])), meshes.DARK)
        for name, place in cell.places.items():
            color = meshes.place_color(place)
            _mesh(scene, f"/cell/{name}/walls", meshes.place_walls(place), color, opacity=0.45)
            if place.kind == "station":
                _mesh(scene, f"/cell/{name}/table", meshes.station_table(place), meshes.STEEL)
            noz = meshes.nozzles(place)
            if noz is not None:
                _mesh(scene, f"/cell/{name}/nozzles", noz, meshes.DARK)
            jets = meshes.spray_jets(place)
            if jets is not None:
                self._spray[name] = _mesh(scene, f"/cell/{name}/spray", jets, (235, 248, 255),
                                          opacity=0.55, visible=False)
            top = place.top_centre
            self._labels[name] = scene.add_label(
                f"/cell/{name}/label", f"{name} ({place.kind})",
                position=(top[0], cell.free_above_y + 0.15, top[2]), anchor="bottom-center",
                font_screen_scale=1.1)
        if cell.places:
            _mesh(scene, "/cell/barrier", meshes.barrier(cell), (120, 160, 190), opacity=0.18)
            _mesh(scene, "/cell/barrier_seals", meshes.barrier_seals(cell), meshes.DARK)
            zs = [v for pl in cell.places.values() for v in pl.z]
            scene.add_label("/cell/barrier_label", "waterproof barrier, sealed slot",
                            position=(-1.9, cell.barrier_y + 0.02, min(zs)), anchor="bottom-left",
                            font_screen_scale=0.8)
        scene.add_frame("/frames/mcs", axes_length=0.5, axes_radius=0.012)
        scene.add_label("/frames/mcs/label", "MCS (x across, y up, z along the belt)",
                        position=(0.05, -0.05, 0.05), font_screen_scale=0.8)
        for fname, frame in cell.frames.items():
            m = frame.matrix
            scene.add_frame(f"/frames/pcs/{fname}", axes_length=0.18, axes_radius=0.007,
                            position=m[:3, 3], wxyz=wxyz(m[:3, :3]))
            scene.add_label(f"/frames/pcs/{fname}/label", f"PCS {fname}",
                            position=(0.02, 0.02, 0.02), font_screen_scale=0.7)

    def update_program(self, t: float, chamber: str | None, spray: Any) -> None:
        """Show the spray of the active chamber and the time spent in it.

        Args:
            t: state time [s].
            chamber: name of the chamber the running recipe is in, or None.
            spray: the program's ``spray`` field (bool, or a mapping of valve states).
        """
        if chamber != self._active:
            if self._active in self._labels:
                pl = self.cell.places[self._active]
                self._labels[self._active].text = f"{self._active} ({pl.kind})"
            self._active = chamber
            self._entered_t = t
        on = bool(any(bool(v) for v in spray.values()) if isinstance(spray, Mapping) else spray)
        for name, handle in self._spray.items():
            handle.visible = on and name == chamber
        if chamber in self._labels:
            pl = self.cell.places[chamber]
            state = "spray on" if on else "spray off"
            self._labels[chamber].text = (f"{chamber} ({pl.kind}): {state}, "
                                          f"{max(0.0, t - self._entered_t):.0f} s inside")


class RobotView:
    """The robot's nodes in one scene; :meth:`update` poses them from a :class:`RobotPose`."""

    def __init__(self, scene: viser.SceneApi, p: RobotParams, prefix: str = "/robot",
                 opacity: float | None = None, tint: tuple[int, int, int] | None = None) -> None:
        self.p = p
        self.prefix = prefix
        self._scene = scene
        def col(c):
            return (tint or c)
        self.carriage = _mesh(scene, f"{prefix}/carriage", meshes.carriage(), col(meshes.DARK),
                              opacity)
        _mesh(scene, f"{prefix}/carriage/column", meshes.arm_column(p), col(meshes.ROBOT_COLOR),
              opacity)
        widths = (0.14, 0.11, 0.08, 0.06)
        lengths = (p.L2, p.L3, p.L4, p.L5)
        self.links = [
            _mesh(scene, f"{prefix}/link{i + 2}", meshes.planar_link(length, width),
                  col(meshes.ROBOT_COLOR), opacity)
            for i, (length, width) in enumerate(zip(lengths, widths, strict=True))]
        self.pm_base = _mesh(scene, f"{prefix}/pm_base", meshes.pm_base_plate(p),
                             col(meshes.DARK), opacity)
        lo = min(a.min_position for a in p.axes[4:7])
        hi = max(a.max_position for a in p.axes[4:7])
        base, _ = p.pm_vertices
        self.sliders = []
        for i, (bx, by) in enumerate(base):
            _mesh(scene, f"{prefix}/pm_base/rail{i + 1}", meshes.actuator_rail((lo, hi)),
                  col(meshes.STEEL), opacity, position=(bx, by, 0.0))
            self.sliders.append(_mesh(scene, f"{prefix}/pm_base/slider{i + 1}",
                                      meshes.actuator_slider(), col(meshes.ROBOT_COLOR), opacity,
                                      position=(bx, by, 0.0)))
        self.wrist_links = [
            _mesh(scene, f"{prefix}/wrist_link{i + 1}", meshes.rod(1.0, 0.008), col(meshes.STEEL),
                  opacity) for i in range(3)]
        self.platform = _mesh(scene, f"{prefix}/platform", meshes.platform_plate(p),
                              col(meshes.ROBOT_COLOR), opacity)
        _mesh(scene, f"{prefix}/platform/gripper", meshes.gripper(GRIPPER_LENGTH),
              col(meshes.DARK), opacity)
        _mesh(scene, f"{prefix}/platform/part", meshes.part(), col((120, 125, 135)), opacity,
              position=(0.0, 0.0, GRIPPER_LENGTH - 0.03))
        self.tcp = scene.add_frame(f"{prefix}/tcp", axes_length=0.12, axes_radius=0.006)
        self._b_local = np.array(base)

    def update(self, pose: RobotPose) -> None:
        """Move every node to ``pose``."""
        self.carriage.position = pose.carriage
        for k, link in enumerate(self.links):
            link.position = pose.joints[k]
            link.wxyz = wxyz(link_rotation(float(pose.link_angles[k])))
        self.pm_base.position = pose.pm_base[:3, 3]
        self.pm_base.wxyz = wxyz(pose.pm_base[:3, :3])
        # C_i in the base frame: (B_i, l_i); recover l_i from the tips for the slider positions
        local_tips = (pose.actuator_tips - pose.pm_base[:3, 3]) @ pose.pm_base[:3, :3]
        for k, slider in enumerate(self.sliders):
            slider.position = local_tips[k]
        for k, rod_handle in enumerate(self.wrist_links):
            pos, q, length = segment_pose(pose.actuator_tips[k], pose.platform_vertices[k])
            rod_handle.position = pos
            rod_handle.wxyz = q
            rod_handle.scale = (1.0, 1.0, max(length, 1e-6))
        self.platform.position = pose.platform[:3, 3]
        self.platform.wxyz = wxyz(pose.platform[:3, :3])
        self.tcp.position = pose.tcp[:3, 3]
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
    """Planned path (before it runs), recipe preview and the TCP trail (while it runs)."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self._lock = threading.Lock()
        self._handles: dict[str, viser.LineSegmentsHandle] = {}
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._trail_dirty = False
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
            self._trail.clear()
            self._trail_dirty = True
        if self._trail and np.linalg.norm(self._trail[-1] - position_m) < TRAIL_MIN_STEP:
            return
        self._trail.append(np.array(position_m, dtype=float))
        self._trail_dirty = True

    def flush_trail(self) -> None:
        """Send the trail if it changed (called at a few Hz: it is the heaviest node)."""
        if not self._trail_dirty:
            return
        self._trail_dirty = False
        pts = np.array(self._trail) if len(self._trail) >= 2 else None
        self._set("trail", pts, (235, 60, 40), 3.0)


class PointsView:
    """Taught points as labelled frames (at their X position and wrist orientation)."""

    def __init__(self, scene: viser.SceneApi, p: RobotParams, cell: Cell) -> None:
        self._scene = scene
        self.p = p
        self.cell = cell
        self._nodes: dict[str, tuple[viser.FrameHandle, viser.LabelHandle]] = {}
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
            fh = self._scene.add_frame(f"/points/{safe}", axes_length=0.08, axes_radius=0.004,
                                       origin_color=(255, 200, 0), position=pose[:3, 3],
                                       wxyz=wxyz(pose[:3, :3]))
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
        self.updates = 0
        """Number of robot pose updates sent (the scene update counter)."""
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
            pose = robot_pose(theta, self.p, x)
        except (KeyError, TypeError, ValueError):
            return False
        program = state.get("program") or {}
        with self.server.atomic():
            self.robot.update(pose)
            if "path_mm" in program and program.get("path_mm") != self._last_path:
                self._last_path = program.get("path_mm")
                self.paths.set_planned(self._last_path)
            if state.get("state") == "moving":
                self.paths.add_trail(pose.tcp[:3, 3], (program.get("motion_id"),
                                                       program.get("recipe")))
            self.cells.update_program(float(t or 0.0), program.get("chamber"),
                                      program.get("spray", False))
        now = time.monotonic()
        if now - self._last_trail_flush > 0.25:
            self._last_trail_flush = now
            self.paths.flush_trail()
        # send it now: viser otherwise holds a window up to 1/60 s after the last one, which
        # drops every other pose of a 50 Hz state stream
        self.server.flush()
        self.updates += 1
        return True


def default_camera(server: viser.ViserServer) -> None:
    """Initial view: from the belt's +x side, slightly above, over the whole line."""
    cam = server.initial_camera
    cam.position = (2.3, 2.0, -1.2)
    cam.look_at = (-0.5, 0.5, 1.3)
    cam.up = (0.0, 1.0, 0.0)
