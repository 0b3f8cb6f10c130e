# A string's test drive (section 3.2): the lead cruises, dips its speed by 2 m/s and returns;
# run as a platoon (vehicle_sim platoon_vehicles:=N) each follower starts as the ego does here.
name: platoon_dip
description: >-
  Lead and ego at 20 m/s, the ego at the policy's gap (s0 + h v = 36 m); at 20 s the lead brakes
  at 1 m/s^2 for 2 s and accelerates back to 20 m/s in 2 s. Flat road, constant gain: what
  travels down a platoon is the dip alone.
dt_s: 0.01
duration_s: 60.0
gravity_mps2: 9.81
lead:
  x0_m: 40.8   # 36 m bumper gap + the lead's 4.8 m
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
