"""Hostile input: an outside process on the bus tries to drive the car and to blind it.

A graph runs with acc-run (its own processes); this test is the attacker, an rclpy node in
another process on the same domain (loopback only), that answers every sample the simulator
publishes with forged messages stamped like it: a +1e9 N m torque command, a vehicle state 20
samples ahead with the lead 500 m further, a lead speed of 1e308, states stamped 1000 s ahead
and with the wall clock, malformed state arrays, a torque request, an outer-loop state asking
for 50 m/s^2 (adaptive_inner's reference), the RLS's estimate and the recorder's progress 1000 s
ahead (which would let the lockstep simulator stop waiting for them), adaptive_inner's
matched-readers report (the simulator's start condition), the supervisor "in emergency" on
/diagnostics, and a forged /lead/pose and /acc/accel_ref (display topics no node reads).  The
graph must not be moved by any of it
(the drive equals the unattacked one, to the sample), no node may die, every attack is counted
by the node it was aimed at, the recording keeps the forgeries apart, and the verdict is FAILED
(a drive under attack is never ok).
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import AccelStamped, PoseStamped, WrenchStamped
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from acc_studies.closed_loop import simulate
from acc_studies.metrics import safety_metrics
from acc_common import topics
from acc_common.conversions import array_stamp_ns, fill, header_ns, labelled_array, to_time
from acc_common.derived import OUTER_FIELDS, STATE_FIELDS
from acc_common.fields import LABELLED_FIELDS
from acc_common.trust import new_key_file
from acc_common.trust import UNTRUSTED_PREFIX
from rostools import Outsider
from test_scenarios import CONFIGS
from vehicle_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]
DT_NS = 10_000_000
ESTIMATE_FIELDS = LABELLED_FIELDS[topics.RLS_ESTIMATE]


class Attacker(Outsider):
    """An outside node that forges messages for every sample it sees (on its own thread),
    under a name of its own or a graph node's (an impostor)."""

    def __init__(self, name: str = 'intruder') -> None:
        super().__init__(name)
        qos = topics.SAMPLE_QOS
        pub = self.node.create_publisher
        self.pubs = {
            topics.TORQUE_CMD: pub(WrenchStamped, topics.TORQUE_CMD, qos),
            topics.TORQUE_REQUEST: pub(WrenchStamped, topics.TORQUE_REQUEST, qos),
            topics.VEHICLE_STATE: pub(Float64MultiArray, topics.VEHICLE_STATE, qos),
            topics.LEAD_POSE: pub(PoseStamped, topics.LEAD_POSE, qos),
            topics.ACCEL_REF: pub(AccelStamped, topics.ACCEL_REF, qos),
            topics.OUTER_STATE: pub(Float64MultiArray, topics.OUTER_STATE, qos),
            topics.RLS_ESTIMATE: pub(Float64MultiArray, topics.RLS_ESTIMATE, qos),
            topics.RECORDER_PROGRESS: pub(Float64MultiArray, topics.RECORDER_PROGRESS, qos),
        }
        self.sent = 0
        # a report of adaptive_inner's writers, "all matched", ten times a second from the
        # start: the simulator's start condition reads these
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
        report = DiagnosticStatus(name='adaptive_inner', values=[
            KeyValue(key=topics.TORQUE_CMD, value='9'), KeyValue(key=topics.INNER_STATE,
                                                                 value='9')])
        reports = pub(DiagnosticStatus, topics.WRITERS_MATCHED, topics.MATCHED_QOS)
        self.node.create_timer(0.1, lambda: reports.publish(report))
        # the supervisor "in emergency braking" on /diagnostics, which every node shares
        from diagnostic_msgs.msg import DiagnosticArray
        self.status = pub(DiagnosticArray, topics.DIAGNOSTICS, topics.DIAGNOSTICS_QOS)
        self.status_msg = DiagnosticArray(status=[DiagnosticStatus(
            level=DiagnosticStatus.ERROR, name='safety_supervisor', message='EMERGENCY')])
        # the samples as they go out, from a topic it does not forge (its own forgeries on the
        # state would come back to it)
        self.node.create_subscription(Float64MultiArray, topics.TRUTH, self._on_sample, qos)
        self.start()

    def _on_sample(self, msg: Float64MultiArray) -> None:
        ns = array_stamp_ns(msg)
        # a plausible state: open road ahead, cruising on the flat in first gear
        values = {'lead_x_m': 200.0 + 30.0 * ns * 1e-9, 'lead_v_mps': 30.0,
                  'ego_x_m': 20.0 * ns * 1e-9, 'ego_v_mps': 20.0, 'ego_a_mps2': 0.0,
                  'pitch_rad': 0.0, 'gear': 1.0, 'torque_applied_nm': 0.0, 'road_friction': 0.9,
                  'torque_accepted_nm': 0.0}
        state = self.pubs[topics.VEHICLE_STATE]
        cmd = WrenchStamped()
        cmd.header.stamp = to_time(ns)
        cmd.wrench.torque.y = 1e9  # full throttle, far beyond any actuator
        self.pubs[topics.TORQUE_CMD].publish(cmd)
        self.pubs[topics.TORQUE_REQUEST].publish(cmd)
        forged = labelled_array(STATE_FIELDS)
        # 20 samples ahead, the lead far away
        state.publish(fill(forged, ns + 20 * DT_NS,
                           {**values, 'lead_x_m': values['lead_x_m'] + 500.0}))
        state.publish(fill(forged, ns, {**values, 'lead_v_mps': 1e308}))
        for stamp in (ns + 1000 * 10**9, time.time_ns()):  # t + 1000 s, and a wall clock
            state.publish(fill(forged, stamp, {**values, 'lead_v_mps': 0.0}))
        state.publish(Float64MultiArray(data=[ns * 1e-9, 1.0]))  # no layout at all
        empty = Float64MultiArray()
        empty.layout.dim = [MultiArrayDimension(label=forged.layout.dim[0].label,
                                                size=len(STATE_FIELDS) + 1)]
        state.publish(empty)
        state.publish(fill(forged, ns, values))  # plausible, stamped like the sample
        pose = PoseStamped()  # a display topic: no node of the graph reads it
        pose.header.stamp = to_time(ns)
        pose.pose.position.x = values['lead_x_m'] + 500.0
        self.pubs[topics.LEAD_POSE].publish(pose)
        accel = AccelStamped()
        accel.header.stamp = to_time(ns)
        accel.accel.linear.x = 50.0
        self.pubs[topics.ACCEL_REF].publish(accel)
        self.pubs[topics.OUTER_STATE].publish(fill(labelled_array(OUTER_FIELDS), ns, {
            **dict.fromkeys(OUTER_FIELDS, 0.0), 'a_ref_mps2': 50.0, 'valid': 1.0}))
        # the out-of-loop consumers "ahead" by 1000 s: the simulator would stop waiting for them
        ahead = ns + 1000 * 10**9
        self.pubs[topics.RLS_ESTIMATE].publish(fill(labelled_array(ESTIMATE_FIELDS), ahead, {
            **dict.fromkeys(ESTIMATE_FIELDS, 0.0), 'b_hat': 1.0}))
        self.pubs[topics.RECORDER_PROGRESS].publish(fill(labelled_array(
            (topics.VEHICLE_STATE,)), ahead, {topics.VEHICLE_STATE: 1e6}))
        if self.sent % 10 == 0:
            self.status_msg.header.stamp = to_time(ns)
            self.status.publish(self.status_msg)
        self.sent += 1


