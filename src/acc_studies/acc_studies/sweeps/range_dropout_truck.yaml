# Stale radar during hard lead braking: sensor_dropout_truck.yaml with the radar's
# range repeating its last value for 0.2-2 s instead of its range rate.  Every preventable
# drive must keep 2 m.   acc-sweep range_dropout_truck.yaml --out DIR
name: range_dropout_truck
family: lead_braking
base: truck_brake_laden_flat
duration_s: 25.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [15.0, 30.0]}
  headway_s: {range: [1.0, 2.5]}
  decel_mps2: {range: [3.0, 8.0]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  sensors.lead_position.dropout_at_s: {range: [4.0, 5.5]}
  sensors.lead_position.dropout_s: {range: [0.2, 2.0]}
  sensors.lead_position.noise_std: {range: [0.0, 0.25]}
  sensors.lead_speed.noise_std: {range: [0.0, 0.1]}
fixed:
  brake_at_s: 5.0
plot: [decel_mps2, sensors.lead_position.dropout_s]
sampling: {method: sobol, drives: 1024, seed: 2029}
chunk: 512
pass: {min_gap_m: 2.0}
