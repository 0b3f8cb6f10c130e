# An 8 % climb and an 8 % descent (grade ramps over 5 s), behind a lead at 22 m/s.
name: climb_descent
description: >-
  Lead at 22 m/s; the road ramps to +8 % (10-15 s), holds to 40 s, ramps to -8 % by 50 s,
  holds to 75 s and returns to flat by 80 s. 12.5 t vehicle, 3-speed gearbox.
dt_s: 0.01
duration_s: 95.0
gravity_mps2: 9.81
lead:
  x0_m: 44.0
  v0_mps: 22.0
  v_min_mps: 0.0
ego:
  x0_m: 0.0
  v0_mps: 22.0
road:
  grade_rad:
    type: linear
    points: [[10.0, 0.0], [15.0, 0.0798], [40.0, 0.0798], [50.0, -0.0798], [75.0, -0.0798],
             [80.0, 0.0]]
  a0_mps2: 0.08
  a1_per_s: 0.005
  a2_per_m: 0.0004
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
