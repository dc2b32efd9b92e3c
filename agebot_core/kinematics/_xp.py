"""Two numeric back ends for the same closed-form kinematics.

Each formula is written once, on separate components, against a namespace ``xp`` that is
either :data:`SCALAR` (Python floats and ``math``: a single pose in a few microseconds, as the
2 kHz loop needs) or :data:`ARRAY` (numpy ufuncs: batches of any leading shape).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np


def _where_scalar(cond: bool, a: float, b: float) -> float:
    return a if cond else b


def _maximum_scalar(a: float, b: float) -> float:
    return a if a > b else b


SCALAR = SimpleNamespace(
    sin=math.sin,
    cos=math.cos,
    sqrt=math.sqrt,
    atan2=math.atan2,
    asin=math.asin,
    where=_where_scalar,
    maximum=_maximum_scalar,
    minimum=min,
    abs=abs,
)
ARRAY = SimpleNamespace(
    sin=np.sin,
    cos=np.cos,
    sqrt=np.sqrt,
    atan2=np.arctan2,
    asin=np.arcsin,
    where=np.where,
    maximum=np.maximum,
    minimum=np.minimum,
    abs=np.abs,
)


def rot_xyz(a: Any, b: Any, g: Any, xp: Any) -> Any:

    """Entries of R = Rx(a) Ry(b) Rz(g) (eq. 13), row-major, and the sines/cosines used."""
    sa, ca, sb, cb, sg, cg = xp.sin(a), xp.cos(a), xp.sin(b), xp.cos(b), xp.sin(g), xp.cos(g)
    r = (
        cb * cg, -cb * sg, sb,
        ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb,
        sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb,
    )
    return r, (sa, ca, sb, cb)


def wrap_angle(x: Any, xp: Any) -> Any:

    """Angle wrapped to (-pi, pi]."""
    return xp.atan2(xp.sin(x), xp.cos(x))
