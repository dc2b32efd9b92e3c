# Broken on purpose (found by the compiler): line 17, the NURBS starts 200 mm from where the
# robot is after the lin (the first control point must be the start of the path).
# expect: line=17 path=steps[1].chamber.steps[1].nurbs.control_points[0] message=the first control point must be the start of the path
recipe: nurbs-gap
tool: {z: 120}
points:
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [-250, -150, -100, 90, 0, 0, 0]}}
        - nurbs:
            degree: 2
            control_points:
              - [-250, -150, -300]
              - [-50, -150, -100]
              - [-50, -150, 100]
        - lin: {to: above_wash}
