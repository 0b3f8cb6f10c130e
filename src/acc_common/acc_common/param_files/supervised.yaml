# Parameters of the supervised stack for the six section-6 scenarios (the 12.5 t vehicle with a
# 3-speed gearbox of vehicle_sim/scenarios/*.yaml):  acc-run --supervisor --params supervised
# The lesson's reference drive uses none of this (every switch below defaults to off).
acc_outer:
  ros__parameters:
    stop_speed_mps: 0.5
    stop_decel_mps2: 1.0
    kinematic_braking: true
    # close in on a lead only while one braking at 3.5 m/s^2 (ordinary traffic) would need at
    # most 0.7 of the ACC's authority: closing at +3 m/s from a 2.4 s gap, the ACC met a lead
    # braking at 3.3 with more than its authority needed (partial braking in 4.0 % of the
    # ordinary sweep's drives, 0.1 % with this; following at the lead's speed is left as is)
    reserve_lead_decel_mps2: 3.5
    reserve_share: 0.7
adaptive_inner:
  ros__parameters:
    torque_min_nm: -10000.0
    torque_max_nm: 2500.0
    # gear 1's nominal (b_1 = 0.9 * 9.6 / (12500 kg * 0.32 m) = 2.16e-3), about 8 % off
    theta_init: [500.0, 40.0, 2.5, 0.2, 500.0]
    theta_lower: [150.0, 0.0, 0.0, 0.0, 150.0]
    theta_upper: [1400.0, 200.0, 20.0, 2.0, 1400.0]
    theta_leak: [500.0, 40.0, 2.5, 0.2, 500.0]
    saturation_gating: true
    sigma_leakage: 0.01
    dead_zone_mps: 0.01
    torque_rate_max_nmps: 4000.0
    bumpless_transfer: true
    standstill_hold_nm: 400.0
    gear_scheduling: true
    gear_gains_nominal: [2.16e-3, 1.44e-3, 9.0e-4]
    road_gating: true
    command_anti_windup: true
    # the supervisor's jerk limit trims a noisy request by 10-30 N m a sample: that is not
    # an override (at 1 N m the command speed was reset to the vehicle's every sample, so the
    # tracking error that makes a laden truck brake harder never built up: 2.1 m/s^2 for the
    # ACC's 3.5, and partial braking in 6.5 % of the ordinary sweep's drives; 4.0 % at 100,
    # 3.9 % at 200, where the 8 % climb's tracking error grew from 0.02 to 0.06 m/s)
    override_tolerance_nm: 100.0
rls_monitor:
  ros__parameters:
    gear_mode: banks
    gear_validation_samples: 20
    standstill_speed_mps: 0.1
    driveline_efficiency: 0.9
    gear_ratios: [9.6, 6.4, 4.0]
    wheel_radius_m: 0.32
    excitation_gating: true
    covariance_trace_max: 10000.0
    beta_init: [2.0, 0.1, 0.1, 0.1]
    road_share_max: 0.5
safety_supervisor:
  ros__parameters:
    gear_gains_nominal: [2.16e-3, 1.44e-3, 9.0e-4]
    torque_min_nm: -10000.0
    torque_max_nm: 2500.0
