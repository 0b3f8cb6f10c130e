"""Bad input does not crash a node: it is counted, logged (throttled) and answered safely."""

import math
import time

import pytest
from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.conversions import as_dict, fill, labelled_array, stamp_ns, to_time
from acc_common.derived import OUTER_FIELDS, STATE_FIELDS
from acc_outer.node import AccOuterNode
from adaptive_inner.node import AdaptiveInnerNode
from rls_monitor.node import RlsMonitorNode
from rostools import UNAUTHENTICATED, ros_context, spin_until
from vehicle_sim.node import VehicleSimNode

pytestmark = pytest.mark.ros

DT_NS = 10_000_000


#: These nodes are fed by the test's own 'harness' node: it is the writer they trust here
#: (tests/test_hostile.py has the nodes refuse writers they do not expect).
HARNESS_TRUSTED = Parameter('trusted_writers', value='*')


class Harness:
    """A test node that feeds one node under test and records what it answers."""

    def __init__(self, ctx, executor, node, answers):
        self.node = node
        self.io = __import__('rclpy').create_node('harness', context=ctx)
        self.pubs = {}
        self.received = {topic: [] for topic in answers}
        for topic, msg_type in answers.items():
            self.io.create_subscription(msg_type, topic, self.received[topic].append,
                                        topics.SAMPLE_QOS)
        self.executor = executor
        executor.add_node(node)
        executor.add_node(self.io)

    def publisher(self, topic, msg_type):
        if topic not in self.pubs:
            self.pubs[topic] = self.io.create_publisher(msg_type, topic, topics.SAMPLE_QOS)
        return self.pubs[topic]

    def connect(self):
        assert spin_until(self.executor, lambda: all(
            p.get_subscription_count() >= 1 for p in self.pubs.values()) and all(
            self.io.count_publishers(t) >= 1 for t in self.received), 10.0)

    def wait_answers(self, topic, n, timeout=5.0):
        return spin_until(self.executor, lambda: len(self.received[topic]) >= n, timeout)


def state(ns, lead_x=200.0, lead_v=30.0, ego_x=0.0, ego_v=20.0, ego_a=0.0, pitch=0.0,
          gear=1.0, applied=0.0, friction=0.9, accepted=None):
    """The simulator's /vehicle_sim/state of one sample (the accepted command the applied
    torque unless said: an actuator without lag)."""
    return fill(labelled_array(STATE_FIELDS), ns,
                (lead_x, lead_v, ego_x, ego_v, ego_a, pitch, gear, applied, friction,
                 applied if accepted is None else accepted))


def outer_state(ns, a_ref):
    """acc_outer's /acc_outer/state of one sample, asking for ``a_ref``."""
    return fill(labelled_array(OUTER_FIELDS), ns,
                {**dict.fromkeys(OUTER_FIELDS, 0.0), 'a_ref_mps2': a_ref, 'valid': 1.0})


def wrench(ns, torque):
    msg = WrenchStamped()
    msg.header.stamp = to_time(ns)
    msg.wrench.torque.y = torque
    return msg


def feed_inner(h, ns, a_ref, v):
    h.publisher(topics.OUTER_STATE, Float64MultiArray).publish(outer_state(ns, a_ref))
    h.publisher(topics.VEHICLE_STATE, Float64MultiArray).publish(state(ns, ego_v=v))


@pytest.fixture
def inner():
    with ros_context() as (ctx, executor):
        node = AdaptiveInnerNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            Parameter('input_timeout_s', value=0.3), HARNESS_TRUSTED])
        h = Harness(ctx, executor, node, {topics.TORQUE_CMD: WrenchStamped,
                                          topics.INNER_STATE: Float64MultiArray})
        for topic, msg_type in ((topics.OUTER_STATE, Float64MultiArray),
                                (topics.VEHICLE_STATE, Float64MultiArray)):
            h.publisher(topic, msg_type)
        h.connect()
        yield h
        node.destroy_node()
        h.io.destroy_node()


