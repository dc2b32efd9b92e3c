# Broken on purpose: line 12, steps[1].chamber.steps[0].lin.speed = -5 (CP speed must be > 0 mm/s).
# expect: line=12 path=steps[1].chamber.steps[0].lin.speed message=must be > 0 and <= 1000 mm/s
recipe: negative-cp-speed
tool: {z: 120}
points:
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash, speed: 50%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: -5}
        - lin: {to: above_wash, speed: 200}
