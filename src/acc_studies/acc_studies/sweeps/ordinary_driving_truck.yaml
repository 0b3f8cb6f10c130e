# Ordinary traffic in front of the 12.5 t truck: a lead that brakes mildly (at most
# 3.5 m/s^2, ISO 15622's authority) from a gap at or beyond the policy's 1.4 s, unladen to
# laden, on descents and climbs, through radar noise (up to the stated 0.25 m and 0.1 m/s) and
# actuator lag.  The ACC alone must handle every drive: no emergency braking at all.
#   acc-sweep ordinary_driving_truck.yaml --out DIR
name: ordinary_driving_truck
family: lead_braking
base: truck_brake_laden_flat
duration_s: 40.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [8.0, 30.0]}
  headway_s: {range: [1.4, 3.0]}
  decel_mps2: {range: [0.5, 3.5]}
  road.grade_rad: {range: [-0.06, 0.06]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  sensors.lead_position.noise_std: {range: [0.0, 0.25]}
  sensors.lead_speed.noise_std: {range: [0.0, 0.1]}
  actuator.lag_s: {range: [0.0, 0.2]}
fixed:
  brake_at_s: 5.0
plot: [headway_s, decel_mps2]
sampling: {method: sobol, drives: 1024, seed: 2030}
chunk: 512
pass: {min_gap_m: 2.0}
