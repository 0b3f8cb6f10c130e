"""The fields of every labelled array of the graph, by topic: the one declaration.

The nodes publish these (``acc_common.conversions.fill`` by field name, checked), the monitor
and the analyses read them (``acc_recordings.series.SERIES_SPEC`` is checked against this at
import), so a field renamed or dropped here fails loudly everywhere instead of shifting labels.
No ROS import.
"""

from __future__ import annotations

from acc_common import topics

LABELLED_FIELDS: dict[str, tuple[str, ...]] = {
    topics.VEHICLE_STATE: (
        'lead_x_m', 'lead_v_mps', 'ego_x_m', 'ego_v_mps', 'ego_a_mps2', 'pitch_rad', 'gear',
        'torque_applied_nm', 'road_friction', 'torque_accepted_nm'),
    topics.OUTER_STATE: (
        'gap_m', 'desired_gap_m', 'gap_error_m', 'relative_speed_mps', 'a_gap_mps2',
        'a_speed_mps2', 'a_ref_mps2', 'mode', 'saturated', 'valid', 'required_decel_mps2',
        'takeover'),
    topics.INNER_STATE: (
        'v_c_mps', 'a_c_mps2', 'e_mps', 'torque_raw_nm', 'torque_nm', 'theta_0', 'theta_1',
        'theta_2', 'theta_3', 'theta_4', 'saturated', 'projected', 'valid', 'gated',
        'dead_zone', 'overridden', 'rate_limited', 'gear', 'holding'),
    topics.RLS_ESTIMATE: (
        'b_hat', 'a0_hat_mps2', 'a1_hat_per_s', 'a2_hat_per_m', 'mass_hat_kg', 'residual_mps2',
        'covariance_trace', 'covariance_condition', 'updated', 'excitation_rank',
        'excitation_condition', 'frozen', 'gear', 'validating', 'change_statistic',
        'changes'),
    topics.SUPERVISOR_STATE: (
        'mode', 'torque_request_nm', 'torque_nm', 'accel_cmd_mps2', 'gap_m', 'safe_gap_m',
        'ttc_s', 'command_age_s', 'gear', 'transition', 'brake_decel_mps2',
        'loop_correction_mps2', 'accel_meas_mps2', 'grade_rad', 'friction', 'warning',
        'takeover', 'required_decel_mps2', 'lead_speed_track_mps', 'lead_accel_track_mps2',
        'releasing'),
    topics.TRUTH: (
        'gain_true', 'grade_rad', 'lead_accel_mps2', 'a0_mps2', 'a1_per_s', 'a2_per_m',
        'torque_applied_nm', 'mass_kg', 'gear', 'gap_m', 'collision_speed_mps', 'road_friction',
        'friction_used'),
    topics.POWERTRAIN_STATUS: (
        'gear', 'torque_applied_nm', 'torque_accepted_nm'),
}
