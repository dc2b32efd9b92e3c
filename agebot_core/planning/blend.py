"""Blending of consecutive CP pieces into one curvature-continuous block.

Two pieces A and B that meet at a corner are joined by a quintic Hermite curve over the zone
``l`` [m]: it starts ``l`` before the end of A and ends ``l`` after the start of B (the zone
radius around the programmed corner), and matches the TCP position, its first and its second
derivative there, for the TCP position and for the orientation (``phi`` and the wrist Euler
angles). The path, its curvature and the joint accelerations therefore stay continuous, which
a jerk limit at speed needs. The blend's parameter runs over its own arc length, so the block
parameter stays close to the TCP arc length. ``l`` is limited to half of each piece, so that
neighbouring blends never overlap; the blend passes the corner at about ``0.35 l`` for a
right angle (never farther than ``l``).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.planning.feedrate import GeometricPath, quintic_coefficients
from agebot_core.planning.paths import CirclePath, Piece, _es_rotation


def _state(piece: Piece, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[tcp, phi, alpha, beta, gamma]`` and its first two s-derivatives at ``s``."""
    h = min(1e-3, 0.05 * piece.length)
    ss = s + h * np.arange(-2, 3)
    vals = np.column_stack([piece.tcp(ss), piece.evaluate(ss)[:, 3:]])
    d1 = (-vals[4] + 8 * vals[3] - 8 * vals[1] + vals[0]) / (12 * h)
    d2 = (-vals[4] + 16 * vals[3] - 30 * vals[2] + 16 * vals[1] - vals[0]) / (12 * h * h)
    return vals[2], d1, d2


def blend_coefficients(a: Piece, b: Piece, ell: float) -> tuple[np.ndarray, float]:
    """Quintic blend from ``a`` at ``len_a - ell`` to ``b`` at ``ell``: (coef (6, 7), length)."""
    ya, da, dda = _state(a, a.length - ell)
    yb, db, ddb = _state(b, ell)
    chord = float(np.linalg.norm(yb[:3] - ya[:3]))
    length = max(chord, 0.5 * ell, 1e-9)
    u = np.linspace(0.0, 1.0, 201)
    powers = u[:, None] ** np.arange(6)[None, :]
    for _ in range(4):
        coef = quintic_coefficients(np.stack([ya, yb]), np.stack([da, db]),
                                    np.stack([dda, ddb]), length)[0]
        pts = powers @ coef[:, :3]
        arc = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        if abs(arc - length) < 1e-9 * max(arc, 1e-6):
            break
        length = max(arc, 0.5 * ell)
    coef = quintic_coefficients(np.stack([ya, yb]), np.stack([da, db]), np.stack([dda, ddb]),
                                length)[0]
    return coef, length


@dataclass(frozen=True)
class BlockItem:
    """One part of a block: a piece (or a piece's middle) or a blend of two pieces."""

    start: float
    """Where the item begins in the block's parameter [m]."""
    end: float
    """Where it ends [m]."""
    piece: Piece
    offset: float
    """Parameter of ``piece`` at ``start`` [m]."""
    segment: int
    """Index of the programmed segment (of ``piece``) in the program."""
    speed: float
    """Programmed TCP speed [m/s]."""
    next_piece: Piece | None = None
    """For a blend: the piece blended into."""
    next_segment: int = -1
    next_speed: float = 0.0
    coef: np.ndarray | None = None
    """For a blend: quintic coefficients of ``[tcp (3), phi, alpha, beta, gamma]``, (6, 7)."""


def _assemble(pos: np.ndarray, ori: np.ndarray, r_w: np.ndarray | None, piece: Piece
              ) -> np.ndarray:
    out = np.empty((pos.shape[0], 7))
    out[:, 3:] = ori
    tool = piece.params.tool
    if any(tool[:3]):
        assert r_w is not None
        out[:, :3] = pos - (_es_rotation(ori[:, 0]) @ r_w) @ np.array(tool[:3])
    else:
        out[:, :3] = pos
    return out


