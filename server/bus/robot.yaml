# AGEBOT robot config: the one file that holds the design parameters (eq. 2 of the paper),
# the axis limits and the drive parameters. Lengths in mm, angles in deg, time in s.
units: {length: mm, angle: deg}
geometry:            # ERRATA.md reference values
  L1: 250.0          # arm base above the belt carriage
  L2: 900.0
  L3: 800.0
  L4: 350.0
  L5: 150.0          # offset of the SM end frame along y4
  a1: 300.0          # PM base triangle side
  a2: 160.0          # PM platform triangle side
  l: 280.0           # PM link length
  v: 300.0           # platform centre above the PM base
  psi: -60.0         # platform torsion at home (reproduces eq. 14)
axes:                # range, max velocity / acceleration / jerk (mm or deg based)
  d1:  {min: 0.0,    max: 6000.0, max_velocity: 1500.0, max_acceleration: 3000.0, max_jerk: 30000.0}
  th1: {min: -150.0, max: 150.0,  max_velocity: 114.59156, max_acceleration: 343.77468, max_jerk: 3437.7468}
  th2: {min: -150.0, max: 150.0,  max_velocity: 114.59156, max_acceleration: 343.77468, max_jerk: 3437.7468}
  th3: {min: -150.0, max: 150.0,  max_velocity: 114.59156, max_acceleration: 343.77468, max_jerk: 3437.7468}
  l1:  {min: -100.0, max: 250.0,  max_velocity: 500.0, max_acceleration: 5000.0, max_jerk: 100000.0}
  l2:  {min: -100.0, max: 250.0,  max_velocity: 500.0, max_acceleration: 5000.0, max_jerk: 100000.0}
  l3:  {min: -100.0, max: 250.0,  max_velocity: 500.0, max_acceleration: 5000.0, max_jerk: 100000.0}
tcp:                 # CP limits of the TCP, and the manual-mode (T1) speed limit
  max_velocity: 1000.0
  max_acceleration: 4000.0
  max_jerk: 40000.0
  manual_velocity: 250.0
tool: {x: 0.0, y: 0.0, z: 0.0, alpha: 0.0, beta: 0.0, gamma: 0.0}
