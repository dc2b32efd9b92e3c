"""The controller's start-up over in-process drives (virtual time, no Zenoh, no processes)."""

from __future__ import annotations

import numpy as np

from agebot_core.params import DEFAULT_PARAMS as P
from server.bus.config import load_cell_config
from server.controller.controller import Controller
from server.drives.inproc import InProcessDrives


def test_the_first_setpoints_after_the_start_are_where_the_drives_stand() -> None:
    """Before the first cycle took the actuals in, the follow-up of the unpowered axes copied
    the measured joints, still zeros, into the command: the first 12 ms of setpoints said 0,
    and a drive enabled within 100 ms of the start followed them (63 mm on a wrist axis)."""
    home = np.array(P.home)
    ctl = Controller(P, load_cell_config(), InProcessDrives(positions=home), virtual_time=True)
    ctl._initial_sync()
    ctl._frame(8)
    assert np.abs(ctl.cmd - home).max() < 1e-12, ctl.cmd