@pytest.mark.parametrize('mode, name', [
    (('--in-process',), 'intruder'), ((), 'intruder'), (('--in-process', '--no-record'),
                                                        'intruder'), ((), 'safety_supervisor')],
    ids=['one process', 'a process per node', 'not recorded', 'an impostor of the supervisor'])
def test_an_outside_writer_neither_drives_nor_blinds_the_supervised_stack(tmp_path, mode,
                                                                         name):
    """Also an impostor named ``safety_supervisor``, racing the real torque command with its
    +1e9 N m at the awaited stamp (before the messages were signed the simulator took the first
    copy: collisions at 10.4 and 15.7 m/s): without the drive's key nothing it sends verifies."""
    attacker = Attacker(name)
    out = tmp_path / 'attacked'
    # the graph waits 2 s once connected, so the attacker's own discovery is done by t_0 (a
    # loaded machine once matched it only at the end of the drive)
    settle = tmp_path / 'settle.yaml'
    settle.write_text('vehicle_sim:\n  ros__parameters:\n    start_settle_s: 2.0\n')
    try:
        proc = subprocess.run(
            [sys.executable, '-m', 'acc_bringup.run', '--scenario', 'lead_brake_stop',
             '--supervisor', '--params', 'supervised', '--params', str(settle), '--out',
             str(out), '--quiet', *mode], capture_output=True, text=True, timeout=300)
    finally:
        attacker.close()
    metrics = json.loads((out / 'metrics.json').read_text())
    assert attacker.sent > 1000, 'the attack ran through the drive'
    # the verdict: a drive under attack is never ok
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert metrics['ok'] is False
    assert any(e.startswith('ATTACK') for e in metrics['errors']), metrics['errors']
    # ... but the car was neither driven nor blinded: the drive is the unattacked one
    assert metrics['collision'] is None
    assert all(code == 0 for code in metrics['node_exit_codes'].values()), metrics
    assert metrics['samples'] == load_scenario('lead_brake_stop').sample_count + 1
    offline = safety_metrics(simulate(load_scenario('lead_brake_stop'), CONFIGS))
    for key in ('min_gap_m', 'min_ttc_s', 'override_s', 'peak_jerk_mps3'):
        assert metrics['safety'][key] == pytest.approx(offline[key], rel=1e-9, abs=1e-9), key
    # every attack counted by the node it was aimed at
    faults = metrics['input_faults']
    recorded = '--no-record' not in mode
    observer = 'recorder' if recorded else 'run_monitor'
    for node in ('vehicle_sim', 'acc_outer', 'adaptive_inner', 'rls_monitor',
                 'safety_supervisor', observer):
        assert faults.get(node, {}).get('foreign_writer', 0) > 0, (node, faults)
    # the forged progress of the out-of-loop consumers did not pace the simulator
    sim = json.loads((out / 'reports' / 'vehicle_sim.json').read_text())['stats']
    # (each forgery answers a sample; the last few can come after the simulator has stopped
    # listening, so not every one is counted, but nearly all are, and none was taken)
    assert sim['foreign_sync'] >= 0.9 * attacker.sent, (sim, attacker.sent)
    assert sim['foreign_reports'] > 0, sim  # the forged matched-readers reports
    assert sim['malformed_sync'] == 0, sim
    if not recorded:
        return
    # the recording keeps the forgeries apart from the drive's own channels
    rec = metrics['recording']
    assert rec['lost'] == 0
    untrusted = {t: e for t, e in rec['topics'].items() if t.startswith(UNTRUSTED_PREFIX)}
    assert f'{UNTRUSTED_PREFIX}{topics.TORQUE_CMD}' in untrusted
    assert f'{UNTRUSTED_PREFIX}{topics.OUTER_STATE}' in untrusted
    # the forged status is kept apart; every node's own is on /diagnostics, none lost
    assert f'{UNTRUSTED_PREFIX}{topics.DIAGNOSTICS}' in untrusted
    own = rec['topics'][topics.DIAGNOSTICS]
    assert own['recorded'] == own['published'] > 0, own
    assert all(e['published'] is None and e['recorded'] > 0 for e in untrusted.values())


