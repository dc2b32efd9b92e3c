# Broken on purpose: line 9, steps[1].lin.sped is a typo of speed (unknown keys are refused).
# expect: line=9 path=steps[1].lin.sped message=unknown key \(did you mean speed\?\)
recipe: unknown-key
points:
  a: {frame: MCS, X: [-1300, 1050, 1700, 90, 0, 0, 0]}
  b: {frame: MCS, X: [-1300, 1050, 2900, 90, 0, 0, 0]}
steps:
  - ptp: {to: a}
  - lin: {to: b, sped: 200}
