# Broken on purpose: line 8, steps[1].dwell = 7200 s is above the 3600 s cap
# (and line 13, steps[2].chamber.dwell is longer than its max_time).
# expect: line=8 path=steps[1].dwell message=must be >= 0 and <= 3600 s
# expect: line=13 path=steps[2].chamber.dwell message=dwell = 200 s is longer than max_time = 100 s
recipe: dwell-too-long
steps:
  - io: {gripper: close}
  - dwell: 7200
  - chamber:
      name: drying
      max_time: 100
      # the soak must fit in the chamber's time budget
      dwell: 200
      steps: []
