# Broken on purpose: line 9, steps[0].chamber.steps[0].io.nozzle is not an output
# (allowed: spray, rinse, air, dryer, ultrasonic, gripper).
# expect: line=9 path=steps[0].chamber.steps[0].io.nozzle message=unknown key; expected one of: spray, rinse, air, dryer, ultrasonic, gripper
recipe: unknown-signal
steps:
  - chamber:
      name: washing
      steps:
        - io: {nozzle: on}
