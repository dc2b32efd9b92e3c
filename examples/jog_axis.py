"""Take control, enable, jog d1 forward for half a second (hold-to-run), then release."""

from __future__ import annotations

import time

from _common import connect

robot, _ = connect(__doc__ or "")
with robot:
    robot.acquire()
    if robot.state()["state"] in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        robot.enable()
    before = robot.state()["joints"][0]
    with robot.jog("d1", 0.5):  # renewed every 50 ms while inside the block
        time.sleep(0.5)
    time.sleep(0.5)  # the jerk-limited stop after the release
    after = robot.state()["joints"][0]
    print(f"d1 moved {after - before:.1f} mm; state {robot.state()['state']}")
