# Broken on purpose (found by the pre-flight check): line 13, the rinsing chamber's steps take
# more than its max_time of 8 s (a 6 s dwell plus the moves in and out).
# expect: line=13 path=steps[1].chamber.max_time message=chamber rinsing takes .* s, longer than max_time = 8 s
recipe: chamber-over-time
tool: {z: 120}
points:
  above_rinse: {frame: PCS, pcs: rinsing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_rinse}
  - chamber:
      name: rinsing
      # the time budget of the chamber
      max_time: 8
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: 100}
        - dwell: 6
        - lin: {to: above_rinse, speed: 100}
