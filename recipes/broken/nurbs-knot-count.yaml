# Broken on purpose: line 14, steps[0].chamber.steps[1].nurbs.knots has 8 values; 5 control
# points of degree 3 need 5 + 3 + 1 = 9.
# expect: line=14 path=steps[0].chamber.steps[1].nurbs.knots message=needs n_control \+ degree \+ 1 = 5 \+ 3 \+ 1 = 9 knots, got 8
recipe: nurbs-knot-count
steps:
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [-250, -150, -300, 90, 0, 0, 0]}, speed: 200}
        - nurbs:
            degree: 3
            control_points: [[-250, -150, -300], [-50, -150, -150], [-250, -150, 0], [-50, -150, 150], [-250, -150, 300]]
            weights: [1, 2, 1, 2, 1]
            knots: [0, 0, 0, 0, 1, 1, 1, 1]
            speed: 100
