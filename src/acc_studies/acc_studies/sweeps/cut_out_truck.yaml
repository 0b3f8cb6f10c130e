# The lead changes lanes and reveals a stopped or slow vehicle further ahead (UN R157's
# cut-out), in front of the 12.5 t truck unladen to laden: how much of it is preventable, and
# does the stack stop wherever the reference does?
#   acc-sweep cut_out_truck.yaml --out DIR
name: cut_out_truck
family: cut_out
base: truck_brake_laden_flat
duration_s: 40.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [10.0, 30.0]}
  headway_s: {range: [1.4, 2.5]}
  gap_fraction: {range: [2.0, 6.0]}
  revealed_speed_mps: {range: [0.0, 15.0]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  road.grade_rad: {range: [-0.06, 0.06]}
fixed:
  at_s: 5.0
plot: [gap_fraction, revealed_speed_mps]
sampling: {method: sobol, drives: 1024, seed: 2032}
chunk: 512
pass: {min_gap_m: 2.0}
