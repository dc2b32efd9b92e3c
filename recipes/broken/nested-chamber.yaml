# Broken on purpose: line 14, steps[0].chamber.steps[1].repeat.steps[1].chamber: chambers do
# not nest (this one would sit inside washing).
# expect: line=14 path=steps[0].chamber.steps[1].repeat.steps[1].chamber message=chambers do not nest
recipe: nested-chamber
steps:
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: 200}
        - repeat:
            times: 2
            steps:
              - io: {spray: on}
              - chamber:
                  name: rinsing
                  steps:
                    - dwell: 1
