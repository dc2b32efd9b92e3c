# Broken on purpose: line 4, recipe = Degrease Housing (names are lowercase [a-z0-9_-]).
# and line 8, steps[0].ptp.to = 42 is neither a point name nor a target.
# expect: line=4 path=recipe message=must be a recipe name
recipe: Degrease Housing
# expect: line=8 path=steps[0].ptp.to message=must be a point name,
description: a name with capitals and a space
steps:
  - ptp: {to: 42}
