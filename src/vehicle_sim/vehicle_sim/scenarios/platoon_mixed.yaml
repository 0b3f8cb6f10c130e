# A mixed string (section 3.2 with heterogeneous vehicles): platoon_dip's lead and road, and four
# followers that differ in propulsion gain (a heavier or weaker vehicle), rolling resistance and
# starting gap. acc-run runs it as a platoon (its platoon section); alone, it is follower 1.
name: platoon_mixed
description: >-
  Lead at 20 m/s dips by 2 m/s at 20 s; four followers: gains 9.0e-4, 7.2e-4, 1.08e-3, 8.1e-4
  m/s^2 per N m, rolling resistance 0.08-0.12 m/s^2, starting gaps 36, 30, 40, 36 m.
dt_s: 0.01
duration_s: 60.0
gravity_mps2: 9.81
lead:
  x0_m: 40.8
  v0_mps: 20.0
  length_m: 4.8
  accel_mps2:
    type: piecewise
    default: 0.0
    segments:
      - [20.0, 22.0, -1.0]
      - [22.0, 24.0, 1.0]
ego:
  x0_m: 0.0
  v0_mps: 20.0
road:
  grade_rad: 0.0
  a0_mps2: 0.08
  a1_per_s: 0.005
  a2_per_m: 0.0004
powertrain:
  gain: 9.0e-4
  torque_min_nm: -2500.0
  torque_max_nm: 2500.0
platoon:
  vehicles: 4
  followers:
    - {}
    - {powertrain.gain: 7.2e-4, road.a0_mps2: 0.12, gap_m: 30.0}
    - {powertrain.gain: 1.08e-3, road.a0_mps2: 0.10, gap_m: 40.0}
    - {powertrain.gain: 8.1e-4}
