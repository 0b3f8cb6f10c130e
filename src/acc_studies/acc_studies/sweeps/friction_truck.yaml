# The lead-braking family (Euro NCAP CCRb-style) on roads from dry asphalt down to ice, in front
# of the 12.5 t truck unladen to laden (25 t), on descents and climbs: does the supervised stack
# stop wherever the road lets a careful driver stop?  The lead brakes on the same road, as hard
# as it carries (a lead cannot brake at 8 m/s^2 on ice); the reference brakes on it too.
#   acc-sweep friction_truck.yaml --out DIR
name: friction_truck
family: lead_braking
base: truck_brake_laden_flat
duration_s: 60.0
stack: {params: [supervised], supervisor: true}
parameters:
  road.friction: {range: [0.1, 1.0]}
  decel_mps2: {range: [2.0, 8.0]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  road.grade_rad: {range: [-0.06, 0.06]}
  speed_mps: {range: [8.0, 30.0]}
  headway_s: {range: [0.8, 2.5]}
fixed:
  brake_at_s: 5.0
plot: [road.friction, decel_mps2]
sampling: {method: sobol, drives: 1024, seed: 2027}
chunk: 512
pass: {min_gap_m: 2.0}
