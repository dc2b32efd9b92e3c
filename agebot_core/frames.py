"""Work-object frames (PCS) and the cell: chambers and stations of the degreasing line.

A PCS frame is a pose in MCS: ``origin`` [m] and XYZ Euler ``rotation`` [rad]. Coordinates X
given in a PCS convert to MCS as follows (and back, exactly):
- position: ``p_mcs = origin + R_f p_pcs``;
- ``phi`` is the SM's own angle and is kept;
- the wrist angles are re-expressed so that the TCP rotation in MCS is ``R_f`` times the TCP
  rotation the PCS coordinates describe: ``R_w,mcs = R_eS(phi)^T R_f R_eS(phi) R_w,pcs``.
With the default cell every frame is parallel to MCS, so only the position moves.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.errors import ConfigError
from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.sm import sm_end_rotation_xp

PLACE_KINDS = ("chamber", "station")


@dataclass(frozen=True)
class Frame:
    """A PCS (work-object) frame, given in MCS."""

    name: str
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Origin in MCS [m]."""
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """XYZ Euler angles of the frame axes in MCS [rad]."""

    @cached_property
    def matrix(self) -> np.ndarray:
        """Homogeneous transform MCS <- PCS, shape (4, 4)."""
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler("XYZ", self.rotation).as_matrix()
        t[:3, 3] = self.origin
        return t


def _es_rotation(phi: np.ndarray) -> np.ndarray:
    return np.stack(sm_end_rotation_xp(phi, ARRAY), axis=-1).reshape((*np.shape(phi), 3, 3))


def _convert(x: np.ndarray | list[float], frame: Frame, to_mcs: bool) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape[-1:] != (7,):
        raise ConfigError(f"X has shape {arr.shape}, expected (..., 7)")
    r_f = frame.matrix[:3, :3]
    o_f = frame.matrix[:3, 3]
    out = arr.copy()
    if to_mcs:
        out[..., :3] = o_f + arr[..., :3] @ r_f.T
    else:
        out[..., :3] = (arr[..., :3] - o_f) @ r_f
    if frame.rotation != (0.0, 0.0, 0.0):
        r_es = _es_rotation(arr[..., 3])
        r_w = Rotation.from_euler("XYZ", arr.reshape(-1, 7)[:, 4:]).as_matrix().reshape(
            (*arr.shape[:-1], 3, 3))
        r_fx = r_f if to_mcs else r_f.T
        new = np.swapaxes(r_es, -1, -2) @ r_fx @ r_es @ r_w
        out[..., 4:] = Rotation.from_matrix(new.reshape(-1, 3, 3)).as_euler("XYZ").reshape(
            (*arr.shape[:-1], 3))
    return out


def x_to_mcs(x_pcs: np.ndarray | list[float], frame: Frame) -> np.ndarray:
    """X given in ``frame`` -> X in MCS; shapes (..., 7) [m, rad]."""
    return _convert(x_pcs, frame, to_mcs=True)


def x_from_mcs(x_mcs: np.ndarray | list[float], frame: Frame) -> np.ndarray:
    """X in MCS -> X in ``frame``; shapes (..., 7) [m, rad]."""
    return _convert(x_mcs, frame, to_mcs=False)


@dataclass(frozen=True)
class Place:
    """A chamber or station of the line: an axis-aligned box in MCS [m]."""

    name: str
    kind: str
    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]
    nozzles: int = 0

    @property
    def top_centre(self) -> tuple[float, float, float]:
        """Centre of the top opening in MCS [m]: the origin of the place's PCS."""
        return (0.5 * (self.x[0] + self.x[1]), self.y[1], 0.5 * (self.z[0] + self.z[1]))


MAX_JOG_MARGIN_MM = 100.0
"""Largest ``supervision.jog_margin`` [mm] a cell config may set."""


