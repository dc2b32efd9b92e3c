# Broken on purpose: line 9, `speed` is indented less than `to`: a YAML syntax error.
# expect: line=9 path= message=YAML syntax
recipe: bad-indentation
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
steps:
  - ptp:
      to: home
     speed: 50%
