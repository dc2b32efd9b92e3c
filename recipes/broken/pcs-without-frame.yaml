# Broken on purpose: line 8, steps[0].lin.to.frame = PCS outside any chamber, without pcs and
# without defaults.pcs: there is no frame to resolve it in.
# expect: line=8 path=steps[0].lin.to.frame message=frame PCS needs a PCS frame
recipe: pcs-without-frame
steps:
  - lin:
      to:
        frame: PCS
        X: [0, -150, 0, 90, 0, 0, 0]
      speed: 100
