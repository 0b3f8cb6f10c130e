# The estimator's change detection (docs/change_detection.md): a CUSUM test on the normalized
# one-step residual of the RLS monitor, validated (persistence, torque applied) and answered by
# re-estimating from the change's onset with the gain's covariance raised.
#   acc-run --params change_detection               (the lesson's stack)
#   acc-run --supervisor --params supervised change_detection
# The change_ values below are the defaults, written out so that the file says what it
# switches on.  The test assumes that the model holds where it looks: so the file also stops
# updates at rest (the brakes hold the car) and bounds the covariance's trace (without it, the
# lesson's forgetting winds P up in steady cruise until the estimate follows the noise, which
# the test rightly reports as a change, every hold-off); the supervised file sets both already.
rls_monitor:
  ros__parameters:
    standstill_speed_mps: 0.1
    covariance_trace_max: 10000.0
    change_detection: true
    change_sigma_ratio: 3.0
    change_threshold: 25.0
    change_persistence_samples: 3
    change_min_torque_nm: 100.0
    change_noise_floor_mps2: 0.01
    change_noise_window_samples: 500
    change_holdoff_samples: 300
    change_replay_samples: 200
    change_reset_covariance: [100.0, 10.0, 10.0, 10.0]
