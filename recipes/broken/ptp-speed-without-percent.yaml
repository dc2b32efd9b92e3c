# Broken on purpose: line 8, steps[0].ptp.speed = 80 has no % sign (PTP speed is a percent;
# mm/s would be a CP speed).
# expect: line=8 path=steps[0].ptp.speed message=must be a percent with a % sign
recipe: ptp-speed-without-percent
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
steps:
  - ptp: {to: home, speed: 80}