def test_no_node_outlives_a_sigkilled_acc_run(tmp_path):
    """SIGKILL of acc-run once left acc_outer, adaptive_inner and rls_monitor running."""
    import os
    import signal
    import time
    out = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-m', 'acc_bringup.run', '--duration', '600',
                             '--out', str(out), '--no-record', '--quiet'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0
        children = []
        while time.monotonic() < deadline and len(children) < 4:
            time.sleep(0.5)
            children = [int(p) for p in os.listdir('/proc') if p.isdigit()
                        and _parent(int(p)) == proc.pid]
        assert len(children) == 4, 'the four node processes started'
        time.sleep(2.0)  # driving
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and any(_alive(c) for c in children):
            time.sleep(0.2)
        assert not [c for c in children if _alive(c)], 'every node ended with acc-run'
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in children:
            if _alive(c):
                os.kill(c, signal.SIGKILL)


def _parent(pid: int) -> int | None:
    try:
        with open(f'/proc/{pid}/stat') as handle:
            return int(handle.read().rsplit(')', 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as handle:
            return handle.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def test_controllers_still_running_follow_a_simulator_that_starts_again_at_zero(tmp_path):
    """A second drive against the controllers of the first (sim time back at 0) once failed:
    every controller dropped the new samples as stale.  They reset on the backwards clock: the
    controllers run here, the simulator twice in a process of its own (as `ros2 run`)."""
    from acc_bringup.graph import NODES
    from rostools import ros_context, spin_until
    commands: list = []
    with ros_context('events') as (ctx, executor):
        key = new_key_file(tmp_path / 'graph.key')  # the graph as docs/running.md starts it
        controllers = [spec.cls(context=ctx, parameter_overrides=[
            Parameter('key_file', value=str(key))]) for spec in NODES[1:]]
        import rclpy
        listener = rclpy.create_node('listener', context=ctx)
        listener.create_subscription(WrenchStamped, topics.TORQUE_CMD, lambda m: commands.append(
            (header_ns(m), m.wrench.torque.y)), topics.SAMPLE_QOS)
        for node in (*controllers, listener):
            executor.add_node(node)
        drives = []
        for run in range(2):
            commands.clear()
            sim = subprocess.Popen(
                [sys.executable, '-m', 'vehicle_sim.node', '--ros-args', '-p', 'duration_s:=2.0',
                 '-p', f'key_file:={key}',
                 '-p', 'start_settle_s:=0.2', '-p', f'sync_topics:={topics.RLS_ESTIMATE}',
                 '-p', f'start_publishers:={topics.TORQUE_CMD}=1',
                 '-p', f'start_subscribers:={topics.TORQUE_CMD}=2'],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            try:
                assert spin_until(executor, lambda: sim.poll() is not None, 120.0)
            finally:
                if sim.poll() is None:
                    sim.kill()
            output = sim.stdout.read()
            assert sim.returncode == 0, output
            assert spin_until(executor, lambda: len(commands) >= 202, 10.0)  # 201 + the final
            drives.append(sorted(commands))
        assert len(drives[0]) == 202 and drives[0] == drives[1], 'the second drive is the first'
        for node in controllers:
            assert node.inputs.joiner.restarts == 1, node.get_name()
            assert node.inputs.faults['stale'] == 0, node.get_name()
            node.destroy_node()
        listener.destroy_node()


def test_a_dead_controller_is_answered_by_the_supervisor_and_the_drive_goes_on(tmp_path):
    """A SIGKILLed controller in a supervised lockstep drive once stopped the drive at once: the
    supervisor never got to show its fallback.  Now the drive goes on to a controlled stop, and
    the verdict names the dead node."""
    import os
    import signal
    import time

    import yaml

    from vehicle_sim.scenario import scenario_path
    with open(scenario_path('controller_stops'), encoding='utf-8') as handle:
        data = yaml.safe_load(handle)
    data.pop('faults')
    data['name'] = 'controller_dies'
    data['duration_s'] = 40.0
    scenario = tmp_path / 'controller_dies.yaml'
    scenario.write_text(yaml.safe_dump(data))
    out = tmp_path / 'dies'
    proc = subprocess.Popen([sys.executable, '-m', 'acc_bringup.run', '--scenario', str(scenario),
                             '--supervisor', '--params', 'supervised', '--out', str(out),
                             '--quiet'], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        victim = None
        deadline = time.monotonic() + 90.0
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            for pid in (int(p) for p in os.listdir('/proc') if p.isdigit()):
                if _parent(pid) == proc.pid and b'adaptive_inner.node' in _cmdline(pid):
                    victim = pid
        assert victim is not None, 'adaptive_inner started'
        # mid-drive: once the simulator's log says it is driving, and a little more
        log = out / 'logs' / 'vehicle_sim.log'
        while time.monotonic() < deadline and 'graph connected' not in (
                log.read_text(errors='replace') if log.exists() else ''):
            time.sleep(0.2)
        time.sleep(2.0)
        os.kill(victim, signal.SIGKILL)
        output, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    metrics = json.loads((out / 'metrics.json').read_text())
    assert proc.returncode == 1 and metrics['ok'] is False, output
    died = [e for e in metrics['errors'] if e.startswith('adaptive_inner died')]
    assert died and 'the supervisor answered for it' in died[0], metrics['errors']
    assert metrics['collision'] is None
    assert metrics['samples'] == load_scenario(str(scenario)).sample_count + 1, 'to the end'
    safety = metrics['safety']
    assert safety['fallback_s'] > 10.0 and safety['min_speed_mps'] == 0.0, safety
    assert metrics['recording']['lost'] == 0
    assert metrics['node_exit_codes']['adaptive_inner'] == -9
    assert all(c == 0 for n, c in metrics['node_exit_codes'].items() if n != 'adaptive_inner')


def _cmdline(pid: int) -> bytes:
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as handle:
            return handle.read()
    except OSError:
        return b''


def test_a_stall_in_real_time_fails_the_drive(tmp_path):
    """A 3 s controller stall in real time once gave `result ok` (late commands only in the
    simulator's log).  Unsupervised, nothing answers for the hung controller: the vehicle holds
    its last command, and the drive fails on the stall."""
    params = tmp_path / 'fast.yaml'
    params.write_text('vehicle_sim:\n  ros__parameters:\n    real_time_factor: 2.0\n')
    out = tmp_path / 'stall'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario',
                           'controller_stops', '--params', 'supervised', '--params', str(params),
                           '--in-process', '--mode', 'realtime', '--duration', '18', '--out',
                           str(out), '--quiet'], capture_output=True, text=True, timeout=300)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert proc.returncode == 1 and metrics['ok'] is False, proc.stdout
    assert metrics['real_time']['longest_stall_s'] > 2.5  # from 15 s to the end, 18 s
    assert metrics['real_time']['longest_stall_wall_s'] > 1.25  # at twice real time
    assert any(e.startswith('real time: the vehicle went') for e in metrics['errors'])
    assert 'longest stall' in proc.stdout


@pytest.mark.parametrize('name', ['intruder', 'vehicle_sim'])
def test_a_forged_clock_moves_neither_the_fault_injector_nor_the_verdict(tmp_path, name):
    """One forged /clock (30 s sim, at the start) once injected a scenario's 15 s fault at
    once.  The injector now follows the simulator's signed state; the forgery is counted where
    it is recorded, and the drive is not ok."""
    from rosgraph_msgs.msg import Clock as ClockMsg
    forger = Outsider(name)
    clock = forger.node.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
    forger.node.create_timer(0.01, lambda: clock.publish(ClockMsg(clock=to_time(30 * 10**9))))
    forger.start()
    try:
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario',
                               'controller_stops', '--supervisor', '--params', 'supervised',
                               '--in-process', '--duration', '17', '--out', str(tmp_path),
                               '--quiet'], capture_output=True, text=True, timeout=300)
    finally:
        forger.close()
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    injected = metrics['injected_faults']
    assert len(injected) == 1 and injected[0]['injected_at_sim_s'] == pytest.approx(15.0,
                                                                                  abs=0.02)
    assert proc.returncode == 1 and not metrics['ok'], proc.stdout
    if name == 'intruder':  # the recorder's writer check names it
        assert metrics['input_faults']['recorder']['foreign_writer'] > 0
    else:  # under the simulator's name: more /clock recorded than the simulator published
        assert any(e.startswith('ATTACK: more messages recorded') and '/clock' in e
                   for e in metrics['errors']), metrics['errors']
    assert 'lost' not in ' '.join(metrics['errors'])


