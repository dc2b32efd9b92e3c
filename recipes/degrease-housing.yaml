# yaml-language-server: $schema=schema.json
# Degreasing cycle for a gearbox housing: pick at the load station, wash, rinse, dry, place
# at the unload station. Default cell (server/bus/cell.yaml): each chamber's PCS sits at the
# centre of its top opening (y up, x across, z along the belt). Work poses stay at PCS
# y -200..-100 mm and x -300..+150 mm with the wrist pointing down (phi = 90 deg), where the
# links clear the near wall at x = -700 mm MCS. X is the TCP pose: x y z mm, phi alpha beta gamma deg.
recipe: degrease-housing
description: >-
  Gearbox housing, aluminium. Wash 2 x 3 passes with circular sweeps, rinse, blow-dry,
  about 90 s per part.
units: {length: mm, angle: deg}
tool: {name: gripper, z: 120}
defaults: {speed: 50%, cp_speed: 200, blend: 0, elbow: 1}

points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639], comment: parked high over the load station}
  above_load: {frame: PCS, pcs: load, X: [0, 150, 0, 90, 0, 0, 0]}
  pick: {frame: PCS, pcs: load, X: [0, -150, 0, 90, 0, 0, 0]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
  above_rinse: {frame: PCS, pcs: rinsing, X: [0, 150, 0, 90, 0, 0, 0]}
  above_dry: {frame: PCS, pcs: drying, X: [0, 150, 0, 90, 0, 0, 0]}
  above_unload: {frame: PCS, pcs: unload, X: [0, 150, 0, 90, 0, 0, 0]}
  place: {frame: PCS, pcs: unload, X: [0, -150, 0, 90, 0, 0, 0]}
  # PCS points without pcs: they take the frame of the chamber they are used in
  dip: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}
  out: {frame: PCS, X: [0, 150, 0, 90, 0, 0, 0]}

steps:
  - ptp: {to: home, speed: 30%}
  - io: {gripper: open}
  - ptp: {to: above_load, speed: 60%}
  - wait: {signal: part_present, state: on, timeout: 30}
  - lin: {to: pick, speed: 150}
  - io: {gripper: close}
  - wait: {signal: gripper_closed, state: on, timeout: 5}
  - lin: {to: above_load, speed: 250}

  - ptp: {to: above_wash, speed: 60%}
  - chamber:
      name: washing
      dwell: 3           # s, drip-off above the bath before leaving
      max_time: 120
      steps:
        - wait: {signal: chamber_ready, state: on, timeout: 20}
        - lin: {to: dip, speed: 200}
        - io: {spray: on}
        - repeat:
            times: 3
            steps:
              - lin: {to: {frame: PCS, X: [-250, -150, -250, 90, 0, 0, 0]}, speed: 250, blend: 20}
              - lin: {to: {frame: PCS, X: [-250, -150, 250, 90, 0, 0, 0]}, speed: 250, blend: 20}
              - lin: {to: {frame: PCS, X: [100, -150, 250, 90, 0, 0, 0]}, speed: 250, blend: 20}
              - lin: {to: {frame: PCS, X: [100, -150, -250, 90, 0, 0, 0]}, speed: 250, blend: 20}
        - lin: {to: dip, speed: 200}
        - circ:
            via: {frame: PCS, X: [-150, -150, 150, 90, 10, 0, 0]}
            to: {frame: PCS, X: [-300, -150, 0, 90, 0, 0, 0]}
            speed: 150
        - circ:
            via: {frame: PCS, X: [-150, -150, -150, 90, -10, 0, 0]}
            to: dip
            speed: 150
        - {io: {spray: off}, comment: jets off; the chamber dwell lets the part drip}
        - lin: {to: out, speed: 200}

  - ptp: {to: above_rinse, speed: 60%}
  - chamber:
      name: rinsing
      max_time: 60
      steps:
        - lin: {to: dip, speed: 200}
        - io: {rinse: on}
        - repeat:
            times: 2
            steps:
              - lin: {to: {frame: PCS, X: [-200, -180, -200, 90, 0, 8, 0]}, speed: 200, blend: 15}
              - lin: {to: {frame: PCS, X: [100, -120, 200, 90, 0, -8, 0]}, speed: 200, blend: 15}
        - lin: {to: dip, speed: 200}
        - io: {rinse: off}
        - dwell: 2.0
        - lin: {to: out, speed: 200}

  - ptp: {to: above_dry, speed: 60%}
  - chamber:
      name: drying
      max_time: 60
      steps:
        - lin: {to: dip, speed: 200}
        - io: {air: on, dryer: on}
        - lin: {to: {frame: PCS, X: [-200, -150, -250, 90, 0, 0, 0]}, speed: 150, blend: 10}
        - lin: {to: {frame: PCS, X: [-200, -150, 250, 90, 0, 0, 0]}, speed: 150, blend: 10}
        - lin: {to: dip, speed: 150}
        - io: {air: off}
        - dwell: 5.0
        - lin: {to: out, speed: 200}
        - io: {dryer: off}

  - ptp: {to: above_unload, speed: 60%}
  - lin: {to: place, speed: 150}
  - io: {gripper: open}
  - dwell: 0.5
  - lin: {to: above_unload, speed: 250}
  - ptp: {to: home, speed: 60%}
