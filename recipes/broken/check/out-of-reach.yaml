# Broken on purpose (found by the pre-flight check): line 9, the target is 2.6 m across the
# line from the belt; the arm (L2 + L3 = 1.7 m) cannot reach it.
# expect: line=9 path=steps[1].ptp.to message=unreachable
recipe: out-of-reach
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
steps:
  - ptp: {to: home, speed: 50%}
  - ptp: {to: {frame: MCS, X: [-2600, 800, 1700, 90, 0, 0, 0]}, speed: 50%}
  - ptp: {to: home, speed: 50%}
