# Default degreasing-line cell, in MCS (z along the belt, y up, x across), mm and deg.
# Each place is a box on the -x side of the belt; its PCS (work-object frame) has its origin at
# the centre of the top opening, axes parallel to MCS unless `rotation` (XYZ Euler, deg) says otherwise.
units: {length: mm, angle: deg}
belt: {z_min: 0.0, z_max: 6000.0, carriage_top_y: 0.0}
free_above_y: 1000.0          # nothing stands above this height
barrier: {y: 900.0, slot: [-1850.0, -1000.0]}  # waterproof barrier over the chamber tops; the wrist passes its sealed slot (x range)
supervision: {jog_margin: 10.0}  # a jog halts this far from the cell's walls, barrier, belt and floor
places:
  load:    {kind: station, x: [-1900.0, -700.0], y: [-400.0, 900.0], z: [200.0, 1000.0]}
  washing: {kind: chamber, x: [-1900.0, -700.0], y: [-400.0, 900.0], z: [1200.0, 2200.0], nozzles: 6}
  rinsing: {kind: chamber, x: [-1900.0, -700.0], y: [-400.0, 900.0], z: [2400.0, 3400.0], nozzles: 6}
  drying:  {kind: chamber, x: [-1900.0, -700.0], y: [-400.0, 900.0], z: [3600.0, 4600.0], nozzles: 4}
  unload:  {kind: station, x: [-1900.0, -700.0], y: [-400.0, 900.0], z: [4800.0, 5600.0]}
# The simulated line (docs/recipes.md, "The simulated line"), times in s.
line:
  part_interval: 5.0          # from a pick at the load station to the next part there
  gripper_close_time: 0.3     # from the gripper output on to gripper_closed on
  gripper_open_time: 0.3      # from the gripper output off to gripper_closed off
  chamber_recovery: 2.0       # from a chamber's last output off to chamber_ready on
  part_at_start: true         # a part waits at the load station when the cell starts
