# Broken on purpose: line 8, points.home.joints has 6 values; ACS needs 7
# (d1, th1, th2, th3, l1, l2, l3).
# expect: line=8 path=points.home.joints message=must have 7 values \[d1, th1, th2, th3, l1, l2, l3\], got 6
recipe: six-joints
points:
  home:
    frame: ACS
    joints: [600, 0, 60, 30, 63.639, 63.639]
steps:
  - ptp: {to: home}