class CompositePath(GeometricPath):
    """A block of CP pieces joined by blends (or a single piece)."""

    def __init__(self, pieces: list[Piece], zones: list[float], segments: list[int],
                 speeds: list[float], names: dict[int, str] | None = None) -> None:
        """Chain ``pieces``; ``zones[k]`` [m] is the blend radius between piece k and k + 1.

        Args:
            pieces: the CP pieces in order, each starting where the previous one ends.
            zones: ``len(pieces) - 1`` blend radii [m] (> 0).
            segments: program segment index of each piece.
            speeds: programmed TCP speed [m/s] of each piece.
            names: how messages call each segment index (``segment 3 (LIN)``).
        """
        self.names = names or {}
        assert len(zones) == len(pieces) - 1
        ells = [0.0]
        for k, z in enumerate(zones):
            ells.append(float(min(z, 0.5 * pieces[k].length, 0.5 * pieces[k + 1].length)))
        ells.append(0.0)
        items: list[BlockItem] = []
        pos = 0.0
        for k, piece in enumerate(pieces):
            head, tail = ells[k], ells[k + 1]
            body = piece.length - head - tail
            if body > 0.0:
                items.append(BlockItem(pos, pos + body, piece, head, segments[k], speeds[k]))
                pos += body
            if k + 1 < len(pieces) and tail > 0.0:
                coef, blen = blend_coefficients(piece, pieces[k + 1], tail)
                items.append(BlockItem(pos, pos + blen, piece, piece.length - tail, segments[k],
                                       speeds[k], pieces[k + 1], segments[k + 1],
                                       speeds[k + 1], coef))
                pos += blen
        self.items = items
        self.pieces = pieces
        self.length = pos
        self.blend_lengths = ells[1:-1]
        self._starts = np.array([it.start for it in items])
        self._start_list = self._starts.tolist()
        # segment_at on arrays: an item's segment, past its middle the next one's in a blend
        self._segment = np.array([it.segment for it in items], dtype=np.intp)
        self._next_segment = np.array([it.segment if it.next_piece is None
                                       else it.next_segment for it in items], dtype=np.intp)
        self._middle = np.array([math.inf if it.next_piece is None else 0.5 * (it.start + it.end)
                                 for it in items])

    def _item_index(self, s: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.items) - 1)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(X (n, 7), tcp (n, 3))`` at block parameters ``s`` [m] (extrapolates at ends)."""
        s = np.asarray(s, dtype=float).reshape(-1)
        x = np.empty((s.size, 7))
        tcp = np.empty((s.size, 3))
        which = self._item_index(s)
        for k in np.unique(which):
            it = self.items[int(k)]
            m = which == k
            local = s[m] - it.start + it.offset
            if it.next_piece is None:
                x[m] = it.piece.evaluate(local)
                tcp[m] = it.piece.tcp(local)
                continue
            assert it.coef is not None
            u = (s[m] - it.start) / (it.end - it.start)
            powers = u[:, None] ** np.arange(6)[None, :]
            vals = powers @ it.coef
            pos, ori = vals[:, :3], vals[:, 3:]
            r_w = (Rotation.from_euler("XYZ", ori[:, 1:]).as_matrix()
                   if any(it.piece.params.tool[:3]) else None)
            x[m] = _assemble(pos, ori, r_w, it.piece)
            tcp[m] = pos
        return x, tcp

    def speed_at(self, s: np.ndarray) -> np.ndarray:
        """Programmed TCP speed [m/s]; in a blend the lower of the two."""
        s = np.asarray(s, dtype=float).reshape(-1)
        which = self._item_index(s)
        sp = np.array([it.speed if it.next_piece is None else min(it.speed, it.next_speed)
                       for it in self.items])
        return sp[which]

    def segment_at(self, s: float) -> tuple[int, float]:
        """Program segment index at block parameter ``s`` and the fraction done of it."""
        k = min(max(bisect.bisect_right(self._start_list, s) - 1, 0), len(self.items) - 1)
        it = self.items[k]
        if it.next_piece is not None and s >= 0.5 * (it.start + it.end):
            seg = it.next_segment
            piece = it.next_piece
            local = (s - it.start) / (it.end - it.start) * self.blend_lengths[
                self.pieces.index(piece) - 1]
        else:
            seg = it.segment
            piece = it.piece
            local = s - it.start + it.offset
            if it.next_piece is not None:
                local = it.offset + (s - it.start) / (it.end - it.start) * (piece.length
                                                                            - it.offset)
        return seg, float(min(max(local / piece.length, 0.0), 1.0))

    def segments_at(self, s: np.ndarray) -> np.ndarray:
        """Program segment indices (:meth:`segment_at`) at block parameters ``s`` [m]."""
        which = self._item_index(s)
        return np.where(s >= self._middle[which], self._next_segment[which],
                        self._segment[which])

    def joins(self) -> list[float]:
        """Block parameters [m] where two items meet (a blend's ends)."""
        return [it.start for it in self.items[1:]]

    def describe(self, s: float) -> str:
        """``segment 3`` for messages."""
        seg, _ = self.segment_at(s)
        return self.names.get(seg, f"segment {seg}")

    def turn_hint(self, s: float) -> str:
        """What to change where the path turns too tightly at ``s`` (for messages)."""
        k = min(max(bisect.bisect_right(self._start_list, s) - 1, 0), len(self.items) - 1)
        it = self.items[k]
        if it.next_piece is None:
            if isinstance(it.piece, CirclePath):
                return "program a circle of a larger radius"
            return super().turn_hint(s)
        names = [self.names.get(k, f"segment {k}") for k in (it.segment, it.next_segment)]
        zone = self.blend_lengths[self.pieces.index(it.next_piece) - 1]
        return (f"the blend of {names[0]} into {names[1]} (zone {zone * 1e3:.3f} mm) is too "
                "tight: use a larger blend zone or an exact stop (blend 0) there")


__all__ = ["BlockItem", "CompositePath", "blend_coefficients"]
