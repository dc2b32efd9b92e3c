# yaml-language-server: $schema=schema.json
# Paint stripping of a welded frame: the washing chamber runs the stripper; the part sweeps
# NURBS passes in front of its six jets (a serpentine at two depths, the second tilted), then
# is rinsed and placed. NURBS control points are TCP positions in the active frame (the
# chamber's PCS); the first control point is where the pass starts, so a lin goes there first.
recipe: paint-strip
description: >-
  Welded steel frame, two-coat paint. Two serpentine NURBS passes in front of the stripper
  jets, a weighted figure-eight over the weld seams, rinse with a short sweep.
tool: {name: gripper, z: 120}
defaults: {speed: 50%, cp_speed: 150, blend: 5}

points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_load: {frame: PCS, pcs: load, X: [0, 150, 0, 90, 0, 0, 0]}
  pick: {frame: PCS, pcs: load, X: [0, -150, 0, 90, 0, 0, 0]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
  above_rinse: {frame: PCS, pcs: rinsing, X: [0, 150, 0, 90, 0, 0, 0]}
  above_unload: {frame: PCS, pcs: unload, X: [0, 150, 0, 90, 0, 0, 0]}
  place: {frame: PCS, pcs: unload, X: [0, -150, 0, 90, 0, 0, 0]}
  pass_start: {frame: PCS, X: [-250, -150, -300, 90, 0, 0, 0]}
  out: {frame: PCS, X: [0, 150, 0, 90, 0, 0, 0]}

steps:
  - ptp: {to: home, speed: 30%}
  - io: {gripper: open}
  - ptp: {to: above_load, speed: 60%}
  - wait: {signal: part_present, timeout: 30}
  - lin: {to: pick, speed: 150, blend: 0}
  - io: {gripper: close}
  - wait: {signal: gripper_closed, timeout: 5}
  - lin: {to: above_load, speed: 250, blend: 0}

  - ptp: {to: above_wash, speed: 60%}
  - chamber:
      name: washing
      max_time: 240
      steps:
        - lin: {to: pass_start, speed: 200, blend: 0}
        - io: {spray: on}
        - repeat:
            times: 2
            steps:
              - comment: serpentine at the jets' focal depth, along the chamber
                nurbs:
                  degree: 3
                  control_points:
                    - [-250, -150, -300]
                    - [-250, -150, -100]
                    - [-50, -150, -100]
                    - [-50, -150, 100]
                    - [150, -150, 100]
                    - [150, -150, 300]
                  speed: 120
                  blend: 0
              - comment: back again, deeper and tilted towards the lower jets
                nurbs:
                  degree: 3
                  control_points:
                    - [150, -150, 300]
                    - [100, -190, 100]
                    - [-50, -190, 100]
                    - [-50, -190, -100]
                    - [-250, -190, -100]
                    - [-250, -150, -300]
                  end: {alpha: 0, beta: 10}
                  speed: 120
                  blend: 0
              - lin: {to: pass_start, speed: 100, blend: 0}
        - comment: figure-eight over the weld seams, weighted towards the seam corners
          nurbs:
            degree: 3
            control_points:
              - [-250, -150, -300]
              - [-50, -150, -150]
              - [-250, -150, 0]
              - [-50, -150, 150]
              - [-250, -150, 300]
            weights: [1, 2, 1, 2, 1]
            knots: [0, 0, 0, 0, 0.5, 1, 1, 1, 1]
            speed: 100
            blend: 0
        - io: {spray: off}
        - dwell: 4.0
        - lin: {to: out, speed: 200, blend: 0}

  - ptp: {to: above_rinse, speed: 60%}
  - chamber:
      name: rinsing
      max_time: 60
      steps:
        - lin: {to: {frame: PCS, X: [-200, -150, -200, 90, 0, 0, 0]}, speed: 200, blend: 0}
        - io: {rinse: on}
        - nurbs:
            degree: 2
            control_points: [[-200, -150, -200], [100, -150, -200], [100, -150, 200], [-200, -150, 200]]
            end: {beta: -8}
            speed: 150
            blend: 0
        - io: {rinse: off}
        - dwell: 2.0
        - lin: {to: out, speed: 200, blend: 0}

  - ptp: {to: above_unload, speed: 60%}
  - lin: {to: place, speed: 150, blend: 0}
  - io: {gripper: open}
  - lin: {to: above_unload, speed: 250, blend: 0}
  - ptp: {to: home, speed: 60%}
