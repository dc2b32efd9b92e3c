# yaml-language-server: $schema=schema.json
# Rinse and dry a cast bracket with blind holes: the wrist oscillates (alpha and beta swing
# +-12 deg while the part creeps along z) so that water reaches and then leaves the holes.
# The part waits in the rinsing chamber's PCS, which is the active frame inside its block;
# defaults.pcs = rinsing makes the points usable outside the chamber blocks too.
recipe: rinse-dry
description: >-
  Cast bracket with blind holes. Rinse with an oscillating wrist, blow off over the rinse
  tank, hot-air dry with the same oscillation.
tool: {name: gripper, z: 120}
defaults: {speed: 50%, cp_speed: 180, blend: 10, pcs: rinsing}

points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_load: {frame: MCS, X: [-1300, 1050, 600, 90, 0, 0, 0], comment: 150 mm over the load opening}
  pick: {frame: MCS, X: [-1300, 750, 600, 90, 0, 0, 0]}
  above_rinse: {frame: PCS, X: [-100, 150, 0, 90, 0, 0, 0]}
  above_dry: {frame: PCS, pcs: drying, X: [-100, 150, 0, 90, 0, 0, 0]}
  above_unload: {frame: MCS, X: [-1300, 1050, 5200, 90, 0, 0, 0]}
  place: {frame: MCS, X: [-1300, 750, 5200, 90, 0, 0, 0]}
  dip: {frame: PCS, X: [-100, -150, 0, 90, 0, 0, 0]}
  swing_a: {frame: PCS, X: [-100, -150, 80, 90, 12, 0, 0]}
  swing_b: {frame: PCS, X: [-100, -150, -80, 90, -12, 0, 0]}
  swing_c: {frame: PCS, X: [-100, -150, 80, 90, 0, 12, 0]}
  swing_d: {frame: PCS, X: [-100, -150, -80, 90, 0, -12, 0]}

steps:
  - ptp: {to: home, speed: 30%}
  - io: {gripper: open}
  - ptp: {to: above_load, speed: 60%}
  - wait: {signal: part_present, timeout: 30}
  - lin: {to: pick, speed: 150, blend: 0}
  - io: {gripper: close}
  - wait: {signal: gripper_closed, timeout: 5}
  - lin: {to: above_load, speed: 250, blend: 0}

  - ptp: {to: above_rinse, speed: 60%}
  - chamber:
      name: rinsing
      max_time: 90
      steps:
        - lin: {to: dip, speed: 200, blend: 0}
        - io: {rinse: on}
        - repeat:
            times: 6
            steps:
              - lin: {to: swing_a}
              - lin: {to: swing_b}
              - lin: {to: swing_c}
              - lin: {to: swing_d}
        - lin: {to: dip, blend: 0}
        - io: {rinse: off}
        - lin: {to: {frame: PCS, X: [-100, 50, 0, 90, 0, 0, 0]}, speed: 150, blend: 0}
        - io: {air: on}
        - repeat:
            times: 3
            steps:
              - ptp: {to: {frame: PCS, X: [-100, 50, 0, 90, 15, 0, 0]}, speed: 40%}
              - ptp: {to: {frame: PCS, X: [-100, 50, 0, 90, -15, 0, 0]}, speed: 40%}
        - ptp: {to: {frame: PCS, X: [-100, 50, 0, 90, 0, 0, 0]}, speed: 40%}
        - io: {air: off}
        - lin: {to: above_rinse, speed: 200, blend: 0}

  - ptp: {to: above_dry, speed: 60%}
  - chamber:
      name: drying
      max_time: 120
      steps:
        - lin: {to: dip, speed: 200, blend: 0}
        - io: {dryer: on}
        - repeat:
            times: 8
            steps:
              - lin: {to: swing_a, speed: 150}
              - lin: {to: swing_b, speed: 150}
              - lin: {to: swing_c, speed: 150}
              - lin: {to: swing_d, speed: 150}
        - lin: {to: dip, speed: 150, blend: 0}
        - {dwell: 4.0, comment: hot air into the holes with the part still}
        - io: {dryer: off}

  - lin: {to: above_dry, speed: 200, blend: 0}
  - ptp: {to: above_unload, speed: 60%}
  - lin: {to: place, speed: 150, blend: 0}
  - io: {gripper: open}
  - lin: {to: above_unload, speed: 250, blend: 0}
  - ptp: {to: home, speed: 60%}
