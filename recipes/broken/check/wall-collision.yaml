# Broken on purpose (found by the pre-flight check, not the loader): line 14, the lin goes
# 400 mm below the washing chamber's top; the wrist centre would be 280 mm deep and the arm's
# link L3 (O2-O3) would hit the near wall at x = -700 mm.
# expect: line=14 path=steps[1].chamber.steps[0].lin message=collision: link L3 \(O2-O3\) hits washing near wall
recipe: wall-collision
tool: {z: 120}
points:
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash, speed: 50%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -400, 0, 90, 0, 0, 0]}, speed: 100}
        - lin: {to: above_wash, speed: 100}
