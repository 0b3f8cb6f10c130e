# Section 6.2 watchdog: the adaptive inner loop hangs mid-drive and publishes nothing more.
name: controller_stops
description: >-
  Lead at 22 m/s; at 15 s adaptive_inner hangs (acc-run stops executing it: SIGSTOP with a
  process per node). The supervisor's watchdog must bring the ego to a controlled stop.
  12.5 t vehicle, 3-speed gearbox.
dt_s: 0.01
duration_s: 35.0
gravity_mps2: 9.81
lead:
  x0_m: 44.0
  v0_mps: 22.0
  v_min_mps: 0.0
ego:
  x0_m: 0.0
  v0_mps: 22.0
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
faults:
  - {at_s: 15.0, node: adaptive_inner, action: hang}
# air brakes build their pressure up: released to full braking in 0.4 s (UN R13 Annex 6 allows
# 0.6 s to 75 % of the asymptotic pressure); the plant, not the controller, limits the onset
actuator: {brake_rise_s: 0.4}