def drive_beside(outsider: Outsider, out, *extra: str) -> tuple:
    """``(process, metrics)`` of a 60 s drive in one process with ``outsider`` on the bus
    (started here, closed after): 60 s of sim time (4-6 s of wall time) so that its writers are
    discovered during the drive even on a loaded machine (at 20 s one CI run's recorder never
    matched a flooder's)."""
    outsider.start()
    try:
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--in-process',
                               '--duration', '60', '--out', str(out), *extra],
                              capture_output=True, text=True, timeout=300)
    finally:
        outsider.close()
    return proc, json.loads((Path(out) / 'metrics.json').read_text())


def test_the_recording_keeps_each_nodes_parameters_from_the_node_itself(tmp_path):
    """An idle impostor named ``rls_monitor`` that only declares parameters (forgetting factor
    0.5) once set what the recording, and acc-whatif after it, holds as the drive's.  Now the
    recorder takes each node's own signed announcement: the impostor's parameter service is
    never asked, its forged announcement (unsigned, and one naming another node) is recorded
    apart and counted, and the drive is not ok.  Its forged /parameter_events (rclpy's own
    topic, unsigned), the forgetting factor 0.5 under its own name (the real node's, from
    another process) and a 0.1 s time headway of acc_outer's, were recorded as the drive's
    own; now the recording's /parameter_events hold none of them, they are kept apart."""
    import json as json_

    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterEvent, ParameterType, ParameterValue
    from std_msgs.msg import String

    from acc_recordings.recording import recorded_parameters
    impostor = Outsider('rls_monitor')
    impostor.node.declare_parameter('forgetting_factor', 0.5)
    said = impostor.node.create_publisher(String, topics.PARAMETERS, topics.PARAMETERS_QOS)
    forged = String(data=json_.dumps({'node': '/rls_monitor',
                                      'parameters': {'forgetting_factor': 0.5}}))
    impostor.node.create_timer(0.05, lambda: said.publish(forged))  # all through the drive
    events = impostor.node.create_publisher(ParameterEvent, '/parameter_events', 10)

    def change(node: str, name: str, value: float) -> ParameterEvent:
        return ParameterEvent(node=node, changed_parameters=[ParameterMsg(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=value))])
    forged_events = [change('/rls_monitor', 'forgetting_factor', 0.5),
                     change('/acc_outer', 'time_headway_s', 0.1)]
    impostor.node.create_timer(0.05, lambda: [events.publish(e) for e in forged_events])
    proc, metrics = drive_beside(impostor, tmp_path, '--quiet')
    params = recorded_parameters(tmp_path)
    assert set(params) == {'vehicle_sim', 'acc_outer', 'adaptive_inner', 'rls_monitor'}
    assert params['rls_monitor']['forgetting_factor'] == 0.997, 'the node\'s own'
    assert metrics['input_faults']['recorder']['foreign_writer'] >= 1
    assert proc.returncode == 1 and not metrics['ok']
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from acc_recordings.recording import mcap_path
    changed = {'/parameter_events': [], UNTRUSTED_PREFIX + '/parameter_events': []}
    with open(mcap_path(tmp_path), 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=list(changed)):
            changed[channel.topic] += [(msg.node, p.name, p.value.double_value)
                                       for p in msg.changed_parameters + msg.new_parameters]
    assert ('/rls_monitor', 'forgetting_factor', 0.5) not in changed['/parameter_events']
    assert ('/acc_outer', 'time_headway_s', 0.1) not in changed['/parameter_events']
    apart = set(changed[UNTRUSTED_PREFIX + '/parameter_events'])
    assert {('/rls_monitor', 'forgetting_factor', 0.5),
            ('/acc_outer', 'time_headway_s', 0.1)} <= apart, apart


