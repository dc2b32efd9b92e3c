"""Take control, enable, switch to T1, jog d1 back towards the belt's start for half a second
(hold-to-run), release, then jog it forward as long: the robot ends about where it started.

Jogging is a T1 function (manual reduced speed: no point of the robot passes 250 mm/s); the
cell starts in AUTO, where it refuses jogs. Every jog is supervised against the cell: it
slows near a wall and halts 10 mm before it ("jog halted 10 mm before load entry wall:
part"). From home (the drives' start pose) the gripper clears every wall along the belt.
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
    robot.set_mode("t1")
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
