"""Motion planning: PTP (ruckig), CP paths, feed-rate control, blending, 2 kHz interpolation.

All SI (m, rad, s). The usual entry points:

- :class:`Interpolator`: load a :class:`MotionProgram`, call :meth:`Interpolator.step` every
  cycle; pause, resume, override, stop, E-stop, jog, replace;
- :func:`sample_program`: a whole program at the cycle rate at once (previews, checks);
- :func:`plan_ptp` / :func:`plan_ptp_to` / :func:`plan_velocity`: single ruckig moves.
"""

from __future__ import annotations

from agebot_core.planning._feed_cycle import warm_up as warm_up_feed_cycle
from agebot_core.planning.blend import CompositePath
from agebot_core.planning.feedrate import (
    FeedMargins,
    FeedrateGenerator,
    FeedStatus,
    PathTable,
    build_table,
    simulate,
)
from agebot_core.planning.interpolator import (
    FiredEvent,
    Interpolator,
    InterpStatus,
    ProgramSamples,
    Progress,
    Setpoint,
    SetpointBatch,
    compile_program,
    sample_blocks,
    sample_program,
)
from agebot_core.planning.paths import (
    CirclePath,
    LinePath,
    NurbsPath,
    circle_by_centre,
    circle_through,
    clamped_uniform_knots,
    line_path,
    nurbs_path,
    validate_nurbs,
)
from agebot_core.planning.program import (
    Circ,
    Dwell,
    IoEvent,
    Lin,
    MotionProgram,
    Nurbs,
    Ptp,
    Segment,
)
from agebot_core.planning.ptp import (
    PtpTrajectory,
    jog_velocity,
    plan_ptp,
    plan_ptp_to,
    plan_velocity,
    resolve_target,
)

__all__ = [
    "Circ",
    "CirclePath",
    "CompositePath",
    "Dwell",
    "FeedMargins",
    "FeedStatus",
    "FeedrateGenerator",
    "FiredEvent",
    "InterpStatus",
    "Interpolator",
    "IoEvent",
    "Lin",
    "LinePath",
    "MotionProgram",
    "Nurbs",
    "NurbsPath",
    "PathTable",
    "ProgramSamples",
    "Progress",
    "Ptp",
    "PtpTrajectory",
    "Segment",
    "Setpoint",
    "SetpointBatch",
    "build_table",
    "circle_by_centre",
    "circle_through",
    "clamped_uniform_knots",
    "compile_program",
    "jog_velocity",
    "line_path",
    "nurbs_path",
    "plan_ptp",
    "plan_ptp_to",
    "plan_velocity",
    "resolve_target",
    "sample_blocks",
    "sample_program",
    "simulate",
    "validate_nurbs",
    "warm_up_feed_cycle",
]
