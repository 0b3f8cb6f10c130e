# The lesson's reference drive (section 9 listing), every number as the listing has it.
name: reference
description: >-
  Faster lead at 24 m/s brakes (20-24 s, -1.5 m/s^2), accelerates (40-46 s, +1 m/s^2) and brakes
  again (60-64 s, -1 m/s^2); 3 % sinusoidal grade; the propulsion gain drops from 9.0e-4 to
  7.2e-4 at 45 s (payload, gear or efficiency change).
dt_s: 0.01
duration_s: 80.0
gravity_mps2: 9.81
lead:
  x0_m: 45.0
  v0_mps: 24.0
  v_min_mps: 5.0
  accel_mps2:
    type: piecewise
    default: 0.0
    segments:
      - [20.0, 24.0, -1.5]
      - [40.0, 46.0, 1.0]
      - [60.0, 64.0, -1.0]
ego:
  x0_m: 0.0
  v0_mps: 20.0
road:
  grade_rad: {type: sine, amplitude: 0.03, omega_radps: 0.08}
  a0_mps2: 0.08
  a1_per_s: 0.005
  a2_per_m: 0.0004
powertrain:
  gain: {type: steps, initial: 9.0e-4, steps: [[45.0, 7.2e-4]]}
  # the listing's torque saturation: the controller never asks for more, so the actuator's
  # range changes nothing of the drive; it gives full braking a meaning (preventability)
  torque_min_nm: -2500.0
  torque_max_nm: 2500.0