def test_nan_speed_gives_no_propulsion_and_is_counted_and_logged_once(inner, capfd):
    feed_inner(inner, 0, 1.5, 20.0)  # a good sample first: propulsion
    assert inner.wait_answers(topics.TORQUE_CMD, 1)
    assert inner.received[topics.TORQUE_CMD][0].wrench.torque.y > 0
    theta_before = inner.node.loop.theta_hat.copy()
    for k in range(1, 21):
        feed_inner(inner, k * DT_NS, 1.5, math.nan)
    assert inner.wait_answers(topics.TORQUE_CMD, 21)
    answers = inner.received[topics.TORQUE_CMD][1:]
    assert [stamp_ns(m.header.stamp) for m in answers] == [k * DT_NS for k in range(1, 21)]
    assert all(m.wrench.torque.y == 0.0 for m in answers)  # never propel on bad data
    assert (inner.node.loop.theta_hat == theta_before).all()  # adaptation frozen
    assert inner.node.inputs.faults['nonfinite'] == 20
    state = as_dict(inner.received[topics.INNER_STATE][-1])
    assert state['valid'] == 0.0
    logged = capfd.readouterr().err.count('non-finite input')
    assert 1 <= logged <= 2, f'logged {logged} times for 20 bad samples (throttled to 1/s)'


def test_braking_is_held_when_the_input_turns_bad(inner):
    feed_inner(inner, 0, -3.5, 20.0)  # strong braking demand
    assert inner.wait_answers(topics.TORQUE_CMD, 1)
    braking = inner.received[topics.TORQUE_CMD][0].wrench.torque.y
    assert braking < 0
    feed_inner(inner, DT_NS, math.inf, 20.0)
    assert inner.wait_answers(topics.TORQUE_CMD, 2)
    assert inner.received[topics.TORQUE_CMD][1].wrench.torque.y == braking


def test_older_stamp_is_dropped_and_counted(inner):
    feed_inner(inner, 5 * DT_NS, 0.5, 20.0)
    assert inner.wait_answers(topics.TORQUE_CMD, 1)
    feed_inner(inner, 3 * DT_NS, 0.5, 20.0)  # from the past
    feed_inner(inner, 6 * DT_NS, 0.5, 20.0)
    assert inner.wait_answers(topics.TORQUE_CMD, 2)
    stamps = [stamp_ns(m.header.stamp) for m in inner.received[topics.TORQUE_CMD]]
    assert stamps == [5 * DT_NS, 6 * DT_NS]
    assert inner.node.inputs.faults['stale'] == 2  # both inputs of the old sample


def test_missing_input_is_answered_with_the_safe_command_after_the_timeout(inner):
    feed_inner(inner, 0, 1.0, 20.0)
    assert inner.wait_answers(topics.TORQUE_CMD, 1)
    inner.publisher(topics.VEHICLE_STATE, Float64MultiArray).publish(state(DT_NS))  # no a_ref
    assert inner.wait_answers(topics.TORQUE_CMD, 2, timeout=3.0)
    late = inner.received[topics.TORQUE_CMD][1]
    assert stamp_ns(late.header.stamp) == DT_NS and late.wrench.torque.y == 0.0
    assert inner.node.inputs.faults['missing'] == 1


def test_inner_loop_refuses_a_reference_of_another_layout_even_as_its_first(inner):
    """The reference comes in /acc_outer/state, whose labels are known from the start: a
    first message with other labels (or a short one) is malformed, dropped and counted, never
    the layout the node reads later ones by; the sample is answered safely and the next good
    one is driven as usual."""
    other = fill(labelled_array(('a_ref_mps2', 'gap_m')), 0, (2.5, 10.0))
    inner.publisher(topics.OUTER_STATE, Float64MultiArray).publish(other)
    short = fill(labelled_array(OUTER_FIELDS[:-1]), 0, (0.0,) * (len(OUTER_FIELDS) - 1))
    inner.pubs[topics.OUTER_STATE].publish(short)
    inner.publisher(topics.VEHICLE_STATE, Float64MultiArray).publish(state(0))
    assert inner.wait_answers(topics.TORQUE_CMD, 1, timeout=3.0)
    first = inner.received[topics.TORQUE_CMD][0]
    assert stamp_ns(first.header.stamp) == 0 and first.wrench.torque.y == 0.0  # missing: safe
    assert inner.node.inputs.faults['malformed'] == 2
    feed_inner(inner, DT_NS, 1.5, 20.0)
    assert inner.wait_answers(topics.TORQUE_CMD, 2)
    assert inner.received[topics.TORQUE_CMD][1].wrench.torque.y > 0
    feed_inner(inner, 2 * DT_NS, 1e6, 20.0)  # finite, impossible
    assert inner.wait_answers(topics.TORQUE_CMD, 3)
    assert inner.received[topics.TORQUE_CMD][2].wrench.torque.y == 0.0
    assert inner.node.inputs.faults['implausible'] == 1


