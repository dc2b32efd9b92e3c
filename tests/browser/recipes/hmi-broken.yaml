# Broken on purpose for the HMI tests: line 11, a LIN speed of -5 mm/s.
recipe: hmi-broken
units: {length: mm, angle: deg}
tool: {z: 120}
points:
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash, speed: 50%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: -5}
