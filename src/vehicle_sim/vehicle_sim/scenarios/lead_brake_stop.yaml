# Section 6.2: the lead brakes hard to a standstill; only the supervisor's margin saves the gap.
name: lead_brake_stop
description: >-
  Ego follows a lead at 25 m/s at the policy gap; at 10 s the lead brakes at 6 m/s^2 to a
  standstill (beyond the ACC's 3.5 m/s^2). 12.5 t vehicle with a 3-speed gearbox.
dt_s: 0.01
duration_s: 30.0
gravity_mps2: 9.81
lead:
  x0_m: 48.0
  v0_mps: 25.0
  v_min_mps: 0.0
  accel_mps2: {type: piecewise, default: 0.0, segments: [[10.0, 30.0, -6.0]]}
ego:
  x0_m: 0.0
  v0_mps: 25.0
road: {grade_rad: 0.0, a0_mps2: 0.08, a1_per_s: 0.005, a2_per_m: 0.0004}
powertrain:
  mass_kg: 12500.0
  wheel_radius_m: 0.32
  efficiency: 0.9
  gear_ratios: [9.6, 6.4, 4.0]
  upshift_mps: [7.0, 14.0]
  downshift_mps: [5.0, 12.0]
  torque_min_nm: -10000.0
  torque_max_nm: 2500.0
# air brakes build their pressure up: released to full braking in 0.4 s (UN R13 Annex 6 allows
# 0.6 s to 75 % of the asymptotic pressure); the plant, not the controller, limits the onset
actuator: {brake_rise_s: 0.4}