def test_outer_loop_holds_a_ref_at_or_below_zero_on_nan_gap():
    with ros_context() as (ctx, executor):
        node = AccOuterNode(context=ctx, parameter_overrides=[UNAUTHENTICATED, HARNESS_TRUSTED])
        h = Harness(ctx, executor, node, {topics.ACCEL_REF: AccelStamped})
        h.publisher(topics.VEHICLE_STATE, Float64MultiArray)
        h.connect()

        def feed(ns, x_lead):
            h.pubs[topics.VEHICLE_STATE].publish(state(ns, lead_x=x_lead))
        feed(0, 200.0)          # open road: accelerate
        feed(DT_NS, math.nan)   # radar lost
        assert h.wait_answers(topics.ACCEL_REF, 2)
        a = [m.accel.linear.x for m in h.received[topics.ACCEL_REF]]
        assert a[0] > 0 and a[1] == 0.0
        assert node.inputs.faults['nonfinite'] == 1
        node.destroy_node()


def test_rls_skips_non_finite_samples_and_keeps_its_estimate():
    with ros_context() as (ctx, executor):
        node = RlsMonitorNode(context=ctx, parameter_overrides=[UNAUTHENTICATED, HARNESS_TRUSTED])
        h = Harness(ctx, executor, node, {topics.RLS_ESTIMATE: Float64MultiArray})
        feeds = {topics.VEHICLE_STATE: Float64MultiArray, topics.TORQUE_CMD: WrenchStamped}
        for topic, msg_type in feeds.items():
            h.publisher(topic, msg_type)
        h.connect()

        def feed(ns, a):
            h.pubs[topics.VEHICLE_STATE].publish(state(ns, ego_a=a))
            h.pubs[topics.TORQUE_CMD].publish(wrench(ns, 1000.0))
        for k, a in enumerate((0.0, 0.5, math.nan, 0.4)):
            feed(k * DT_NS, a)
        assert h.wait_answers(topics.RLS_ESTIMATE, 4)
        est = [as_dict(m) for m in h.received[topics.RLS_ESTIMATE]]
        assert [e['updated'] for e in est] == [0.0, 1.0, 0.0, 0.0]
        assert est[2]['b_hat'] == est[1]['b_hat'] and math.isfinite(est[2]['b_hat'])
        assert node.inputs.faults['nonfinite'] == 1
        node.destroy_node()


def test_runtime_parameter_change_is_validated(inner):
    node = inner.node
    result = node.set_parameters([Parameter('theta_lower', value=[3000.0, 0.0, 0.0, 0.0,
                                                                   300.0])])[0]
    assert not result.successful
    assert 'theta_lower[0]=3000.0 is above theta_upper[0]=2500.0' in result.reason
    result = node.set_parameters([Parameter('kv_inner', value=-1.0)])[0]
    assert not result.successful and 'kv_inner' in result.reason
    assert node.params.config.kv_inner == 1.5
    assert node.set_parameters([Parameter('kv_inner', value=2.0)])[0].successful
    assert node.params.config.kv_inner == 2.0
    assert node.get_parameter('kv_inner').value == 2.0


@pytest.fixture
def sim():
    with ros_context() as (ctx, executor):
        node = VehicleSimNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            HARNESS_TRUSTED, Parameter('start_publishers', value=f'{topics.TORQUE_CMD}=1'),
            Parameter('start_settle_s', value=0.1), Parameter('command_timeout_s', value=0.5)])
        h = Harness(ctx, executor, node, {topics.EGO_TWIST: TwistStamped,
                                          topics.TRUTH: Float64MultiArray})
        h.publisher(topics.TORQUE_CMD, WrenchStamped)
        h.connect()
        yield h
        node.destroy_node()
        h.io.destroy_node()


