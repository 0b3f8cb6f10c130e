# Stop-and-go behind a lead, the 12.5 t truck unladen to laden (25 t) on -8 % to +10 %: the
# truck must stop behind the lead and drive off after it every time (never `stuck`: standing
# for more than 3 s while the lead drives away and the ACC asks to go).
#   acc-sweep stop_and_go_truck.yaml --out DIR
name: stop_and_go_truck
family: stop_and_go
base: truck_brake_laden_flat
duration_s: 60.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [5.0, 15.0]}
  headway_s: {range: [1.4, 2.5]}
  decel_mps2: {range: [1.0, 3.0]}
  accel_mps2: {range: [0.5, 1.5]}
  stop_s: {range: [2.0, 8.0]}
  road.grade_rad: {range: [-0.08, 0.10]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
fixed:
  start_s: 5.0
  cycles: 2
plot: [road.grade_rad, powertrain.payload_kg]
sampling: {method: sobol, drives: 512, seed: 2033}
chunk: 512
pass: {min_gap_m: 2.0}
