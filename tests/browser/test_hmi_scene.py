"""The 3D view's helpers without a browser: quaternions, belt moves, the unlit glTF of the
static line, the chunked TCP trail and the scene's belt-jog shortcut."""

from __future__ import annotations

import io
import json
import math
import struct
from typing import Any

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from agebot_core.kinematics import pm_inverse
from agebot_core.params import DEFAULT_PARAMS
from server.bus.config import load_cell_config
from server.bus.zenoh_session import free_port
from server.hmi import scene as scene_mod
from server.hmi.robot_model import along_belt, robot_pose, rotation_from_wxyz, wxyz
from server.hmi.scene import TRAIL_CHUNK, PathView, SceneView, axes_parts, unlit_glb

P = DEFAULT_PARAMS
angles = st.floats(-math.radians(140), math.radians(140))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 1e-3))
def test_wxyz_is_the_unit_quaternion_of_the_rotation(v: list[float]) -> None:
    q = np.array(v) / np.linalg.norm(v)
    matrix = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    out = wxyz(matrix)
    assert out[0] >= 0.0
    assert np.isclose(np.linalg.norm(out), 1.0)
    assert np.allclose(rotation_from_wxyz(out), matrix, atol=1e-9)


@pytest.mark.parametrize("matrix", [np.eye(3), np.diag([1.0, -1.0, -1.0]),
                                    np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])])
def test_wxyz_of_half_turns_and_identity(matrix: np.ndarray) -> None:
    assert np.allclose(rotation_from_wxyz(wxyz(matrix)), matrix)


@settings(max_examples=40, deadline=None)
@given(d1=st.floats(0.0, 6.0), dz=st.floats(-2.0, 2.0), t1=angles, t2=angles, t3=angles)
def test_along_belt_is_the_pose_of_the_moved_belt_axis(d1: float, dz: float, t1: float,
                                                       t2: float, t3: float) -> None:
    lengths = pm_inverse([0.1, -0.05, 0.2], P)
    theta = np.array([d1, t1, t2, t3, *lengths])
    moved = theta.copy()
    moved[0] += dz
    a, b = along_belt(robot_pose(theta, P), dz), robot_pose(moved, P)
    for field in ("carriage", "joints", "link_angles", "pm_base", "base_vertices",
                  "actuator_tips", "platform", "platform_vertices", "tcp", "x"):
        assert np.allclose(getattr(a, field), getattr(b, field), atol=1e-9), field


def _glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """The JSON and the binary chunk of a GLB, its framing checked."""
    magic, version, total = struct.unpack_from("<III", data, 0)
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    size, kind = struct.unpack_from("<II", data, 12)
    assert kind == 0x4E4F534A and size % 4 == 0
    doc: dict[str, Any] = json.loads(data[20:20 + size])
    bin_size, bin_kind = struct.unpack_from("<II", data, 20 + size)
    assert bin_kind == 0x004E4942 and bin_size >= doc["buffers"][0]["byteLength"]
    assert 28 + size + bin_size == len(data)
    return doc, data[28 + size:]


def _vec3(doc: dict[str, Any], blob: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    assert (acc["componentType"], acc["type"]) == (5126, "VEC3")
    return np.frombuffer(blob, dtype="<f4", count=3 * acc["count"],
                         offset=view["byteOffset"]).reshape(-1, 3)


def test_unlit_glb_holds_every_part_in_one_primitive_per_opacity() -> None:
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    parts = [(box, (200, 10, 10), None), (box.copy(), (10, 200, 10), 0.45),
             (box.copy(), (10, 10, 200), None)]
    data = unlit_glb(parts)
    doc, blob = _glb(data)
    assert "KHR_materials_unlit" in doc["extensionsUsed"]
    primitives = doc["meshes"][0]["primitives"]
    assert len(primitives) == 2
    opaque, glass = (doc["materials"][p["material"]] for p in primitives)
    assert "alphaMode" not in opaque and glass["alphaMode"] == "BLEND"
    assert glass["pbrMetallicRoughness"]["baseColorFactor"][3] == 0.45
    positions = _vec3(doc, blob, primitives[0]["attributes"]["POSITION"])
    colours = _vec3(doc, blob, primitives[0]["attributes"]["COLOR_0"])
    assert len(positions) == len(colours) == 2 * 36  # flat: three vertices a face, 12 a box
    # flat per face; a face looking up is brighter than one looking down
    faces, tints = positions.reshape(-1, 3, 3), colours.reshape(-1, 3, 3)
    assert np.all(tints == tints[:, :1])
    normals = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 0])
    up, down = tints[np.argmax(normals[:12, 1]), 0], tints[np.argmin(normals[:12, 1]), 0]
    assert up[0] > down[0] > 0.0 and colours.min() >= 0.0 and colours.max() <= 1.0
    loaded = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    assert sum(len(g.vertices) for g in loaded.geometry.values()) == 3 * 36