def test_sim_applies_no_propulsion_for_a_nan_command(sim):
    assert sim.wait_answers(topics.EGO_TWIST, 1)
    sim.pubs[topics.TORQUE_CMD].publish(wrench(0, math.nan))
    assert sim.wait_answers(topics.TRUTH, 2)
    assert sim.node.stats['nonfinite_commands'] == 1
    assert as_dict(sim.received[topics.TRUTH][1])['torque_applied_nm'] == 0.0


def test_sim_fails_the_drive_when_no_command_comes(sim):
    assert sim.wait_answers(topics.EGO_TWIST, 1)
    assert spin_until(sim.executor, sim.node.done.done, 5.0)
    assert sim.node.exit_code == 1
    assert sim.node.error.startswith('no torque command for t=0.000 s within 0.5 s')


def test_sim_never_applies_a_command_that_is_not_a_wrench(sim):
    """The command is read from its bytes (acc_common.wire): bytes that are no WrenchStamped
    are counted malformed and never applied; a wrench in another frame is a command as any."""
    assert sim.wait_answers(topics.EGO_TWIST, 1)
    sim.pubs[topics.TORQUE_CMD].publish(b'\x00\x01\x00\x00' + b'\x07' * 9)
    sim.pubs[topics.TORQUE_CMD].publish(b'')
    assert spin_until(sim.executor, lambda: sim.node.stats['malformed_commands'] == 2, 5.0)
    assert len(sim.received[topics.TRUTH]) == 1  # nothing applied: still waiting for t_0's
    other = wrench(0, 250.0)
    other.header.frame_id = 'base_link'
    sim.pubs[topics.TORQUE_CMD].publish(other)
    assert sim.wait_answers(topics.TRUTH, 2)
    assert as_dict(sim.received[topics.TRUTH][1])['torque_applied_nm'] == 250.0
    assert sim.node.report_extra()['faults']['malformed'] == 2


def test_sim_judges_every_copy_of_a_command_never_first_copy_wins(sim):
    """An impostor racing the real command at the awaited stamp once won by being first, and
    the rest counted as merely stale.  Now the same value again is a duplicate, another value
    for a stamp taken a conflict, a stamp not published yet a future command: the last two
    are alarms (the status says ERROR), and none of them moves the car."""
    assert sim.wait_answers(topics.EGO_TWIST, 1)
    cmd = sim.pubs[topics.TORQUE_CMD]
    cmd.publish(wrench(0, 250.0))
    assert sim.wait_answers(topics.TRUTH, 2)
    cmd.publish(wrench(0, 250.0))   # the same again
    cmd.publish(wrench(0, 1e9))     # another value for t_0
    cmd.publish(wrench(5 * DT_NS, 1e9))  # a sample not published yet
    stats = sim.node.stats
    assert spin_until(sim.executor, lambda: stats['duplicate_commands'] == 1
                      and stats['conflicting_commands'] == 1
                      and stats['future_commands'] == 1, 5.0), stats
    assert as_dict(sim.received[topics.TRUTH][1])['torque_applied_nm'] == 250.0
    faults = sim.node.report_extra()['faults']
    assert faults['conflict'] == 1 and faults['future'] == 1
    from acc_common.node_tools import ERROR
    level, message, _ = sim.node._report()
    assert level == ERROR and '1 conflicting and 1 future commands refused' in message
    cmd.publish(wrench(DT_NS, 300.0))  # the real one of the next sample: applied
    assert sim.wait_answers(topics.TRUTH, 3)
    assert as_dict(sim.received[topics.TRUTH][2])['torque_applied_nm'] == 300.0


