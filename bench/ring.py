"""A bare rclpy ring with the graph's message pattern and none of the project's code.

The baseline that says what the transport alone costs.  Pattern ``graph`` is the graph's: the
simulator's two per-sample topics (its state and truth, and ``/clock`` every 10th sample),
acc_outer's one (its state), adaptive_inner's two (the command and its state) and the RLS's
one, with the same message types and QoS, each consumer waiting for the inputs the real node
joins and answering with its real outputs; one more node takes every topic in serialized, as
the recorder does (and writes nothing).  Messages carry the stamp and nothing computed, and
are taken and published as CDR bytes, as the graph's nodes do (acc_common.wire): no Python
message objects.  In
lockstep like the graph: the simulator publishes sample k+1 when the command of sample k is
in.  ``state`` is the graph's pattern before acc_outer's one message (its /acc/accel_ref too,
which adaptive_inner joined), ``before`` the one before /vehicle_sim/state (the simulator's
seven standard topics, joined by each consumer), ``lean`` a further step (the command a
labelled array that carries the inner loop's state).

In one process (:func:`drive`) or with a process per node (:func:`drive_processes`, as
``acc-run`` runs the graph). Used by bench/bench_drive.py; ``python bench/ring.py [samples]
[--processes]`` runs it alone.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from collections import defaultdict

import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped, WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
SIM = {'lead/pose': PoseStamped, 'lead/twist': TwistStamped, 'ego/pose': PoseStamped,
       'ego/twist': TwistStamped, 'ego/accel': AccelStamped,
       'powertrain/status': Float64MultiArray, 'vehicle_sim/truth': Float64MultiArray}
#: node: (inputs it joins per sample, outputs it publishes per sample)
CONSUMERS = {
    'acc_outer': (('lead/pose', 'lead/twist', 'ego/pose', 'ego/twist'),
                  {'acc/accel_ref': AccelStamped, 'acc_outer/state': Float64MultiArray}),
    'adaptive_inner': (('acc/accel_ref', 'ego/twist', 'ego/pose'),
                       {'powertrain/torque_cmd': WrenchStamped,
                        'adaptive_inner/state': Float64MultiArray}),
    'rls_monitor': (('ego/twist', 'ego/accel', 'ego/pose', 'powertrain/torque_cmd'),
                    {'rls/estimate': Float64MultiArray}),
}
TYPES = {**SIM, **{t: k for _, outs in CONSUMERS.values() for t, k in outs.items()},
         'clock': Clock}
DT_NS = 10_000_000

#: A further step: one state message per vehicle from the simulator (besides its truth, for the
#: recorder), one message per controller (the command, a labelled array, carries the inner
#: loop's state).
LEAN_SIM = {'vehicle_sim/state': Float64MultiArray, 'vehicle_sim/truth': Float64MultiArray}
LEAN_CONSUMERS = {
    'acc_outer': (('vehicle_sim/state',), {'acc_outer/state': Float64MultiArray}),
    'adaptive_inner': (('acc_outer/state', 'vehicle_sim/state'),
                       {'powertrain/torque_cmd': Float64MultiArray}),
    'rls_monitor': (('vehicle_sim/state', 'powertrain/torque_cmd'),
                    {'rls/estimate': Float64MultiArray}),
}
#: The graph's pattern after the simulator's state and before acc_outer's one message.
STATE_CONSUMERS = {
    'acc_outer': (('vehicle_sim/state',),
                  {'acc/accel_ref': AccelStamped, 'acc_outer/state': Float64MultiArray}),
    'adaptive_inner': (('acc/accel_ref', 'vehicle_sim/state'),
                       {'powertrain/torque_cmd': WrenchStamped,
                        'adaptive_inner/state': Float64MultiArray}),
    'rls_monitor': (('vehicle_sim/state', 'powertrain/torque_cmd'),
                    {'rls/estimate': Float64MultiArray}),
}
#: The graph's pattern now: acc_outer's one message (the inner loop reads ``a_ref_mps2`` of
#: /acc_outer/state; the standard /acc/accel_ref is derived from it); adaptive_inner's command
#: and state.
FOLDED_CONSUMERS = {
    'acc_outer': (('vehicle_sim/state',), {'acc_outer/state': Float64MultiArray}),
    'adaptive_inner': (('acc_outer/state', 'vehicle_sim/state'),
                       {'powertrain/torque_cmd': WrenchStamped,
                        'adaptive_inner/state': Float64MultiArray}),
    'rls_monitor': (('vehicle_sim/state', 'powertrain/torque_cmd'),
                    {'rls/estimate': Float64MultiArray}),
}
PATTERNS = {'graph': (LEAN_SIM, FOLDED_CONSUMERS, WrenchStamped),
            'state': (LEAN_SIM, STATE_CONSUMERS, WrenchStamped),
            'before': (SIM, CONSUMERS, WrenchStamped),
            'lean': (LEAN_SIM, LEAN_CONSUMERS, Float64MultiArray)}


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


#: How many float64 each message carries after its stamp (a labelled array: 6 numbers, the
#: stamp first, no layout; a stamped message: its header with an empty frame id, then these).
_NUMBERS = {PoseStamped: 7, TwistStamped: 6, AccelStamped: 6, WrenchStamped: 6,
            Float64MultiArray: 6}
_ARRAY = struct.Struct('<4s3I4x6d')     # encapsulation, dim count 0, data_offset, data count
_STAMPED = {k: struct.Struct(f'<4siII4x{n}d') for k, n in _NUMBERS.items()}  # sec, nsec, ''
_CDR_LE = b'\x00\x01\x00\x00'


def _ns(data: bytes, kind) -> int:
    """The stamp of a ``kind`` message taken as bytes (the graph reads its inputs so: no
    message objects)."""
    if kind is Float64MultiArray:
        return round(struct.unpack_from('<d', data, 20)[0] * 1e9)
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def _message(kind, ns: int) -> bytes:
    """The CDR bytes of a ``kind`` message stamped ``ns`` (the graph publishes bytes too)."""
    if kind is Float64MultiArray:
        return _ARRAY.pack(_CDR_LE, 0, 0, 6, ns * 1e-9, 0.0, 0.0, 0.0, 0.0, 0.0)
    return _STAMPED[kind].pack(_CDR_LE, ns // 1_000_000_000, ns % 1_000_000_000, 1,
                               *([0.0] * _NUMBERS[kind]))


class Consumer(Node):
    def __init__(self, name: str, context, consumers: dict = CONSUMERS) -> None:
        super().__init__(name, context=context)
        inputs, outputs = consumers[name]
        types = {**TYPES, **{t: k for _, outs in consumers.values() for t, k in outs.items()},
                 **LEAN_SIM}
        self.pubs = [(self.create_publisher(k, t, QOS), k) for t, k in outputs.items()]
        self.need = len(inputs)
        self.have: defaultdict[int, int] = defaultdict(int)
        for topic in inputs:
            self.create_subscription(types[topic], topic,
                                     lambda data, kind=types[topic]: self.receive(data, kind),
                                     QOS, raw=True)

    def receive(self, data: bytes, kind) -> None:
        ns = _ns(data, kind)
        self.have[ns] += 1
        if self.have[ns] == self.need:
            del self.have[ns]
            for pub, kind in self.pubs:
                pub.publish(_message(kind, ns))


class Simulator(Node):
    def __init__(self, samples: int, context, pattern: str = 'graph') -> None:
        super().__init__('vehicle_sim', context=context)
        sim, _, command = PATTERNS[pattern]
        self.samples, self.k = samples, 0
        self.clock = self.create_publisher(Clock, 'clock', QOS)
        self.pubs = [(self.create_publisher(k, t, QOS), k) for t, k in sim.items()]
        self.command_kind = command
        self.create_subscription(command, 'powertrain/torque_cmd', self.command, QOS,
                                 raw=True)
        self.done = Future()
        self.start = self.end = 0.0

    def publish_sample(self) -> None:
        ns = self.k * DT_NS
        if self.k % 10 == 0 or self.k == self.samples - 1:
            self.clock.publish(Clock(clock=_stamp(ns)))
        for pub, kind in self.pubs:
            pub.publish(_message(kind, ns))

    def command(self, msg) -> None:
        if _ns(msg, self.command_kind) != self.k * DT_NS:
            return
        self.k += 1
        if self.k == self.samples:
            self.end = time.perf_counter()
            self.done.set_result(True)
            return
        self.publish_sample()


class Recorder(Node):
    """Every topic taken in serialized (no deserialization), counted."""

    def __init__(self, context, pattern: str = 'graph') -> None:
        super().__init__('recorder', context=context)
        self.count = 0
        sim, consumers, _ = PATTERNS[pattern]
        types = {**sim, **{t: k for _, outs in consumers.values() for t, k in outs.items()},
                 'clock': Clock}
        for topic, kind in types.items():
            self.create_subscription(kind, topic, self.receive, QOS, raw=True)

    def receive(self, data: bytes) -> None:
        self.count += 1


def drive(samples: int, record: bool = True, pattern: str = 'graph') -> float:
    """Wall time of ``samples`` lockstep samples of the ring (discovery excluded) [s];
    ``pattern``: one of :data:`PATTERNS` (the graph's messages, as they were, or the next step)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor = EventsExecutor(context=context)
        consumers = PATTERNS[pattern][1]
        sim = Simulator(samples, context, pattern)
        nodes = [sim, *(Consumer(name, context, consumers) for name in consumers)]
        if record:
            nodes.append(Recorder(context, pattern))
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # discovery: every writer matched (in-process)
            executor.spin_once(timeout_sec=0.05)
            if all(pub.get_subscription_count() > 0 for pub, _ in sim.pubs):
                break
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        sim.start = time.perf_counter()
        sim.publish_sample()
        while not sim.done.done():  # the executor's own loop, as the graph's drive
            executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
        for node in nodes:
            node.destroy_node()
        return sim.end - sim.start
    finally:
        rclpy.shutdown(context=context)


def _expected(pattern: str, record: bool) -> dict[str, tuple[int, int]]:
    """Per topic: (publishers, subscribers) of the whole ring once discovery is done."""
    sim, consumers, _ = PATTERNS[pattern]
    outputs = {t for _, outs in consumers.values() for t in outs}
    topics = [*sim, 'clock', *outputs]
    subs = {t: sum(t in inputs for inputs, _ in consumers.values()) + int(record)
            for t in topics}
    subs['powertrain/torque_cmd'] += 1  # the simulator
    return {t: (1, subs[t]) for t in topics}


def serve(name: str, pattern: str) -> None:
    """One node of the ring alone in this process, until SIGINT (``drive_processes``)."""
    import signal
    from acc_common.runtime import ensure_loopback
    ensure_loopback()
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    node = (Recorder(context, pattern) if name == 'recorder'
            else Consumer(name, context, PATTERNS[pattern][1]))
    executor.add_node(node)
    stop: Future = Future()
    # SIGINT ends the loop between two turns (not as an exception inside a callback). Set
    # here, not inherited: a bench started in the background (`cmd &` from a script, nohup)
    # hands its children SIGINT ignored, as POSIX shells do for asynchronous commands, and
    # every node then sat out the 10 s grace and was killed (40 s a ring drive of 4.5 s)
    signal.signal(signal.SIGINT, lambda *_: stop.set_result(True))
    try:
        while context.ok() and not stop.done():
            executor.spin_until_future_complete(stop, timeout_sec=0.2)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def drive_processes(samples: int, record: bool = True, pattern: str = 'graph') -> float:
    """:func:`drive` with each node in a process of its own, as ``acc-run`` runs the graph: the
    consumers and the recorder in child processes, the simulator here (discovery on 127.0.0.1,
    UDP, as the graph: acc_common.runtime.ensure_loopback)."""
    import signal
    import subprocess
    from acc_common.runtime import ensure_loopback
    ensure_loopback()
    names = [*PATTERNS[pattern][1], *(['recorder'] if record else [])]
    began = time.monotonic()
    procs = [subprocess.Popen([sys.executable, __file__, '--node', name, '--pattern', pattern])
             for name in names]
    phases: dict[str, float] = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor = EventsExecutor(context=context)
        sim = Simulator(samples, context, pattern)
        executor.add_node(sim)
        expected = _expected(pattern, record)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # discovery: every writer and reader of the ring
            executor.spin_once(timeout_sec=0.05)
            if all(sim.count_publishers(t) >= p and sim.count_subscribers(t) >= n
                   for t, (p, n) in expected.items()):
                break
        else:
            raise RuntimeError('the ring did not connect within 30 s')
        phases['discovery'] = time.monotonic() - began
        settle = time.monotonic() + 1.0  # the readers matched to the writers on both sides
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        sim.start = time.perf_counter()
        sim.publish_sample()
        while not sim.done.done():
            executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
            if any(p.poll() is not None for p in procs):
                raise RuntimeError('a ring process ended during the drive')
        sim.destroy_node()
        phases['drive'] = sim.end - sim.start
        return sim.end - sim.start
    finally:
        ended = time.monotonic()
        rclpy.shutdown(context=context)
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        killed = []
        for name, proc in zip(names, procs):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                killed.append(name)
                proc.wait()  # reaped: its CPU time counts in the caller's RUSAGE_CHILDREN
        # where a slow whole went (the drive bench once saw 49 s for a 4.5 s drive)
        print(f'ring, a process per node: discovery {phases.get("discovery", math.nan):.1f} s, '
              f'drive {phases.get("drive", math.nan):.1f} s, the processes\' exit '
              f'{time.monotonic() - ended:.1f} s'
              + (f' ({", ".join(killed)} killed after 10 s)' if killed else ''),
              file=sys.stderr, flush=True)


if __name__ == '__main__':
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('samples', nargs='?', type=int, default=8002)
    parser.add_argument('--processes', action='store_true', help='a process per node')
    parser.add_argument('--node', help=argparse.SUPPRESS)  # a child of --processes
    parser.add_argument('--pattern', default='graph', choices=sorted(PATTERNS))
    opts = parser.parse_args()
    if opts.node:
        serve(opts.node, opts.pattern)
        sys.exit(0)
    for kind in PATTERNS:
        run = drive_processes if opts.processes else drive
        took = run(opts.samples, pattern=kind)
        print(f'bare ring, {kind} pattern{", a process per node" if opts.processes else ""}: '
              f'{opts.samples} samples in {took:.2f} s, {took / opts.samples * 1e6:.0f} us per '
              'sample')
