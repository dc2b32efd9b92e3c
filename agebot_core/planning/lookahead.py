"""The look-ahead: a CP block's feed tables, planned window by window along its path.

A block (CP segments joined by blends) is cut at handovers every :data:`SPAN` of its
parameter. Window ``k``'s table covers the path from :data:`LEAD` before handover ``k - 1`` to
:data:`LOOKAHEAD` past handover ``k`` (or to the block's end) and brings the feed to rest at its
far end. The interpolator runs window ``k``'s feed from handover ``k - 1`` to handover ``k``,
then window ``k + 1``'s from the same state. So:

- each window is planned from its own geometry: its grid is refined by its own tightest turn,
  never by the block's length, and a long program of segments that pass on their own passes;
- a window costs O(SPAN + LOOKAHEAD) to plan and to hold, whatever the block's length: the
  real-time side holds the window it runs and the next, the pre-flight check one at a time;
- a block no longer than ``SPAN + LOOKAHEAD`` is one window, the table the block had before.

Why a handover is safe: the feed keeps every state it reaches able to brake to rest within
its table (the envelope B), and window ``k``'s table ends at rest, so the feed can stop on the
known path whatever comes after it. Window ``k + 1`` sees more of the path: over the stretch
the two share, its B is at least window ``k``'s, and its U, A and J are the same limits of the
same geometry (the reserve and the speed levels are fixed by window 0 for the whole block;
the grids may differ). :data:`LOOKAHEAD` is long enough that the rest at a window's end does
not slow the feed before the handover. :data:`LEAD` keeps
the window's range minima (over +-50 mm of the path) and its end differences away from the
handover.

When the next window is not there at the handover (a planner behind the feed), the feed goes
on in the window it has and comes to rest at its end, on the path: the interpolator then
fails the motion with a message that says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agebot_core.errors import PlanningError
from agebot_core.kinematics import explain_ik, inverse_kinematics_codes
from agebot_core.params import RobotParams
from agebot_core.planning.blend import CompositePath
from agebot_core.planning.feedrate import (
    DS_TARGET,
    FeedMargins,
    GeometricPath,
    PathTable,
    build_table,
)

SPAN = 1.0
"""Distance between two handovers [m of block parameter]."""
LOOKAHEAD = 0.8
"""How far a window reaches past its handover [m]: so far that the rest at its end does not
slow the feed before the handover (at 0.5 m it did, on a blended reference path at 0.8 m/s:
7.18 s instead of 7.12 s; the brake from U keeps only the reserve share of the path's
acceleration)."""
LEAD = 0.1
"""How far a window starts before the previous handover [m]."""
REACH_STEP = 0.005
"""Spacing [m] of the reach check of a whole block (:meth:`WindowPlan.reach`)."""
BLEND_STEPS = 80
"""Grid steps per blend [-]: a window with a blend in it has a grid of at most its shortest
blend's length over this (the joints' third derivatives jump at a blend's ends, and a coarser
grid let the 2 kHz joint jerk exceed its limit by up to 4 % in the degreasing example's
washing pattern)."""


class PathStretch(GeometricPath):
    """The stretch ``[start, end]`` of a block's path, as a path of its own from 0."""

    def __init__(self, path: CompositePath, start: float, end: float) -> None:
        self.path = path
        self.start = float(start)
        self.length = float(end) - float(start)

    def grid_step(self) -> float:
        """The grid step [m] the stretch asks for: :data:`DS_TARGET`, finer with a blend in
        it (:data:`BLEND_STEPS`)."""
        end = self.start + self.length
        blends = [it.end - it.start for it in self.path.items
                  if it.next_piece is not None and it.end > self.start and it.start < end]
        return min([DS_TARGET, *(b / BLEND_STEPS for b in blends)])

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(X (n, 7), tcp (n, 3))`` at stretch parameters ``s`` [m]."""
        return self.path.evaluate(np.asarray(s, dtype=float) + self.start)

    def speed_at(self, s: np.ndarray) -> np.ndarray:
        """Programmed TCP speed [m/s] at stretch parameters ``s``."""
        return self.path.speed_at(np.asarray(s, dtype=float) + self.start)

    def describe(self, s: float) -> str:
        """Which programmed segment holds stretch parameter ``s`` (for messages)."""
        return self.path.describe(s + self.start)

    def where(self, s: float) -> str:
        """The segment and the distance along the block's path at stretch parameter ``s``."""
        return self.path.where(s + self.start)

    def turn_hint(self, s: float) -> str:
        """What to change where the path turns too tightly at ``s`` (for messages)."""
        return self.path.turn_hint(s + self.start)

    def joins(self) -> list[float]:
        """Stretch parameters [m] where two pieces of the block's path meet."""
        return [j - self.start for j in self.path.joins()
                if self.start <= j <= self.start + self.length]


