"""Replay and what-if: recordings drive nodes again, with the recorded or other parameters."""

import subprocess
import sys

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from acc_recordings.analyze import load_series, validation_metrics
from acc_recordings.recording import read_recording, recorded_parameters
from acc_recordings.replay import replay
from acc_common import topics
from rostools import ros_context, spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

WHATIF = [sys.executable, '-m', 'acc_bringup.whatif']
ESTIMATES = ('b_hat', 'a0_hat_mps2', 'a1_hat_per_s', 'a2_hat_per_m', 'residual_mps2',
             'covariance_condition')


def whatif(source, out, *params):
    args = [str(source), '--node', 'rls_monitor', '--out', str(out)]
    for p in params:
        args += ['-p', p]
    proc = subprocess.run(WHATIF + args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return read_recording(out, topics={topics.RLS_ESTIMATE})[topics.RLS_ESTIMATE]


def test_the_recording_knows_the_parameters_of_the_drive(reference_run):
    params = recorded_parameters(reference_run[0])
    assert set(params) == {'vehicle_sim', 'acc_outer', 'adaptive_inner', 'rls_monitor'}
    assert params['rls_monitor']['forgetting_factor'] == 0.997
    assert params['adaptive_inner']['gamma'] == [50.0, 5.0, 0.2, 0.002, 50.0]


def test_fresh_rls_with_the_recorded_parameters_reproduces_the_recorded_estimates(
        reference_run, tmp_path):
    out, _ = reference_run
    recorded = read_recording(out, topics={topics.RLS_ESTIMATE})[topics.RLS_ESTIMATE]
    again = whatif(out, tmp_path / 'same')
    assert np.array_equal(again.publish_ns, recorded.publish_ns)
    for name in ESTIMATES:  # decoded values (CDR padding bytes are not deterministic)
        assert np.array_equal(again.columns[name], recorded.columns[name], equal_nan=True), name


def test_a_shorter_forgetting_memory_tracks_the_gain_step_faster(reference_run, tmp_path):
    out, _ = reference_run
    base = validation_metrics(load_series(out))
    whatif(out, tmp_path / 'fast', 'forgetting_factor:=0.99')
    fast = validation_metrics(load_series(tmp_path / 'fast'))
    assert fast['final_b_hat'] != base['final_b_hat']
    assert fast['b_settling_time_s'] < base['b_settling_time_s']
    # Everything the RLS does not drive is the recorded drive, unchanged.
    assert fast['min_gap_m'] == base['min_gap_m']


def test_replay_republishes_with_timing_offset_and_remapping(reference_run):
    out, _ = reference_run
    with ros_context() as (ctx, executor):
        import rclpy
        node = rclpy.create_node('replay_probe', context=ctx)
        got = []
        node.create_subscription(Float64MultiArray, '/replayed/rls', got.append,
                                 topics.SAMPLE_QOS)
        executor.add_node(node)
        import threading
        result = {}
        worker = threading.Thread(target=lambda: result.update(counts=replay(
            out, rate=20.0, start_s=70.0, topics=[topics.RLS_ESTIMATE],
            remap={topics.RLS_ESTIMATE: '/replayed/rls'}, context=ctx)))
        spin_until(executor, lambda: False, 0.5)
        worker.start()
        assert spin_until(executor, lambda: not worker.is_alive() and len(got) >= result.get(
            'counts', {}).get('/replayed/rls', 10**9), 60.0)
        node.destroy_node()
    sent = result['counts']['/replayed/rls']
    assert 900 < sent < 1100  # about the last 10 s of 80 at 100 Hz
    stamps = [round(m.data[0] * 1e9) for m in got]
    assert stamps == sorted(stamps) and stamps[-1] == 8001 * 10_000_000


def test_closed_loop_whatif_replays_lead_and_road_with_new_ego_parameters(reference_run,
                                                                         tmp_path):
    out, metrics = reference_run
    same = subprocess.run(WHATIF + [str(out), '--closed-loop', '--node', 'adaptive_inner',
                                    '--out', str(tmp_path / 'same')],
                          capture_output=True, text=True, timeout=300)
    assert same.returncode == 0, same.stdout + same.stderr
    again = validation_metrics(load_series(tmp_path / 'same'))
    for key in ('min_gap_m', 'max_tracking_error_mps', 'final_b_hat'):
        assert again[key] == metrics[key], key  # recorded parameters: the same drive
    stiffer = subprocess.run(WHATIF + [str(out), '--closed-loop', '--node', 'adaptive_inner',
                                       '-p', 'kv_inner:=3.0', '--out', str(tmp_path / 'k3')],
                             capture_output=True, text=True, timeout=300)
    assert stiffer.returncode == 0, stiffer.stdout + stiffer.stderr
    k3 = validation_metrics(load_series(tmp_path / 'k3'))
    assert k3['max_tracking_error_mps'] < 0.9 * metrics['max_tracking_error_mps']
    assert recorded_parameters(tmp_path / 'k3')['adaptive_inner']['kv_inner'] == 3.0
    lead = read_recording(tmp_path / 'k3', topics={topics.LEAD_POSE})[topics.LEAD_POSE]
    lead0 = read_recording(out, topics={topics.LEAD_POSE})[topics.LEAD_POSE]
    assert np.array_equal(lead.columns['x'], lead0.columns['x'])  # the same lead vehicle


def test_whatif_drives_the_nodes_of_a_supervised_recording(tmp_path):
    """A supervised drive's nodes have other topics (the inner loop requests, the banked RLS
    joins the powertrain status): acc-whatif takes them from the recorded parameters, so each
    controller answers every sample, the RLS with the recorded estimates again."""
    run = tmp_path / 'supervised'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--in-process',
                           '--supervisor', '--params', 'supervised', '--scenario',
                           'truck_brake_laden_flat', '--duration', '12', '--out', str(run)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert recorded_parameters(run)['rls_monitor']['gear_mode'] == 'banks'
    recorded = read_recording(run, topics={topics.RLS_ESTIMATE})[topics.RLS_ESTIMATE]
    again = whatif(run, tmp_path / 'rls')
    assert np.array_equal(again.publish_ns, recorded.publish_ns)
    for name in ('b_hat', 'a0_hat_mps2', 'gear'):
        assert np.array_equal(again.columns[name], recorded.columns[name], equal_nan=True), name
    inner = subprocess.run(WHATIF + [str(run), '--node', 'adaptive_inner', '--out',
                                     str(tmp_path / 'inner')],
                           capture_output=True, text=True, timeout=300)
    assert inner.returncode == 0, inner.stdout + inner.stderr
    requests = read_recording(tmp_path / 'inner', topics={topics.TORQUE_REQUEST})
    assert len(requests[topics.TORQUE_REQUEST].publish_ns) == len(recorded.publish_ns)
