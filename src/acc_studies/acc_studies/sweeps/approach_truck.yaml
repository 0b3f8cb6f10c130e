# Coming up on a stationary (Euro NCAP CCRs) or slower (CCRm) vehicle from far, in the 12.5 t
# truck unladen to laden, on descents and climbs: the ACC must slow down in time by itself, and
# nothing is preventable that the reference cannot stop for.
#   acc-sweep approach_truck.yaml --out DIR
name: approach_truck
family: approach
base: truck_brake_laden_flat
duration_s: 40.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [10.0, 30.0]}
  lead_speed_mps: {range: [0.0, 20.0]}
  gap_m: {range: [120.0, 250.0]}
  road.grade_rad: {range: [-0.06, 0.06]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  sensors.lead_position.noise_std: {range: [0.0, 0.25]}
  sensors.lead_speed.noise_std: {range: [0.0, 0.1]}
plot: [speed_mps, lead_speed_mps]
sampling: {method: sobol, drives: 1024, seed: 2031}
chunk: 512
pass: {min_gap_m: 2.0}
