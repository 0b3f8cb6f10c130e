# Stale radar during hard lead braking: the lead-braking family in front of the
# 12.5 t truck, unladen to laden, with the radar's range rate repeating its last value for
# 0.2-2 s from around the moment the lead brakes, on top of the radar's noise (up to the stated
# 0.25 m and 0.1 m/s).  Every preventable drive must keep 2 m.  range_dropout_truck.yaml
# freezes the range instead.   acc-sweep sensor_dropout_truck.yaml --out DIR
name: sensor_dropout_truck
family: lead_braking
base: truck_brake_laden_flat
duration_s: 25.0
stack: {params: [supervised], supervisor: true}
parameters:
  speed_mps: {range: [15.0, 30.0]}
  headway_s: {range: [1.0, 2.5]}
  decel_mps2: {range: [3.0, 8.0]}
  powertrain.payload_kg: {range: [0.0, 12500.0]}
  sensors.lead_speed.dropout_at_s: {range: [4.0, 5.5]}
  sensors.lead_speed.dropout_s: {range: [0.2, 2.0]}
  sensors.lead_position.noise_std: {range: [0.0, 0.25]}
  sensors.lead_speed.noise_std: {range: [0.0, 0.1]}
fixed:
  brake_at_s: 5.0
plot: [decel_mps2, sensors.lead_speed.dropout_s]
sampling: {method: sobol, drives: 1024, seed: 2028}
chunk: 512
pass: {min_gap_m: 2.0}
