# Short recipe for the HMI browser tests: home, one pass through the washing chamber, home.
recipe: hmi-short
description: HMI test, about 10 s
units: {length: mm, angle: deg}
tool: {name: gripper, z: 120}
defaults: {speed: 60%, cp_speed: 250, blend: 0, elbow: 1}
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: home, speed: 60%}
  - ptp: {to: above_wash, speed: 60%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -100, 0, 90, 0, 0, 0]}, speed: 250}
        - io: {spray: on}
        - lin: {to: {frame: PCS, X: [0, -100, 250, 90, 0, 0, 0]}, speed: 250}
        - io: {spray: off}
        - lin: {to: above_wash, speed: 250}
  - ptp: {to: home, speed: 60%}
