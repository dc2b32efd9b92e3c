# AGEBOT robot config: the one file that holds the design parameters (eq. 2 of the paper),
# the axis limits and the drive parameters. Lengths in mm, angles in deg, time in s.
units: {length: mm, angle: deg}
geometry:            # reference values (docs/architecture.md "Reference robot")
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
# the mounted gripper: the TCP 120 mm along the platform's z (the example recipes' tool too);
# the collision model hangs the gripper and a part there, the HMI draws it
tool: {x: 0.0, y: 0.0, z: 120.0, alpha: 0.0, beta: 0.0, gamma: 0.0}
# where the simulated drives start: over the belt's start, wrist pointing down at y = 1139 mm,
# high enough that the gripper and its part clear every wall along the whole belt (59 mm)
home: {d1: 100.0, th1: 0.0, th2: 80.0, th3: 10.0, l1: 63.6387, l2: 63.6387, l3: 63.6387}
# Simulated servo drives (server/drives/params.py has the same defaults and every key's meaning).
# Motor side in SI: inertia kg m^2, torque N m, current A, voltage V, resistance Ohm, inductance H,
# friction N m s/rad and N m, speeds rad/s. Load side: load_inertia kg m^2 (rotary) or kg (linear,
# the moving mass); travel_per_rev mm per motor revolution (linear), gear_ratio motor rev per joint
# rev (rotary); following_error_window mm or deg; quick_stop_deceleration / _jerk in mm or deg
# based units (default: the axis max_acceleration / max_jerk above). Times in s, bandwidths in Hz,
# position_gain in 1/s, watchdog_cycles in 0.5 ms samples. `common` applies to every axis.
drives:
  common:
    max_voltage: 300.0           # DC bus / sqrt(3)
    current_bandwidth: 1000.0    # current PI, pole-zero cancellation, 16 kHz loop
    velocity_feedforward: 1.0
    acceleration_feedforward: 1.0
    following_error_time: 0.005  # outside the window this long: fault 0x8611
    overcurrent_factor: 1.5      # trip at 1.5 x max_current: fault 0x2310
    watchdog_cycles: 400         # 200 ms without a fresh setpoint: quick stop, fault 0x8130
    quick_stop_option: 2         # CiA 402 0x605A: ramp, then Switch on disabled
    encoder_timeout: 0.002       # encoder position not refreshed this long: fault 0x7305
    jitter_buffer: 0.004         # real time, frames without a timestamp: play-out delay
  d1:  {travel_per_rev: 40.0, load_inertia: 250.0, motor_inertia: 1.0e-3, torque_constant: 1.2,
        resistance: 0.8, inductance: 5.0e-3, max_current: 15.0, viscous_friction: 1.0e-3,
        coulomb_friction: 0.5, friction_band: 0.5, brake_torque: 20.0, speed_bandwidth: 100.0,
        position_gain: 150.0, following_error_window: 2.0}
  th1: {gear_ratio: 100.0, load_inertia: 20.0, motor_inertia: 3.0e-4, torque_constant: 0.9,
        resistance: 1.2, inductance: 6.0e-3, max_current: 12.0, viscous_friction: 2.0e-4,
        coulomb_friction: 0.1, friction_band: 0.5, brake_torque: 8.0, speed_bandwidth: 100.0,
        position_gain: 150.0, following_error_window: 0.2}
  th2: {gear_ratio: 100.0, load_inertia: 6.0, motor_inertia: 3.0e-4, torque_constant: 0.9,
        resistance: 1.2, inductance: 6.0e-3, max_current: 12.0, viscous_friction: 2.0e-4,
        coulomb_friction: 0.1, friction_band: 0.5, brake_torque: 8.0, speed_bandwidth: 100.0,
        position_gain: 150.0, following_error_window: 0.2}
  th3: {gear_ratio: 100.0, load_inertia: 1.0, motor_inertia: 3.0e-4, torque_constant: 0.9,
        resistance: 1.2, inductance: 6.0e-3, max_current: 12.0, viscous_friction: 2.0e-4,
        coulomb_friction: 0.1, friction_band: 0.5, brake_torque: 8.0, speed_bandwidth: 100.0,
        position_gain: 150.0, following_error_window: 0.2}
  l1:  {travel_per_rev: 10.0, load_inertia: 8.0, motor_inertia: 3.0e-5, torque_constant: 0.35,
        resistance: 2.0, inductance: 4.0e-3, max_current: 6.0, viscous_friction: 3.0e-5,
        coulomb_friction: 0.03, friction_band: 1.0, brake_torque: 2.0, speed_bandwidth: 150.0,
        position_gain: 200.0, following_error_window: 1.0}
  l2:  {travel_per_rev: 10.0, load_inertia: 8.0, motor_inertia: 3.0e-5, torque_constant: 0.35,
        resistance: 2.0, inductance: 4.0e-3, max_current: 6.0, viscous_friction: 3.0e-5,
        coulomb_friction: 0.03, friction_band: 1.0, brake_torque: 2.0, speed_bandwidth: 150.0,
        position_gain: 200.0, following_error_window: 1.0}
  l3:  {travel_per_rev: 10.0, load_inertia: 8.0, motor_inertia: 3.0e-5, torque_constant: 0.35,
        resistance: 2.0, inductance: 4.0e-3, max_current: 6.0, viscous_friction: 3.0e-5,
        coulomb_friction: 0.03, friction_band: 1.0, brake_torque: 2.0, speed_bandwidth: 150.0,
        position_gain: 200.0, following_error_window: 1.0}