@dataclass(frozen=True, eq=False)
class Window:
    """One window's feed table and where it sits on its block."""

    index: int
    offset: float
    """Block parameter of the table's ``s = 0`` [m]."""
    handover: float
    """Block parameter [m] from which the next window runs the feed (the block's length for
    the last window)."""
    table: PathTable

    @property
    def last(self) -> bool:
        """True: the window ends where its block ends."""
        return self.handover >= self.offset + self.table.length - 1e-12


@dataclass(frozen=True, eq=False)
class WindowPlan:
    """How a CP block's windows are planned (everything but the tables)."""

    path: CompositePath
    params: RobotParams
    elbow: int
    margins: FeedMargins
    tcp_velocity_limit: float | None

    @property
    def count(self) -> int:
        """Number of windows of the block."""
        return max(1, math.ceil((self.path.length - LOOKAHEAD) / SPAN - 1e-9))

    def bounds(self, k: int) -> tuple[float, float, float]:
        """``(start, handover, end)`` of window ``k`` [m of block parameter]."""
        length = self.path.length
        if k >= self.count - 1:
            return (0.0 if k == 0 else k * SPAN - LEAD), length, length
        return (0.0 if k == 0 else k * SPAN - LEAD), (k + 1) * SPAN, (k + 1) * SPAN + LOOKAHEAD

    def window(self, k: int, first: Window | None = None) -> Window:
        """Plan window ``k``; the later windows keep the reserve at U and the speed levels'
        scale of ``first`` (window 0, needed for ``k >= 1``).

        Raises:
            PlanningError: as :func:`~agebot_core.planning.feedrate.build_table`, with the
                segment and the distance along the block's path.
        """
        start, handover, end = self.bounds(k)
        margins, speed_top = self.margins, None
        if k > 0:
            assert first is not None and first.index == 0
            margins = replace(self.margins, reserves=(first.table.reserve,))
            speed_top = first.table.speed_top
        stretch = PathStretch(self.path, start, end)
        table = build_table(stretch, self.params, self.elbow, margins,
                            ds_target=stretch.grid_step(),
                            tcp_velocity_limit=self.tcp_velocity_limit, speed_top=speed_top)
        return Window(k, start, handover, table)

    def reach(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Check that the whole block is in reach; returns theta at its start and
        ``(X, theta)`` at its end.

        The inverse kinematics every :data:`REACH_STEP` of the path (and at its end), so
        that a pose out of reach or outside a joint range anywhere on the block is refused
        when it is planned, before its later windows are.

        Raises:
            PlanningError: naming the segment, the distance along the path and why.
        """
        length = self.path.length
        s = np.linspace(0.0, length, max(2, math.ceil(length / REACH_STEP) + 1))
        x, _ = self.path.evaluate(s)
        q, status = inverse_kinematics_codes(x, self.params, self.elbow)
        bad = np.flatnonzero(status)
        if bad.size:
            k = int(bad[0])
            raise PlanningError(f"{self.path.where(float(s[k]))}: "
                                f"{explain_ik(x[k], self.params, self.elbow, int(status[k]))}")
        return q[0].copy(), x[-1].copy(), q[-1].copy()


__all__ = ["BLEND_STEPS", "LEAD", "LOOKAHEAD", "REACH_STEP", "SPAN", "PathStretch", "Window",
           "WindowPlan"]
