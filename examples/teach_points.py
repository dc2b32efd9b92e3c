"""Teach two points (one in the washing chamber's PCS), move away and back to them.

Teaching needs the engineer role: ``--user NAME`` with the password in ``AGEBOT_PASSWORD``
(a user made with ``agebot users add NAME --role engineer``).
"""

from __future__ import annotations

from _common import connect

robot, _ = connect(__doc__ or "")
with robot:
    robot.acquire()
    if robot.state()["state"] in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        robot.enable()
    start = robot.save_point("example_start", frame="ACS")["point"]
    print("taught", start["name"], start["frame"], [round(v, 2) for v in start["values"]])
    joints = list(start["values"])
    joints[0] += 300.0  # 300 mm further along the belt
    robot.move_ptp(joints, frame="ACS", speed=0.3)
    here = robot.save_point("example_along", frame="PCS", pcs="washing")["point"]
    print("taught", here["name"], "in PCS washing", [round(v, 1) for v in here["values"]])
    robot.move_ptp("example_start", speed=0.3)
    robot.move_ptp("example_along", speed=0.3)
    robot.move_ptp("example_start", speed=0.3)
    print("points:", [p["name"] for p in robot.list_points()])
    robot.delete_point("example_along")