def test_sim_is_paced_by_its_sync_topics_writers_only():
    """An out-of-loop consumer's stamp keeps the lockstep simulator in step (sync_topics): once,
    any writer could stamp /rls/estimate 1000 s ahead and the simulator stopped waiting for the
    RLS.  Now only the node the graph has write it moves the simulator; the others are counted
    and fail the drive (foreign_writer), and a malformed one from the right writer is counted
    malformed."""
    import rclpy
    from acc_common.fields import LABELLED_FIELDS
    fields = LABELLED_FIELDS[topics.RLS_ESTIMATE]
    with ros_context() as (ctx, executor):
        sim = VehicleSimNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            Parameter('sync_topics', value=topics.RLS_ESTIMATE)])
        writers = {name: rclpy.create_node(name, context=ctx)
                   for name in ('rls_monitor', 'intruder')}
        pubs = {name: node.create_publisher(Float64MultiArray, topics.RLS_ESTIMATE,
                                            topics.SAMPLE_QOS)
                for name, node in writers.items()}
        for node in (sim, *writers.values()):
            executor.add_node(node)
        assert spin_until(executor, lambda: all(p.get_subscription_count() for p in
                                                pubs.values()), 10.0)
        estimate = lambda ns: fill(labelled_array(fields), ns, dict.fromkeys(fields, 0.0))  # noqa
        latest = lambda: sim.gate.sync_latest[sim.resolve_topic_name(topics.RLS_ESTIMATE)]  # noqa
        pubs['intruder'].publish(estimate(1000 * 10**9))  # "the RLS is 1000 s ahead"
        assert spin_until(executor, lambda: sim.stats['foreign_sync'] == 1, 5.0)
        assert latest() == -1, 'a forged stamp paced the simulator'
        pubs['rls_monitor'].publish(estimate(3 * DT_NS))
        assert spin_until(executor, lambda: latest() == 3 * DT_NS, 5.0)
        pubs['rls_monitor'].publish(Float64MultiArray(data=[0.05, 1.0]))  # no layout
        assert spin_until(executor, lambda: sim.stats['malformed_sync'] == 1, 5.0)
        assert latest() == 3 * DT_NS
        faults = sim.report_extra()['faults']
        assert faults == {'foreign_writer': 1, 'conflict': 0, 'future': 0, 'malformed': 1}, faults
        for node in (sim, *writers.values()):
            node.destroy_node()


def test_a_platoon_simulator_trusts_each_cars_sync_topic_to_that_cars_node():
    """In a platoon each car's /rls/estimate is that car's rls_monitor's, the recorder's
    progress the recorder's beside the simulator; a topic the graph does not know is taken from
    any writer, and trusted_writers "*" turns the check off (as on the control path)."""
    sync = f'/car1{topics.RLS_ESTIMATE},/car2{topics.RLS_ESTIMATE},' \
           f'{topics.RECORDER_PROGRESS},/someone/else'
    with ros_context() as (ctx, _):
        sim = VehicleSimNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            Parameter('platoon_vehicles', value=2), Parameter('scenario', value='platoon_dip'),
            Parameter('sync_topics', value=sync)])
        check = sim._sync_check(sync.split(','))
        assert check.allowed == {'/car1/rls/estimate': {'/car1/rls_monitor'},
                                 '/car2/rls/estimate': {'/car2/rls_monitor'},
                                 topics.RECORDER_PROGRESS: {'recorder'}}
        assert check.verdict('/someone/else', b'any') == ('trusted', '')
        sim.destroy_node()
        anyone = VehicleSimNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            Parameter('sync_topics', value=topics.RLS_ESTIMATE),
            Parameter('trusted_writers', value='*')])
        assert anyone._sync_check([topics.RLS_ESTIMATE]).allowed is None
        anyone.destroy_node()


@pytest.mark.parametrize('holds, hold_s, message', [
    ('15,x', 0.5, 'not a comma-separated list'), ('15', 0.5, 'below command_timeout_s')])
def test_sim_refuses_holds_it_cannot_keep(holds, hold_s, message):
    from acc_common.config import ConfigError
    with ros_context() as (ctx, _):
        with pytest.raises(ConfigError, match=message):
            VehicleSimNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
                Parameter('hold_at_s', value=holds), Parameter('hold_s', value=hold_s),
                Parameter('command_timeout_s', value=0.5 if 'below' in message else 5.0)])


