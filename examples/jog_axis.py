"""Take control, enable, jog d1 forward for half a second (hold-to-run), release, then jog
it back as long: the robot ends about where it started (a jog has no collision check, so
this script leaves the cell as the other examples expect it)."""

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
    start = robot.state()["joints"][0]
    with robot.jog("d1", 0.5):  # renewed every 50 ms while inside the block
        time.sleep(0.5)
    time.sleep(0.5)  # the jerk-limited stop after the release
    forward = robot.state()["joints"][0]
    print(f"d1 moved {forward - start:.1f} mm; state {robot.state()['state']}")
    with robot.jog("d1", -0.5):
        time.sleep(0.5)
    time.sleep(0.5)
    back = robot.state()["joints"][0]
    print(f"d1 moved back {back - forward:.1f} mm, {back - start:+.1f} mm from the start; "
          f"state {robot.state()['state']}")
