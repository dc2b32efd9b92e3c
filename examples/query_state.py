"""Print the robot's state once, then five state publications (no control needed)."""

from __future__ import annotations

import time

from _common import connect

robot, _ = connect(__doc__ or "")
with robot:
    state = robot.state()
    print(f"state {state['state']}, joints (mm, deg) {[round(v, 2) for v in state['joints']]}")
    print(f"TCP in MCS (mm) {[round(v, 1) for v in state['tcp']['position']]}")
    for drive in state["drives"]:
        print(f"  {drive['axis']:<4} {drive['state']:<22} fault: {drive['fault']}")
    seen: list[dict] = []
    sub = robot.subscribe_state(seen.append)
    time.sleep(0.3)
    sub.close()
    print(f"{len(seen)} state messages in 0.3 s")