def test_axes_parts_put_each_bar_along_its_axis_of_the_pose() -> None:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    pose[:3, 3] = (1.0, 2.0, 3.0)
    parts = axes_parts(0.5, 0.01, pose)
    assert len(parts) == 4
    tips = [mesh.vertices[np.argmax(np.linalg.norm(mesh.vertices - pose[:3, 3], axis=1))]
            for mesh, _, _ in parts[1:]]
    for k, tip in enumerate(tips):
        direction = (tip - pose[:3, 3]) / np.linalg.norm(tip - pose[:3, 3])
        assert np.dot(direction, pose[:3, k]) > 0.99


class _FakeSegments:
    def __init__(self, name: str, points: np.ndarray) -> None:
        self.name = name
        self.points = points
        self.removed = False
        self.updates = 0

    def __setattr__(self, key: str, value: Any) -> None:
        if key == "points" and hasattr(self, "points"):
            object.__setattr__(self, "updates", self.updates + 1)
        object.__setattr__(self, key, value)

    def remove(self) -> None:
        self.removed = True


class _FakeScene:
    def __init__(self) -> None:
        self.nodes: list[_FakeSegments] = []

    def add_line_segments(self, name: str, points: np.ndarray, *_: Any, **__: Any) -> Any:
        node = _FakeSegments(name, points)
        self.nodes.append(node)
        return node


def test_trail_grows_by_chunks_and_resends_only_the_last() -> None:
    fake = _FakeScene()
    paths = PathView(fake)  # type: ignore[arg-type]
    n = 2 * TRAIL_CHUNK + 50
    for k in range(n):
        paths.add_trail(np.array([0.01 * k, 0.0, 0.0]), "m1")
        if k % 20 == 19:
            paths.flush_trail()
    paths.flush_trail()
    assert len(fake.nodes) == 3
    # every chunk goes on from the last point of the one before; together they are the trail
    joined = np.concatenate([fake.nodes[0].points[:, 0]]
                            + [node.points[:, 1] for node in fake.nodes])
    segments = np.concatenate([node.points for node in fake.nodes])
    assert np.allclose(segments[1:, 0], segments[:-1, 1])
    assert len(segments) == n - 1
    assert np.allclose(joined[[0, -1], 0], [0.0, 0.01 * (n - 1)])
    updates = [node.updates for node in fake.nodes]
    paths.add_trail(np.array([0.01 * n, 0.0, 0.0]), "m1")
    paths.flush_trail()
    assert [node.updates for node in fake.nodes] == [*updates[:-1], updates[-1] + 1]
    # a new motion starts a new trail
    paths.add_trail(np.array([5.0, 0.0, 0.0]), "m2")
    assert all(node.removed for node in fake.nodes)


def test_trail_keeps_the_newest_points(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scene_mod, "TRAIL_POINTS", 3 * TRAIL_CHUNK)
    fake = _FakeScene()
    paths = PathView(fake)  # type: ignore[arg-type]
    for k in range(10 * TRAIL_CHUNK):
        paths.add_trail(np.array([0.01 * k, 0.0, 0.0]), "m1")
        paths.flush_trail()
    alive = [node for node in fake.nodes if not node.removed]
    assert len(alive) <= 4
    assert np.isclose(alive[-1].points[-1, 1, 0], 0.01 * (10 * TRAIL_CHUNK - 1))


def test_a_belt_jog_moves_the_carriage_node_only(monkeypatch: pytest.MonkeyPatch) -> None:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        view = SceneView(server, P, load_cell_config(None))
        calls: list[int] = []
        real = scene_mod.robot_pose

        def counted(*args: Any, **kwargs: Any) -> Any:
            calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.setattr(scene_mod, "robot_pose", counted)
        joints = [600.0, 10.0, 80.0, -20.0, 63.6387, 63.6387, 63.6387]
        view.apply_state({"t": 1.0, "joints": joints, "state": "moving", "program": {}})
        link = view.robot.links[0].position.copy()
        view.apply_state({"t": 1.02, "joints": [650.0, *joints[1:]], "state": "moving",
                          "program": {}})
        assert len(calls) == 1
        assert np.allclose(view.robot.carriage.position, [0.0, 0.0, 0.65])
        assert np.allclose(view.robot.links[0].position, link)
        view.apply_state({"t": 1.04, "joints": [650.0, 12.0, *joints[2:]], "state": "moving",
                          "program": {}})
        assert len(calls) == 2
        expected = real(scene_mod.joints_from_display([650.0, 12.0, *joints[2:]]), P)
        assert np.allclose(view.robot.links[1].position,
                           expected.joints[1] - expected.carriage, atol=1e-6)
    finally:
        server.stop()
