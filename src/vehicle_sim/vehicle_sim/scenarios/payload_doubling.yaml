# Section 6.1: shifts between gears 2 and 3, a payload that doubles the mass, steady cruise.
name: payload_doubling
description: >-
  Lead alternates between 16 and 10 m/s (ego shifts 3->2->3 each time); from 50 s to 53 s the
  payload ramps to 12.5 t (the mass doubles); the speed cycles go on, then steady cruise from
  110 s. 12.5 t vehicle, 3-speed gearbox.
dt_s: 0.01
duration_s: 140.0
gravity_mps2: 9.81
lead:
  x0_m: 34.0
  v0_mps: 16.0
  v_min_mps: 0.0
  accel_mps2:
    type: piecewise
    default: 0.0
    segments:
      - [8.0, 14.0, -1.0]
      - [22.0, 28.0, 1.0]
      - [36.0, 42.0, -1.0]
      - [50.0, 56.0, 1.0]
      - [64.0, 70.0, -1.0]
      - [78.0, 84.0, 1.0]
      - [92.0, 98.0, -1.0]
      - [104.0, 110.0, 1.0]
ego:
  x0_m: 0.0
  v0_mps: 16.0
road: {grade_rad: 0.0, a0_mps2: 0.08, a1_per_s: 0.005, a2_per_m: 0.0004}
powertrain:
  mass_kg: 12500.0
  payload_kg: {type: linear, points: [[50.0, 0.0], [53.0, 12500.0]]}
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
