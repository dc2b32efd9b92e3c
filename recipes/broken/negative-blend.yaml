# Broken on purpose: line 9, defaults.blend = -2 and line 10, defaults.cp_speed = 1500
# (blend >= 0 mm; CP speed at most the TCP limit, 1000 mm/s).
# expect: line=9 path=defaults.blend message=must be >= 0 and <= 500 mm
# expect: line=10 path=defaults.cp_speed message=must be > 0 and <= 1000 mm/s
recipe: negative-blend
defaults:
  speed: 50%
  # zone radius and TCP speed
  blend: -2
  cp_speed: 1500
steps:
  - dwell: 1