class SupervisorHarness:
    """The safety supervisor fed by hand: the state of a sample, and (or not) a request."""

    def __init__(self, ctx, executor):
        from safety_supervisor.node import SafetySupervisorNode
        self.node = SafetySupervisorNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
                                                                           HARNESS_TRUSTED])
        self.h = Harness(ctx, executor, self.node, {
            topics.TORQUE_CMD: WrenchStamped, topics.SUPERVISOR_STATE: Float64MultiArray})
        self.feeds = {topics.VEHICLE_STATE: Float64MultiArray,
                      topics.TORQUE_REQUEST: WrenchStamped}
        for topic, msg_type in self.feeds.items():
            self.h.publisher(topic, msg_type)
        self.h.connect()

    def state(self, ns, gap=100.0, v=20.0, v_lead=20.0, skip=False):
        if not skip:
            self.h.pubs[topics.VEHICLE_STATE].publish(
                state(ns, lead_x=gap + 4.8, lead_v=v_lead, ego_v=v))

    def request(self, ns, torque):
        self.h.pubs[topics.TORQUE_REQUEST].publish(wrench(ns, torque))

    def answers(self, n, timeout=5.0):
        assert self.h.wait_answers(topics.SUPERVISOR_STATE, n, timeout)
        return [as_dict(m) for m in self.h.received[topics.SUPERVISOR_STATE]]


@pytest.fixture
def supervisor():
    with ros_context() as (ctx, executor):
        harness = SupervisorHarness(ctx, executor)
        yield harness
        harness.node.destroy_node()
        harness.h.io.destroy_node()


def test_supervisor_turns_invalid_and_missing_inputs_into_a_fault(supervisor):
    supervisor.state(0)
    supervisor.request(0, 500.0)
    supervisor.state(DT_NS, v=math.nan)  # NaN speed
    supervisor.request(DT_NS, 500.0)
    supervisor.state(2 * DT_NS, v_lead=-5.0)  # out of range (a gap beyond range: no target)
    supervisor.request(2 * DT_NS, 500.0)
    supervisor.state(3 * DT_NS, skip=True)  # the sensors' message never comes
    supervisor.request(3 * DT_NS, 500.0)
    answers = supervisor.answers(4)
    assert [a['mode'] for a in answers] == [0.0, 2.0, 2.0, 2.0]  # NOMINAL, then FAULT
    torques = [m.wrench.torque.y for m in supervisor.h.received[topics.TORQUE_CMD]]
    assert torques[1] < torques[0] and torques[3] < torques[2] < 0.0  # decelerating
    assert supervisor.node.inputs.faults['missing'] == 1
    assert supervisor.node.stats['transitions'] == 1


def test_supervisor_brakes_fully_on_a_negative_gap(supervisor):
    """A negative gap is a collision (or one being measured), not a sensor fault: full
    braking at once, never the fault's gentle deceleration."""
    supervisor.state(0)
    supervisor.request(0, 500.0)
    supervisor.state(DT_NS, gap=-2.0)
    supervisor.request(DT_NS, 500.0)
    answers = supervisor.answers(2)
    assert [a['mode'] for a in answers] == [0.0, 1.0]  # NOMINAL, then OVERRIDE
    torques = [m.wrench.torque.y for m in supervisor.h.received[topics.TORQUE_CMD]]
    assert torques[1] == supervisor.node.core.cfg.torque_min_nm


def test_supervisor_watchdog_answers_a_silent_controller_and_recovers(supervisor):
    for k in range(3):
        supervisor.state(k * DT_NS)
        supervisor.request(k * DT_NS, 500.0)
    supervisor.answers(3)
    start = time.monotonic()
    supervisor.state(3 * DT_NS)  # no request: the watchdog answers after its timeout
    answers = supervisor.answers(4, timeout=3.0)
    waited = time.monotonic() - start
    timeout = supervisor.node.core.cfg.watchdog_timeout_s
    assert answers[3]['mode'] == 3.0 and math.isnan(answers[3]['torque_request_nm'])
    assert waited >= timeout  # it waited its timeout (an upper bound would be the machine's)
    assert supervisor.node._controller_silent  # from now on a sample is answered as it comes
    supervisor.state(4 * DT_NS)  # still silent: answered at once, not after another timeout
    answers = supervisor.answers(5, timeout=3.0)
    assert answers[4]['mode'] == 3.0
    assert supervisor.node.stats['missing_requests'] == 2
    supervisor.request(4 * DT_NS, 500.0)  # the controller again, one sample late
    assert spin_until(supervisor.h.executor, lambda: supervisor.node.stats['late_requests'], 3.0)
    supervisor.state(5 * DT_NS)
    supervisor.request(5 * DT_NS, 500.0)
    answers = supervisor.answers(6, timeout=3.0)
    assert answers[5]['mode'] == 0.0, 'waiting for the controller again, and it answered'


