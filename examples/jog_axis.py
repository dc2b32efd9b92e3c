"""Take control, enable, jog d1 back towards the belt's start for half a second (hold-to-run),
release, then jog it forward as long: the robot ends about where it started.

Every jog is supervised against the cell: from home (the drives' start pose) the wrist's
platform passes 41 mm over the load station's entry wall, so a jog forward along the belt
halts 10 mm before that wall ("jog halted 10 mm before load entry wall: platform"). Back
towards the belt's start nothing is in the way, and forward again it stops where it began.
"""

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
    with robot.jog("d1", -0.4):  # renewed every 50 ms while inside the block
        time.sleep(0.5)
    time.sleep(0.5)  # the jerk-limited stop after the release
    back = robot.state()["joints"][0]
    print(f"d1 moved {back - start:.1f} mm; state {robot.state()['state']}")
    with robot.jog("d1", 0.4):
        time.sleep(0.5)
    time.sleep(0.5)
    forward = robot.state()["joints"][0]
    print(f"d1 moved forward {forward - back:.1f} mm, {forward - start:+.1f} mm from the start; "
          f"state {robot.state()['state']}")