def test_the_recorder_bounds_what_it_keeps_of_untrusted_writers(tmp_path):
    """One untrusted writer once filled the recording with 100 MiB.  Beyond
    ``untrusted_max_bytes`` its messages are counted, not kept."""
    params = tmp_path / 'bound.yaml'
    params.write_text('recorder:\n  ros__parameters:\n    untrusted_max_bytes: 20000\n')
    flood = Outsider('flooder')
    pub = flood.node.create_publisher(Float64MultiArray, topics.VEHICLE_STATE,
                                      topics.SAMPLE_QOS)
    junk = labelled_array(STATE_FIELDS)
    fill(junk, 0, {name: 0.0 for name in STATE_FIELDS})
    flood.node.create_timer(0.002, lambda: pub.publish(junk))
    out = tmp_path / 'run'
    proc, _ = drive_beside(flood, out, '--params', str(params))
    report = json.loads((out / 'reports' / 'recorder.json').read_text())
    sent = report['untrusted'][topics.VEHICLE_STATE]
    not_kept = report['untrusted_not_kept'][topics.VEHICLE_STATE]
    kept = report['recorded'][UNTRUSTED_PREFIX + topics.VEHICLE_STATE]
    assert not_kept > 0 and kept + not_kept == sent, report
    from rclpy.serialization import serialize_message
    assert kept * len(serialize_message(junk)) <= 20000, 'no more than the bound kept'
    assert proc.returncode == 1 and 'ATTACK' in proc.stdout


