# Broken on purpose: line 8, steps[1] holds both ptp and lin: a step is exactly one action.
# expect: line=8 path=steps[1] message=a step needs exactly one of: .*; got ptp, lin
recipe: two-actions
points:
  a: {frame: MCS, X: [-1300, 1050, 1700, 90, 0, 0, 0]}
steps:
  - ptp: {to: a}
  - ptp: {to: a}
    lin: {to: a}
