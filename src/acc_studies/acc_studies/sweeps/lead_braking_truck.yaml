# The lead-braking family (Euro NCAP CCRb-style) in front of the 12.5 t truck of the section-6
# scenarios, unladen to laden (25 t), on descents and climbs, with sensor noise and actuator
# lag: where does the supervised stack fail?   acc-sweep lead_braking_truck.yaml --out DIR
name: lead_braking_truck
family: lead_braking
base: truck_brake_laden_flat
duration_s: 25.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [8.0, 30.0]}
  headway_s: {range: [0.5, 2.5]}
  decel_mps2: {range: [2.0, 8.0]}
  road.grade_rad: {range: [-0.06, 0.06]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  sensors.lead_position.noise_std: {range: [0.0, 0.3]}
  actuator.lag_s: {range: [0.0, 0.2]}
fixed:
  brake_at_s: 5.0
plot: [headway_s, decel_mps2]
sampling: {method: sobol, drives: 2048, seed: 2026}
chunk: 512
pass: {min_gap_m: 2.0}
