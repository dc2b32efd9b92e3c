# Broken on purpose (found by the compiler): line 10, there is no chamber "pickling" in the
# cell (chambers: washing, rinsing, drying), and line 14 uses a point that is neither in the
# recipe nor taught.
# expect: line=10 path=steps[0].chamber.name message=chamber 'pickling' is not a chamber of the cell
# expect: line=14 path=steps[1].ptp.to message=point 'park' is neither a point of the recipe nor a taught point
recipe: unknown-chamber
steps:
  - chamber:
      # the frame is taken from the chamber's name
      name: pickling
      steps:
        - dwell: 2
  - ptp:
      to: park