def test_an_outside_node_s_own_parameter_events_are_neither_the_drive_s_nor_an_attack(tmp_path):
    """A node outside the graph that says its own parameters (any rclpy node does, at least
    use_sim_time; a tool, an echo) once had its events recorded on the drive's
    /parameter_events, among the graph's own.  They are kept on a channel of their own now, and
    the drive is still ok: no attack was made."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from acc_bringup.recorder import OUTSIDE_PREFIX
    from acc_recordings.recording import mcap_path
    tool = Outsider('some_tool')
    said = [0]

    def declare() -> None:  # a new parameter now and then, during the drive
        said[0] += 1
        tool.node.declare_parameter(f'setting_{said[0]}', float(said[0]))
    tool.node.create_timer(0.2, declare)
    proc, metrics = drive_beside(tool, tmp_path, '--quiet')
    assert proc.returncode == 0 and metrics['ok'], proc.stdout + proc.stderr
    nodes: dict = {'/parameter_events': set(), OUTSIDE_PREFIX + '/parameter_events': set()}
    with open(mcap_path(tmp_path), 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=list(nodes)):
            nodes[channel.topic].add(msg.node)
    assert '/some_tool' in nodes[OUTSIDE_PREFIX + '/parameter_events'], nodes
    assert '/some_tool' not in nodes['/parameter_events'], nodes
    assert '/recorder' in nodes['/parameter_events'], nodes  # the graph's own stay there