def test_supervisor_judges_every_copy_of_a_request(supervisor):
    """Two requests for one sample with other values: a conflict (an alarm), and the sample
    is answered as if none had come (the last command held), never with either copy; the same
    value again is a duplicate; a second copy after the sample was answered is judged too."""
    for k in range(2):
        supervisor.state(k * DT_NS)
        supervisor.request(k * DT_NS, 500.0)
    supervisor.answers(2)
    faults = supervisor.node.inputs.faults
    supervisor.request(DT_NS, 500.0)  # the answered request again: a duplicate
    supervisor.request(DT_NS, -3.0)   # ... and another value for it: a conflict
    assert spin_until(supervisor.h.executor,
                      lambda: faults['duplicate'] == 1 and faults['conflict'] == 1, 3.0)
    supervisor.request(2 * DT_NS, 800.0)
    supervisor.request(2 * DT_NS, 1e9)  # the impostor's, for the same sample
    assert spin_until(supervisor.h.executor, lambda: faults['conflict'] == 2, 3.0)
    supervisor.state(2 * DT_NS)
    answers = supervisor.answers(3)
    torques = [m.wrench.torque.y for m in supervisor.h.received[topics.TORQUE_CMD]]
    assert math.isnan(answers[2]['torque_request_nm']), 'neither copy taken'
    assert torques[2] == torques[1], 'the last command held'
    assert supervisor.node.stats['late_requests'] == 0


def test_outer_loop_refuses_finite_but_impossible_lead_states():
    """1e308 m/s or a negative lead speed is finite: implausible, answered safely, counted."""
    with ros_context() as (ctx, executor):
        node = AccOuterNode(context=ctx, parameter_overrides=[UNAUTHENTICATED, HARNESS_TRUSTED])
        h = Harness(ctx, executor, node, {topics.ACCEL_REF: AccelStamped})
        h.publisher(topics.VEHICLE_STATE, Float64MultiArray)
        h.connect()
        for k, v_lead in enumerate((30.0, 1e308, -5.0, 30.0)):
            h.pubs[topics.VEHICLE_STATE].publish(state(k * DT_NS, lead_v=v_lead))
        assert h.wait_answers(topics.ACCEL_REF, 4)
        a = [m.accel.linear.x for m in h.received[topics.ACCEL_REF]]
        assert a[0] > 0 and a[1] == 0.0 and a[2] == 0.0 and a[3] > 0
        assert node.inputs.faults['implausible'] == 2