@dataclass(frozen=True)
class Cell:
    """The line the robot serves: places, PCS frames and free space. SI units."""

    places: dict[str, Place]
    frames: dict[str, Frame] = field(default_factory=dict)
    belt: tuple[float, float] = (0.0, 6.0)
    """Belt travel along z [m]."""
    free_above_y: float = 1.0
    """Nothing stands above this height [m]."""
    barrier_y: float = 0.9
    """Height of the waterproof barrier plane over the chamber tops [m]."""
    barrier_slot: tuple[float, float] = (-1.85, -1.0)
    """x range of the barrier's sealed slot, which the wrist passes [m]."""
    jog_margin: float = 0.01
    """Closest approach of a jog to the cell [m] (``supervision.jog_margin``)."""

    def frame(self, name: str) -> Frame:
        """The PCS frame ``name``; raises ConfigError naming the known frames."""
        try:
            return self.frames[name]
        except KeyError:
            raise ConfigError(f"pcs = {name!r} is not a known frame (known: "
                              f"{', '.join(sorted(self.frames))})") from None

    def with_frame(self, frame: Frame) -> Cell:
        """A copy with ``frame`` added or replaced."""
        return replace(self, frames={**self.frames, frame.name: frame})

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Cell:
        """Build from the cell config mapping (mm, deg; see ``server/bus/cell.yaml``)."""
        if not isinstance(config, Mapping):
            raise ConfigError(f"cell config must be a mapping, got {type(config).__name__}")
        # ``line``: the simulated line's timing, read by the server (server/controller/line.py)
        known = {"units", "belt", "free_above_y", "barrier", "places", "frames", "line",
                 "supervision"}
        for key in config:
            if key not in known:
                raise ConfigError(f"cell config: unknown key {key!r} (expected one of "
                                  f"{', '.join(sorted(known))})")
        if dict(config.get("units", {"length": "mm", "angle": "deg"})) != {"length": "mm",
                                                                             "angle": "deg"}:
            raise ConfigError(f"cell units = {config.get('units')!r}: only {{length: mm, angle: "
                              "deg}} is accepted")
        places: dict[str, Place] = {}
        for name, spec in dict(config.get("places", {})).items():
            if not isinstance(spec, Mapping):
                raise ConfigError(f"places.{name} = {spec!r} must be a mapping")
            kind = spec.get("kind", "chamber")
            if kind not in PLACE_KINDS:
                raise ConfigError(f"places.{name}.kind = {kind!r} must be one of {PLACE_KINDS}")
            ranges = {k: _range(f"places.{name}.{k}", spec.get(k)) for k in ("x", "y", "z")}
            places[name] = Place(name, kind, ranges["x"], ranges["y"], ranges["z"],
                                 int(spec.get("nozzles", 0)))
        frames = {n: Frame(n, pl.top_centre) for n, pl in places.items()}
        for name, spec in dict(config.get("frames", {})).items():
            origin = _vector(f"frames.{name}.origin", spec.get("origin"), 1e-3)
            rotation = _vector(f"frames.{name}.rotation", spec.get("rotation", [0, 0, 0]),
                               np.pi / 180.0)
            frames[name] = Frame(name, origin, rotation)
        belt = dict(config.get("belt", {}))
        barrier = dict(config.get("barrier", {}))
        slot = _range("barrier.slot", barrier.get("slot", [-1850.0, -1000.0]))
        margin = dict(config.get("supervision", {})).get("jog_margin", 10.0)
        if not isinstance(margin, int | float) or not 0.0 <= margin <= MAX_JOG_MARGIN_MM:
            raise ConfigError(f"supervision.jog_margin = {margin!r} must be a number of mm in "
                              f"0..{MAX_JOG_MARGIN_MM:.0f}")
        return cls(
            places=places,
            frames=frames,
            belt=(float(belt.get("z_min", 0.0)) / 1e3, float(belt.get("z_max", 6000.0)) / 1e3),
            free_above_y=float(config.get("free_above_y", 1000.0)) / 1e3,
            barrier_y=float(barrier.get("y", 900.0)) / 1e3,
            barrier_slot=slot,
            jog_margin=float(margin) / 1e3,
        )


def _range(field_name: str, value: Any) -> tuple[float, float]:
    if (not isinstance(value, list | tuple) or len(value) != 2
            or not all(isinstance(v, int | float) and np.isfinite(v) for v in value)
            or value[0] >= value[1]):
        raise ConfigError(f"{field_name} = {value!r} must be [min, max] in mm with min < max")
    return (float(value[0]) / 1e3, float(value[1]) / 1e3)


def _vector(field_name: str, value: Any, scale: float) -> tuple[float, float, float]:
    if (not isinstance(value, list | tuple) or len(value) != 3
            or not all(isinstance(v, int | float) and np.isfinite(v) for v in value)):
        raise ConfigError(f"{field_name} = {value!r} must be 3 finite numbers")
    return (float(value[0]) * scale, float(value[1]) * scale, float(value[2]) * scale)
