# Broken on purpose: line 5, units.length = inch; recipes are in mm and deg only.
# expect: line=5 path=units.length message=must be 'mm'
recipe: units-inch
units:
  length: inch
  angle: deg
steps:
  - dwell: 1
