# Broken on purpose: line 8, steps[0].chamber.steps[0].repeat.times = 5000 (1..1000).
# expect: line=8 path=steps[0].chamber.steps[0].repeat.times message=must be 1\.\.1000
recipe: repeat-times
steps:
  - chamber:
      name: rinsing
      steps:
        - repeat: {times: 5000, steps: [{dwell: 0.1}]}
