"""Errors and result codes of the core.

Public functions raise a subclass of :class:`AgebotError` (a ``ValueError``) whose message
names the field, the value and the limit. Code that runs in the 2 kHz loop uses the
``*_codes`` variants, which never raise and return a :class:`KinStatus` per pose instead.
"""

from __future__ import annotations

from enum import IntEnum


class AgebotError(ValueError):
    """Base class of every error the core raises on bad input."""


class ConfigError(AgebotError):
    """A robot or cell configuration value is missing, of the wrong type or out of range."""


class KinematicsError(AgebotError):
    """A pose or joint vector cannot be handled; ``status`` tells why."""

    def __init__(self, message: str, status: KinStatus) -> None:
        super().__init__(message)
        self.status = status

    def __reduce__(self) -> tuple[type[KinematicsError], tuple[str, KinStatus]]:
        """Pickled with its status (a planning worker process raises it)."""
        return type(self), (str(self), self.status)


class PlanningError(AgebotError):
    """A motion request is refused before anything moves."""


class KinStatus(IntEnum):
    """Result code of a kinematics evaluation (0 is success)."""

    OK = 0
    INVALID = 1
    """NaN, infinity or wrong shape in the input."""
    UNREACHABLE_SM = 2
    """The wrist centre is out of the planar arm's reach (|cos th2| > 1)."""
    UNREACHABLE_PM = 3
    """A wrist link cannot close: l^2 - bd_x^2 - bd_y^2 < 0 (eq. 16)."""
    SINGULAR_PM = 4
    """A wrist link is (nearly) horizontal: bd_z - l_i -> 0, the Jacobian is singular."""
    JOINT_LIMIT = 5
    """A joint is outside its position range."""
    NOT_CONVERGED = 6
    """The PM forward Newton iteration did not reach its tolerance."""
