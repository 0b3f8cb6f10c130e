# Queue traffic: to a standstill and away again, twice (v = 0 for the regressor, RLS, v_c).
name: stop_and_go
description: >-
  Lead at 12 m/s stops (-2 m/s^2), stands 8 s, drives off to 12 m/s (+1.5 m/s^2), stops again
  and drives off. Ego follows through v = 0 and every gear. 12.5 t, 3-speed gearbox.
dt_s: 0.01
duration_s: 70.0
gravity_mps2: 9.81
lead:
  x0_m: 30.0
  v0_mps: 12.0
  v_min_mps: 0.0
  accel_mps2:
    type: piecewise
    default: 0.0
    segments:
      - [5.0, 11.0, -2.0]
      - [19.0, 27.0, 1.5]
      - [35.0, 41.0, -2.0]
      - [47.0, 55.0, 1.5]
ego:
  x0_m: 0.0
  v0_mps: 12.0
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
