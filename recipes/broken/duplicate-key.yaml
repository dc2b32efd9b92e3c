# Broken on purpose: line 9, the point `home` is defined twice (first at line 6).
# expect: line=9 path= message=duplicate key 'home' \(first at line 6\)
recipe: duplicate-key
points:
  # a first definition of home
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
  # the copy-paste that overrides it silently in plain YAML
  home: {frame: ACS, joints: [1600, 0, 60, 30, 63.639, 63.639, 63.639]}
steps:
  - ptp: {to: home}
