"""Recordings open in readers that share no code with the recorder, lose nothing, survive."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from acc_recordings.bag import BagWriter, RecordingError, message_definition
from reference_figures import FINAL_B_HAT, MIN_GAP_M, SAMPLE_COUNT, clock_messages

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ACC_RUN = [sys.executable, '-m', 'acc_bringup.run']
PER_SAMPLE = ('/vehicle_sim/state', '/vehicle_sim/truth', '/acc_outer/state',
              '/powertrain/torque_cmd', '/adaptive_inner/state', '/rls/estimate')
#: The standard topics the recorder rebuilds, from /vehicle_sim/state and /acc_outer/state (no
#: one else subscribed: the simulator and acc_outer published none of them).
REBUILT = {**dict.fromkeys(('/lead/pose', '/lead/twist', '/ego/pose', '/ego/twist', '/ego/accel',
                            '/powertrain/status'), '/vehicle_sim/state'),
           '/acc/accel_ref': '/acc_outer/state'}


def test_nothing_is_lost_on_the_reference_drive(reference_run):
    out, metrics = reference_run
    rec = metrics['recording']
    assert rec['lost'] == 0 and rec['published'] == rec['recorded'] > 0
    for topic in PER_SAMPLE:
        assert rec['topics'][topic] == {'published': SAMPLE_COUNT + 1,
                                        'recorded': SAMPLE_COUNT + 1}, topic
    for topic, source in REBUILT.items():  # one per recorded source, not counted as published
        assert rec['topics'][topic] == {'published': None, 'recorded': SAMPLE_COUNT + 1,
                                        'rebuilt_from': source,
                                        'expected': SAMPLE_COUNT + 1}, topic
    clock = clock_messages(SAMPLE_COUNT + 1)  # /clock every 10th sample, not lost either
    assert rec['topics']['/clock'] == {'published': clock, 'recorded': clock}
    assert rec['topics']['/diagnostics']['published'] > 0


def test_bag_directory_layout_and_metadata(reference_run):
    out, metrics = reference_run
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == [f'{out.name}_0.mcap']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {t: c['recorded'] for t, c in metrics['recording']['topics'].items()}
    assert info['message_count'] == sum(counts.values())
    with open(out / f'{out.name}_0.mcap', 'rb') as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert summary.statistics.message_count == info['message_count']
        assert len(summary.chunk_indexes) > 1
        assert all(ci.compression == 'zstd' and ci.message_index_offsets
                   for ci in summary.chunk_indexes)
        embedded = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert yaml.safe_load(embedded[0].metadata['serialized_metadata'])['message_count'] == \
        info['message_count']
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        channel = channels[meta['name']]
        assert channel.message_encoding == 'cdr'
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == \
            meta['offered_qos_profiles']  # QoS in the channel and the bag metadata agree
        assert channel.metadata['topic_type_hash'] == meta['type_description_hash']
        assert meta['type_description_hash'].startswith('RIHS01_')
        qos = meta['offered_qos_profiles'][0]
        assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile'
        assert summary.schemas[channel.schema_id].name == meta['type']
        assert summary.schemas[channel.schema_id].encoding == 'ros2msg'


def test_schema_text_is_the_msg_file_with_its_dependencies():
    text = message_definition('geometry_msgs/msg/PoseStamped')
    share = Path(sys.prefix) / 'share'
    root = (share / 'geometry_msgs/msg/PoseStamped.msg').read_text()
    assert text.startswith(root)
    sections = text[len(root):].split('\n' + '=' * 80 + '\n')
    names = [s.split('\n', 1)[0] for s in sections[1:]]
    assert names == ['MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point',
                     'MSG: geometry_msgs/Quaternion', 'MSG: std_msgs/Header',
                     'MSG: builtin_interfaces/Time']
    header = (share / 'std_msgs/msg/Header.msg').read_text()
    assert sections[4] == 'MSG: std_msgs/Header\n' + header


def test_every_message_decodes_with_mcap_ros2_from_the_schema_in_the_file(reference_run):
    out, metrics = reference_run
    counts = Counter()
    last = {}
    a_ref: dict[str, dict] = {'/acc/accel_ref': {}, '/acc_outer/state': {}}
    with open(out / f'{out.name}_0.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            last[channel.topic] = (message, decoded)
            if channel.topic == '/acc/accel_ref':
                stamp = decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
                a_ref[channel.topic][stamp] = (decoded.accel.linear.x, message.log_time,
                                               decoded.header.frame_id)
            elif channel.topic == '/acc_outer/state':
                i = decoded.layout.dim[0].label.split(',').index('a_ref_mps2')
                a_ref[channel.topic][round(decoded.data[0] * 1e9)] = (
                    decoded.data[i], message.log_time, 'ego')
    assert dict(counts) == {t: c['recorded'] for t, c in metrics['recording']['topics'].items()}
    # the rebuilt reference is the outer loop's, at its stamp and log time, every sample
    assert len(a_ref['/acc/accel_ref']) == SAMPLE_COUNT + 1
    assert a_ref['/acc/accel_ref'] == a_ref['/acc_outer/state']
    message, estimate = last['/rls/estimate']
    names = estimate.layout.dim[0].label.split(',')
    assert estimate.data[names.index('b_hat')] == pytest.approx(FINAL_B_HAT, rel=1e-3)
    assert message.publish_time == SAMPLE_COUNT * 10_000_000  # the sample's stamp, t_N
    pose = last['/ego/pose'][1]
    assert pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec == SAMPLE_COUNT * 10**7


@pytest.mark.parametrize('as_file', [False, True], ids=['bag-directory', 'single-file'])
def test_every_message_decodes_with_rosbags(reference_run, as_file):
    out, metrics = reference_run
    path = out / f'{out.name}_0.mcap' if as_file else out
    typestore = get_typestore(Stores.EMPTY)
    counts = Counter()
    with RosbagsReader(path) as reader:
        for conn in reader.connections:
            typestore.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        gaps = []
        for conn, _, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.topic == '/acc_outer/state':
                gaps.append(msg.data[msg.layout.dim[0].label.split(',').index('gap_m')])
    assert dict(counts) == {t: c['recorded'] for t, c in metrics['recording']['topics'].items()}
    assert min(gaps[:-1]) == pytest.approx(MIN_GAP_M, abs=5e-4)


def test_unwritable_output_is_refused_before_the_drive(tmp_path):
    target = tmp_path / 'ro'
    target.mkdir()
    target.chmod(0o500)
    try:
        if os.access(target, os.W_OK):  # root ignores permission bits: use a file as parent
            target = tmp_path / 'file'
            target.write_text('x')
            target = target / 'out'
        proc = subprocess.run(ACC_RUN + ['--out', str(target)], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2  # refused up front: a usage error, not a failed drive
        assert str(target) in proc.stderr and 'cannot write the recording' in proc.stderr
        assert 'minimum gap' not in proc.stdout, 'no drive was started'
    finally:
        (tmp_path / 'ro').chmod(0o700)


def test_full_disk_is_reported_with_the_path_when_it_happens(tmp_path):
    # /dev/full accepts the open and fails every write with ENOSPC, like a full disk.
    writer = BagWriter(tmp_path / 'bag', chunk_size=4096, check=False,
                       opener=lambda path: open('/dev/full', 'wb'))
    topic = writer.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
    with pytest.raises(RecordingError, match=rf'{writer.path}.*disk full'):
        for i in range(10_000):
            writer.write(topic, i, i, b'\0' * 64)


def wait_for(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out waiting for {what}')
        time.sleep(0.1)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_mid_drive_leaves_a_finalized_indexed_recording(tmp_path, sig):
    out = tmp_path / 'run'
    proc = subprocess.Popen(ACC_RUN + ['--out', str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    log = out / 'logs' / 'vehicle_sim.log'
    try:  # a start that fails (60 s) is retried once by acc-run in a fresh process
        wait_for(lambda: log.exists() and 'graph connected' in log.read_text(), 150,
                 'the drive')
        time.sleep(2.0)
        proc.send_signal(sig)
        output, _ = proc.communicate(timeout=60)
    finally:  # never leave a drive running into the next test's graph
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 130, output
    with open(out / f'{out.name}_0.mcap', 'rb') as handle:
        summary = make_reader(handle).get_summary()  # footer, summary and indexes are there
    assert summary is not None and summary.chunk_indexes
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == summary.statistics.message_count > 0
    with RosbagsReader(out) as reader:
        assert sum(1 for _ in reader.messages()) == info['message_count']


def test_sigkill_leaves_recoverable_chunks(tmp_path):
    bag = tmp_path / 'killed'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'acc_bringup.recorder', '--ros-args', '-p', f'output:={bag}',
         '-p', 'chunk_size_bytes:=65536', '-p', 'unauthenticated:=true'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    # (the recorder joins before the drive has a key: both run without one, explicitly)
    drive = subprocess.Popen(ACC_RUN + ['--in-process', '--no-record', '--unauthenticated',
                                        '--out', str(tmp_path / 'drive')],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mcap_file = bag / 'killed_0.mcap'
    try:
        wait_for(lambda: mcap_file.exists() and mcap_file.stat().st_size > 400_000, 120,
                 'several chunks on disk')
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        if recorder.poll() is None:  # the wait above failed: no recorder outlives the test
            recorder.kill()
            recorder.wait(timeout=30)
        drive.send_signal(signal.SIGINT)  # only the recorder is killed: leave no other debris
        try:
            drive.wait(timeout=30)
        except subprocess.TimeoutExpired:
            drive.kill()
            drive.wait(timeout=30)
    assert not (bag / 'metadata.yaml').exists()  # it never finalized
    with open(mcap_file, 'rb') as handle:
        with pytest.raises(Exception):
            make_reader(handle).get_summary()
    fixed = tmp_path / 'recovered'
    proc = subprocess.run([sys.executable, '-m', 'acc_recordings.recover', str(mcap_file),
                           str(fixed)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    recovered = int(proc.stdout.split('recovered ')[1].split()[0])
    assert recovered > 1000
    with RosbagsReader(fixed) as reader:
        stamps = Counter()
        last: dict[str, int] = {}
        for conn, log_ns, _ in reader.messages():
            stamps[conn.topic] += 1
            last[conn.topic] = max(last.get(conn.topic, 0), log_ns)
    assert sum(stamps.values()) == recovered
    # Complete chunks only: every per-sample topic goes on up to the last chunk boundary.
    # (Where each starts depends on when this recorder, which the drive does not wait for,
    # matched that topic's writer, so the counts are not compared.)
    ends = [last[t] for t in (*PER_SAMPLE, '/clock') if t in last]
    assert len(ends) == len(PER_SAMPLE) + 1
    assert max(ends) - min(ends) < 200 * 10_000_000  # 200 samples of 0.01 s


ANALYZE = [sys.executable, '-m', 'acc_recordings.analyze']


def test_analysis_of_the_recording_matches_the_run_summary(reference_run, tmp_path):
    out, metrics = reference_run
    proc = subprocess.run(ANALYZE + [str(out), '--out', str(tmp_path / 'a'), '--min-gap', '5'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    analysis = json.loads((tmp_path / 'a' / 'metrics.json').read_text())
    for key in ('min_gap_m', 'max_tracking_error_mps', 'final_b_hat'):
        assert analysis[key] == metrics[key], key
    assert analysis['gain_steps_s'] == [pytest.approx(45.0)]
    assert 0 < analysis['b_settling_time_s'] < 35.0
    assert analysis['rms_residual_after_step_mps2'] > analysis['rms_residual_before_step_mps2']
    assert analysis['min_ttc_s'] > 0 and analysis['peak_jerk_mps3'] > 0
    report = (tmp_path / 'a' / 'report.md').read_text()
    for plot in ('speeds', 'gap', 'torque', 'b_hat', 'theta', 'rls_health'):
        assert (tmp_path / 'a' / f'{plot}.png').stat().st_size > 10_000
        assert f'({plot}.png)' in report


def test_analysis_exits_non_zero_when_a_threshold_is_violated(reference_run, tmp_path):
    out, _ = reference_run
    proc = subprocess.run(ANALYZE + [str(out), '--out', str(tmp_path), '--no-plots',
                                     '--min-gap', '40'], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 3
    assert 'min_gap_m=33.19 violates --min-gap 40' in proc.stdout


def test_analysis_refuses_an_unfinalized_file(tmp_path):
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(b'\x89MCAP0\r\n' + b'\0' * 100)
    proc = subprocess.run(ANALYZE + [str(broken)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'acc-bag-recover' in proc.stderr