def test_rls_survives_an_impossible_speed_and_malformed_state_arrays():
    """1e308 m/s once killed the RLS (singular covariance); a malformed labelled array on
    /powertrain/status (now on /vehicle_sim/state) crashed the nodes that read it."""
    from std_msgs.msg import MultiArrayDimension
    with ros_context() as (ctx, executor):
        node = RlsMonitorNode(context=ctx, parameter_overrides=[UNAUTHENTICATED,
            HARNESS_TRUSTED, Parameter('gear_mode', value='banks')])
        h = Harness(ctx, executor, node, {topics.RLS_ESTIMATE: Float64MultiArray})
        feeds = {topics.VEHICLE_STATE: Float64MultiArray, topics.TORQUE_CMD: WrenchStamped}
        for topic, msg_type in feeds.items():
            h.publisher(topic, msg_type)
        h.connect()
        for k, v in enumerate((20.0, 20.0, 1e308, 20.0)):
            ns = k * DT_NS
            if k == 1:  # a good first state set the labels; then no layout, too short, a NaN
                # stamp, and other labels than the first
                h.pubs[topics.VEHICLE_STATE].publish(Float64MultiArray(data=[ns * 1e-9]))
                short = labelled_array(STATE_FIELDS)
                short.data = [ns * 1e-9]
                h.pubs[topics.VEHICLE_STATE].publish(short)
                nan = state(ns)
                nan.data[0] = math.nan
                h.pubs[topics.VEHICLE_STATE].publish(nan)
                odd = state(ns)
                label = odd.layout.dim[0].label.split(',')
                odd.layout.dim = [MultiArrayDimension(
                    label=','.join([label[0], *reversed(label[1:])]), size=len(label))]
                h.pubs[topics.VEHICLE_STATE].publish(odd)
            h.pubs[topics.VEHICLE_STATE].publish(state(ns, ego_v=v, ego_a=0.3, applied=1000.0))
            h.pubs[topics.TORQUE_CMD].publish(wrench(ns, 1000.0))
        assert h.wait_answers(topics.RLS_ESTIMATE, 4)
        est = [as_dict(m) for m in h.received[topics.RLS_ESTIMATE]]
        assert [e['updated'] for e in est] == [0.0, 1.0, 0.0, 0.0]
        assert all(math.isfinite(e['b_hat']) for e in est)
        assert node.inputs.faults['implausible'] == 1
        assert node.inputs.faults['malformed'] == 4


def test_start_only_parameters_are_read_only_and_a_typo_is_refused_by_name():
    from acc_common.config import ConfigError
    from acc_common.params import refuse_unknown_parameters
    with ros_context() as (ctx, executor):
        node = AdaptiveInnerNode(context=ctx, parameter_overrides=[UNAUTHENTICATED])
        result = node.set_parameters([Parameter('supervised', value=True)])[0]
        assert not result.successful and 'read-only' in result.reason.lower()
        assert node.set_parameters([Parameter('kv_inner', value=2.0)])[0].successful
        node.destroy_node()
        typo = AccOuterNode(context=ctx, parameter_overrides=[
            UNAUTHENTICATED, Parameter('time_headway', value=2.0)])
        with pytest.raises(ConfigError, match="unknown parameter 'time_headway' "
                                              r"\(did you mean 'time_headway_s'\?\)"):
            refuse_unknown_parameters(typo)
        typo.destroy_node()


def test_a_node_ends_with_the_drive_only_on_the_simulator_s_own_signed_word(tmp_path):
    """Nodes started by hand once ran on after the simulator's drive had ended.  With
    exit_with_drive (asked for: -p exit_with_drive:=true) a node ends on the simulator's last
    /diagnostics (``ended``), and only on the simulator's own: the same status unsigned under
    its name, or signed by another node, ends nothing."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from acc_common.trust import load_key_file, new_key_file
    key_file = new_key_file(tmp_path / 'graph.key')
    key = load_key_file(key_file)
    ended = DiagnosticArray(status=[DiagnosticStatus(name='vehicle_sim', values=[
        KeyValue(key='ended', value='complete')])])
    with ros_context() as (ctx, executor):
        node = AccOuterNode(context=ctx, parameter_overrides=[
            Parameter('key_file', value=str(key_file)), Parameter('exit_with_drive', value=True)])
        assert node.exit_with_drive is True
        done = node.drive_end()
        writers = {name: rclpy.create_node(name, context=ctx)
                   for name in ('intruder', 'vehicle_sim')}
        pubs = {name: w.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.SAMPLE_QOS)
                for name, w in writers.items()}
        for one in (node, *writers.values()):
            executor.add_node(one)
        assert spin_until(executor, lambda: all(p.get_subscription_count() for p in
                                                pubs.values()), 10.0)
        data = serialize_message(ended)
        pubs['vehicle_sim'].publish(data)  # under its name, unsigned: no MAC
        pubs['intruder'].publish(key.sign(topics.DIAGNOSTICS, data))  # signed, not its status
        spin_until(executor, lambda: done.done(), 1.5)
        assert not done.done(), 'a forged end of the drive ended the node'
        pubs['vehicle_sim'].publish(key.sign(topics.DIAGNOSTICS, data))
        assert spin_until(executor, lambda: done.done(), 5.0)
        assert done.result() == 'complete'
        for one in (node, *writers.values()):
            one.destroy_node()
