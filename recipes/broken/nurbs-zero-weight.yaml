# Broken on purpose: line 14, steps[0].chamber.steps[1].nurbs.weights[2] = 0 (weights must be > 0).
# expect: line=14 path=steps[0].chamber.steps[1].nurbs.weights[2] message=must be > 0
recipe: nurbs-zero-weight
steps:
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [-250, -150, -300, 90, 0, 0, 0]}, speed: 200}
        - nurbs:
            control_points: [[-250, -150, -300], [-50, -150, -150], [-250, -150, 0], [-50, -150, 150]]
            weights:
              - 1
              - 2
              - 0
              - 1
            speed: 100
