"""The controller's start-up over in-process drives (virtual time, no Zenoh, no processes)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest

from agebot_core.params import DEFAULT_PARAMS as P
from server.bus.config import load_cell_config
from server.controller.controller import START_WAIT_S, Controller
from server.drives.inproc import InProcessDrives, LocalLink


def test_the_first_setpoints_after_the_start_are_where_the_drives_stand() -> None:
    """Before the first cycle took the actuals in, the follow-up of the unpowered axes copied
    the measured joints, still zeros, into the command: the first 12 ms of setpoints said 0,
    and a drive enabled within 100 ms of the start followed them (63 mm on a wrist axis)."""
    home = np.array(P.home)
    ctl = Controller(P, load_cell_config(), InProcessDrives(positions=home), virtual_time=True)
    ctl._initial_sync()
    ctl._frame(8)
    assert np.abs(ctl.cmd - home).max() < 1e-12, ctl.cmd


class _LateDrives(InProcessDrives):
    """In-process drives whose first actuals arrive ``delay`` s after the start (a drive
    process that takes seconds to import and connect on a loaded host)."""

    def __init__(self, delay: float, positions: np.ndarray) -> None:
        super().__init__(positions=positions)
        self.ready_at = time.monotonic() + delay
        self._answers = [lk.actual for lk in self.links]
        for lk in self.links:
            lk.actual = None

    def wait_until(self, predicate: Callable[[list[LocalLink]], bool], timeout: float) -> bool:
        remaining = self.ready_at - time.monotonic()
        if remaining > timeout:
            time.sleep(timeout)
            return bool(predicate(self.links))
        time.sleep(max(remaining, 0.0))
        for lk, actual in zip(self.links, self._answers, strict=True):
            lk.actual = actual
        return bool(predicate(self.links))


@pytest.mark.parametrize("virtual_time", [True, False])
def test_the_start_waits_for_late_drives_in_virtual_time(virtual_time: bool) -> None:
    """Real time streams the home position after START_WAIT_S without the drives; virtual
    time (which stands still meanwhile) waits for them, and starts where they stand."""
    standing = np.array(P.home) + np.array([0.1, 0.05, -0.05, 0.1, 0.002, -0.002, 0.001])
    late = _LateDrives(START_WAIT_S + 0.5, standing)
    ctl = Controller(P, load_cell_config(), late, virtual_time=virtual_time)
    ctl._initial_sync()
    expected = standing if virtual_time else np.array(P.home)
    assert np.abs(ctl.cmd - expected).max() < 1e-12, ctl.cmd
