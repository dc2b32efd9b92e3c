# Broken on purpose: line 7, points.p.X[2] = .nan (coordinates must be finite numbers).
# expect: line=7 path=points.p.X[2] message=must be a finite number
recipe: nan-coordinate
points:
  p:
    frame: MCS
    X: [-1300, 1050, .nan, 90, 0, 0, 0]
steps:
  - ptp: {to: p}
