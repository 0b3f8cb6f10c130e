# Emergency braking: a lead brakes hard to a standstill in front of a truck at the policy gap.
# Preventable by the reference of vehicle_sim.preventability (docs/safety.md); the supervised
# stack must stop behind it:  acc-run --supervisor --params supervised --scenario THIS
name: truck_brake_unladen_climb
description: >-
  Truck unladen (12.5 t) follows a lead at 25 m/s at the policy gap on a 5 % climb (+0.05 rad); at 10 s the lead brakes
  at 8.0 m/s^2 to a standstill. 3-speed gearbox, brakes of -10 kN m.
dt_s: 0.01
duration_s: 30.0
gravity_mps2: 9.81
lead:
  x0_m: 48.0
  v0_mps: 25.0
  v_min_mps: 0.0
  length_m: 4.8
  accel_mps2: {type: piecewise, default: 0.0, segments: [[10.0, 25.0, -8.0]]}
ego:
  x0_m: 0.0
  v0_mps: 25.0
road: {grade_rad: 0.05, a0_mps2: 0.08, a1_per_s: 0.005, a2_per_m: 0.0004}
powertrain:
  mass_kg: 12500.0
  payload_kg: 0.0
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
