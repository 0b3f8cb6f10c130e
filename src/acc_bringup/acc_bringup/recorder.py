"""Recorder node: every topic of the graph, as serialized CDR, into a rosbag2 MCAP bag directory.

``ros2 run acc_bringup recorder --ros-args -p output:=runs/x/bag`` records until Ctrl-C or
SIGTERM, then finalizes the file (summary, indexes, statistics, metadata.yaml).  ``acc-run``
starts it by default.  The recorder publishes ``/recorder/progress``, a labelled array whose
stamp is the oldest latest-sample stamp over the per-sample topics it records and whose fields
are the messages received per topic: the lockstep simulator keeps the recorder in step with it,
and acc-run waits until every published message is in before it stops the recorder.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping


from acc_bringup.graph import NODES
from acc_common.graph_topics import (APART_TYPES, DEFAULT_TOPICS, GRAPH_TOPICS, PARAMETER_EVENTS,
                                     PER_SAMPLE, SUPERVISED_TOPICS, graph_topic, message_class,
                                     rebuilt_from, subscribed)
from acc_recordings.bag import (BagWriter, RecordingError, header_stamp_ns, qos_dict,
                             stamp_reader)
from acc_common import topics
from acc_common.conversions import MalformedMessage
from acc_common.counting import CountedNode
from acc_common.derived import SerializedDerived
from acc_common.node_tools import ProgressReporter
from acc_common.params import comma_list, declare_plain
from acc_common.runtime import run_node
from acc_common.trust import UNTRUSTED_PREFIX

PROGRESS = topics.RECORDER_PROGRESS
#: The channel prefix of outside nodes' messages about themselves (not the drive's, no attack).
OUTSIDE_PREFIX = '/acc_graph/outside'
#: /parameter_events held for their node's first signed announcement, at most.
EVENTS_HELD = 256
#: Nodes whose parameters the recording stores.
GRAPH_NODES = tuple(spec.name for spec in NODES)


def published_by(nodes: Iterable[Any]) -> Counter:
    """What ``nodes`` published, per topic (each CountedNode's counts; a node without any
    adds nothing)."""
    counts: Counter = Counter()
    for node in nodes:
        counts.update(getattr(node, 'published', {}))
    return counts


#: How far ahead of the latest /clock a sample's stamp may set its log time [ns].
LOG_AHEAD_MAX_NS = 10 * 10**9


class RecorderNode(CountedNode):
    """Subscribe raw to the graph's topics (or ``topics``) and write them to a bag directory."""

    INPUTS = DEFAULT_TOPICS
    OUTPUTS = (PROGRESS,)

    @classmethod
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        return tuple(subscribed(comma_list(params.get('topics', '')) or DEFAULT_TOPICS)), \
            cls.OUTPUTS

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        output = declare_plain(self, 'output', '', 'Bag directory to create (must not hold a '
                               'recording yet)')
        wanted = declare_plain(self, 'topics', '', 'Comma-separated topics to record (a '
                               'vehicle topic under a namespace too: /car1/ego/pose); empty = '
                               'every topic of the lesson\'s ACC graph (add '
                               f'{",".join(SUPERVISED_TOPICS)} for the supervised one)')
        progress_topics = declare_plain(self, 'progress_topics', '', 'Per-sample topics whose '
                                        'slowest stamp is the progress reported to the '
                                        'simulator; empty = every per-sample topic recorded')
        chunk = declare_plain(self, 'chunk_size_bytes', 1024 * 1024, 'MCAP chunk size: a '
                              'SIGKILL loses at most the chunk being filled [bytes]', 4096,
                              256 * 1024 * 1024)
        compression = declare_plain(self, 'compression', 'zstd', 'Chunk compression: zstd, lz4 '
                                    'or none')
        nodes = declare_plain(self, 'parameter_nodes', ','.join(GRAPH_NODES), 'Nodes whose '
                              'parameters (as each announces them itself) are stored in the '
                              'recording (metadata "acc_stack/parameters"); comma-separated')
        if not output:
            raise RecordingError('recorder: parameter "output" (bag directory) is required')
        names = comma_list(wanted) or list(DEFAULT_TOPICS)
        unknown = [t for t in names if graph_topic(t) is None]
        if unknown:
            raise RecordingError(f'recorder: no known type for {unknown}; record topics of the '
                                 f'graph: {list(GRAPH_TOPICS)}')
        sources = subscribed(names)
        #: per source topic, the derived topics rebuilt from it: (name, graph topic)
        self._rebuild = rebuilt_from(names)
        names += [t for t in sources if t not in names]  # a source topic for derived ones
        self._derived = SerializedDerived()
        per_sample = [t for t in names if graph_topic(t) in PER_SAMPLE]
        followed = comma_list(progress_topics) or per_sample
        stray = [t for t in followed if t not in per_sample]
        if stray:
            raise RecordingError(f'recorder: progress_topics {stray} are not recorded '
                                 'per-sample topics')
        self.writer = BagWriter(output, chunk_size=chunk, compression=compression)
        self.error: str | None = None
        self.progress = ProgressReporter(self, PROGRESS, names, followed)
        self.received = self.progress.received
        self._records: dict[str, Any] = {}
        self.untrusted: dict[str, int] = {}  # topic -> messages of untrusted writers kept
        #: topic -> messages of untrusted writers counted but not kept (beyond the bound)
        self.untrusted_dropped: dict[str, int] = {}
        self.outside: dict[str, int] = {}  # outsiders' messages about themselves, kept apart
        self._own_prefix = b''
        self._untrusted_bytes = 0
        self._untrusted_max = declare_plain(
            self, 'untrusted_max_bytes', 16 * 2**20, 'What the recording keeps of untrusted '
            'writers\' messages at most; beyond, they are only counted (one writer kept '
            '100 MiB before) [bytes]', 0, 2**40)
        self.malformed: dict[str, int] = {}  # topic -> messages whose stamp did not parse
        self._untrusted_seen: set = set()
        self._param_nodes = comma_list(nodes)
        #: the writer check of the parameter announcements (which writers' MACs verified)
        self._announcements: Any = None
        #: /parameter_events of a node whose announcement has not come yet: (node, gid, bytes)
        self._events_held: list[tuple[str, bytes, bytes]] = []
        self._subs = [self._diagnostics_subscription() if t == topics.DIAGNOSTICS
                      else self._parameter_events_subscription() if t == PARAMETER_EVENTS
                      and self.writer_check.allowed is not None
                      else self.create_trusted_subscription(
                          message_class(GRAPH_TOPICS[graph_topic(t) or t]), t,
                          self._callback(t), topics.SAMPLE_QOS, self._untrusted, raw=True)
                      for t in sources]
        self.progress.watch([s for s, t in zip(self._subs, sources) if t in followed])
        self._sim_time = declare_plain(self, 'sim_time_log', True, 'Log times in sim time (the '
                                       'latest /clock recorded) rather than wall time')
        self._sim_now = 0
        self.parameters: dict[str, dict] = {}
        # always: the announcements also show each node's process (its own, the recorder's,
        # included) for /parameter_events
        self._subs.append(self._parameters_subscription())
        self.get_logger().info(f'recording {len(names)} topics to {self.writer.path}')

    def _parameters_subscription(self):
        """Each node's parameters from the node itself: its own announcement on
        ``/acc_graph/parameters`` (signed; with a key, the MAC is the credential), whose
        writer must be the node it names.  Asking the parameter services took whatever
        process answered first under a node's name (an idle impostor that only declared
        parameters set what acc-whatif re-ran with)."""
        import json

        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String

        from acc_common.trust import identifying_check, trusted_subscription
        topic = topics.PARAMETERS
        wanted = {name.lstrip('/') for name in self._param_nodes}

        def receive(data: bytes, writer: str) -> None:
            try:
                said = json.loads(deserialize_message(data, String).data)
                node, values = str(said['node']), dict(said['parameters'])
            except Exception:  # noqa: BLE001 - bytes that do not parse: kept apart
                self._untrusted(topic, f'{writer} (unreadable parameters)', data)
                return
            if writer != node:
                self._untrusted(topic, f'{writer} (parameters of {node})', data)
                return
            if node.lstrip('/') in wanted:
                self.parameters[node.lstrip('/')] = values
            self._release_events()  # a verified announcement shows the node's process
        self._announcements = identifying_check(self, [topic])
        return trusted_subscription(self, self._announcements, String, topic, receive,
                                    topics.PARAMETERS_READER_QOS, self._untrusted,
                                    with_writer=True, raw=True)

    def _parameter_events_subscription(self):
        """/parameter_events, rclpy's own and unsigned: each event from the node it is about
        (its writer), a node of the graph (a ``parameter_nodes`` one or a trusted writer of a
        graph topic), and on an authenticated drive from a process that node's signed
        messages came from (the writer's DDS participant, the first 12 bytes of its GID): an
        impostor under a graph node's name writes from another process.  Forged events were
        recorded as the drive's own; now they are kept apart, as an untrusted writer's
        messages are.  An event of a node none of whose signed messages has come yet waits
        for one (at most :data:`EVENTS_HELD`; kept apart when the recording closes without
        it)."""
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.serialization import deserialize_message

        from acc_common.trust import (ANYONE, DEFAULT_WRITERS, identifying_check, is_own,
                                      trusted_subscription)
        topic = PARAMETER_EVENTS
        wanted = {name.lstrip('/') for name in self._param_nodes}
        wanted |= {name.lstrip('/') for names in (self.writer_check.allowed or {}).values()
                   for name in names if name != ANYONE}
        wanted |= {self.get_fully_qualified_name().lstrip('/'),
                   *(name.lstrip('/') for name in DEFAULT_WRITERS[topics.MONITOR_PROGRESS])}
        self._record_events = self._callback(topic)

        def receive(data: bytes, writer: str, gid: bytes) -> None:
            try:
                node = deserialize_message(data, ParameterEvent).node.lstrip('/')
            except Exception:  # noqa: BLE001 - bytes that do not parse: kept apart
                self._untrusted(topic, f'{writer} (unreadable events)', data)
                return
            if not is_own(writer, node):
                self._untrusted(topic, f'{writer} (events of /{node})', data)
            elif self.message_key is None:  # the name is all there is to check
                self._record_events(data)
            elif node not in wanted:  # a node outside the graph saying its own parameters
                if gid[:12] == self._own_participant():  # acc-run's own (its fault injector)
                    self._record_events(data)
                else:  # an outsider's (a tool, an echo): no attack, and not the drive's
                    self._outside(topic, data)
            elif not self._judge_event(node, gid, data):  # none of its signed messages yet
                if len(self._events_held) < EVENTS_HELD:
                    self._events_held.append((node, gid, data))
                else:
                    self._untrusted(topic, f'{writer} (events before any signed message)', data)
        return trusted_subscription(self, identifying_check(self, [topic]), ParameterEvent,
                                    topic, receive, topics.SAMPLE_QOS, self._untrusted,
                                    with_gid=True, raw=True)

    def _own_participant(self) -> bytes:
        """The first 12 bytes of this process's DDS participant's GIDs (its writers')."""
        if not self._own_prefix:
            for info in self.get_publishers_info_by_topic(PROGRESS):
                if info.node_name == self.get_name():
                    self._own_prefix = bytes(info.endpoint_gid)[:12]
        return self._own_prefix

    def _outside(self, topic: str, data: bytes) -> None:
        """A message of a node outside the graph about itself (its own /parameter_events):
        kept on a channel of its own (``OUTSIDE_PREFIX`` + topic), neither the drive's nor an
        attack's.  An outside subscriber's node says its use_sim_time at its start; recorded as
        the drive's own, it stood among the graph's parameter changes."""
        self.outside[topic] = self.outside.get(topic, 0) + 1
        if self.error:
            return
        try:
            record = self._record_for(topic, OUTSIDE_PREFIX + topic)
            log_ns = self._sim_now if self._sim_time else time.time_ns()
            self.writer.write(record, log_ns, log_ns, data)
        except RecordingError as err:
            self._fail(str(err))

    def _judge_event(self, node: str, gid: bytes, data: bytes) -> bool:
        """Record a graph node's event, or keep it apart, by the processes (DDS participants)
        its signed messages came from so far (its parameter announcements and whatever else
        this recorder verified of it); False, nothing done, while none has come."""
        fqn = f'/{node}'
        signed = self.writer_check.signed_participants(fqn)
        if self._announcements is not None:
            signed |= self._announcements.signed_participants(fqn)
        if not signed:
            return False
        if gid[:12] in signed:
            self._record_events(data)
        else:
            self._untrusted(PARAMETER_EVENTS, f'/{node} (events from another process than its '
                            'signed messages)', data)
        return True

    def _release_events(self) -> None:
        """Judge the held events whose node has now shown its process, in order."""
        if self._events_held:
            self._events_held = [e for e in self._events_held if not self._judge_event(*e)]

    def _untrusted(self, topic: str, writer: str, data: bytes) -> None:
        """A message from a writer the graph does not expect: kept for the forensics, on its
        own channel (``UNTRUSTED_PREFIX`` + topic), so the drive's own channels hold only what
        the graph's nodes took in."""
        self.untrusted[topic] = self.untrusted.get(topic, 0) + 1
        if (topic, writer) not in self._untrusted_seen:
            self._untrusted_seen.add((topic, writer))
            self.get_logger().error(f'{topic}: messages from {writer}, not a trusted writer: '
                                    f'recorded apart on {UNTRUSTED_PREFIX}{topic}')
        if self.error:
            return
        if self._untrusted_bytes + len(data) > self._untrusted_max:  # counted, not kept
            if not self.untrusted_dropped:
                self.get_logger().error(f'untrusted writers sent more than '
                                        f'{self._untrusted_max} bytes: counted from now on, '
                                        'no longer recorded')
            self.untrusted_dropped[topic] = self.untrusted_dropped.get(topic, 0) + 1
            return
        self._untrusted_bytes += len(data)
        try:
            record = self._record_for(topic, UNTRUSTED_PREFIX + topic)
            log_ns = self._sim_now if self._sim_time else time.time_ns()
            try:
                stamp = record.stamp_of(data) if record.stamp_of else log_ns
            except Exception:  # noqa: BLE001 - an attacker's bytes: keep them, stamped now
                stamp = log_ns
            self.writer.write(record, log_ns, stamp, data)
        except RecordingError as err:
            self._fail(str(err))

    def _diagnostics_subscription(self):
        """/diagnostics, shared by every node of the graph: each status from the node it is
        about (its name is the writer's, acc_common.node_tools.DiagnosticsTimer); an array
        with a status of another name, or that does not parse, is kept apart, as an untrusted
        writer's message is."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        from acc_common.trust import identifying_check, trusted_subscription
        from acc_common.trust import is_own
        topic = topics.DIAGNOSTICS
        record = self._callback(topic)
        if self.writer_check.allowed is None:  # trusted_writers "*": every writer
            return self.create_subscription(DiagnosticArray, topic, record, topics.SAMPLE_QOS,
                                            raw=True)

        def receive(data: bytes, writer: str) -> None:
            try:
                names = {status.name for status in deserialize_message(
                    data, DiagnosticArray).status}
            except Exception:  # noqa: BLE001 - bytes that do not parse: kept apart
                names = {'(unreadable)'}
            if all(is_own(writer, name) for name in names):
                record(data)
            else:
                self._untrusted(topic, f'{writer} (statuses of {", ".join(sorted(names))})',
                                data)
        return trusted_subscription(self, identifying_check(self, [topic]), DiagnosticArray,
                                    topic, receive,
                                    topics.SAMPLE_QOS, self._untrusted, with_writer=True,
                                    raw=True)

    def _record_for(self, topic: str, channel: str | None = None):
        channel = channel or topic
        record = self._records.get(channel)
        if record is None:
            type_name = GRAPH_TOPICS.get(graph_topic(topic) or topic) or APART_TYPES[topic]
            infos = self.get_publishers_info_by_topic(topic)
            qos = [qos_dict(i.qos_profile) for i in infos]
            type_hash = str(infos[0].topic_type_hash) if infos else ''
            record = self._records[channel] = self.writer.add_topic(channel, type_name, qos,
                                                                    type_hash)
            record.stamp_of = stamp_reader(type_name)
        return record

    def _callback(self, topic: str):
        seen = self.progress.seen
        is_clock = topic == topics.CLOCK
        per_sample = (graph_topic(topic) or topic) in topics.VEHICLE

        def receive(data: bytes) -> None:
            if is_clock:  # receive time in sim time: the latest /clock taken in (what rclpy's
                self._sim_now = header_stamp_ns(data)  # time source does, without its cost)
            log_ns = self._sim_now if self._sim_time else time.time_ns()
            if self.error:
                seen(topic, None)
                return
            try:
                record = self._record_for(topic)
                try:
                    stamp = record.stamp_of(data) if record.stamp_of else log_ns
                except Exception:  # noqa: BLE001 - bytes that do not parse: kept, not raised
                    self.malformed[topic] = self.malformed.get(topic, 0) + 1
                    stamp = None
                if (per_sample and self._sim_time and stamp is not None
                        and log_ns < stamp <= log_ns + LOG_AHEAD_MAX_NS):
                    # /clock comes every few samples (vehicle_sim clock_period_samples): a
                    # sample's message is taken in at its own time, as with a /clock per sample
                    log_ns = stamp
                self.writer.write(record, log_ns, log_ns if stamp is None else stamp, data)
                if rebuild and stamp is not None:
                    self._write_derived(topic, source, rebuild, data, log_ns, stamp)
            except RecordingError as err:
                self._fail(str(err))
                seen(topic, None)
                return
            seen(topic, stamp)
        rebuild = self._rebuild.get(topic)
        source = graph_topic(topic) or topic
        return receive

    def _write_derived(self, topic: str, source: str, rebuild: list[tuple[str, str]],
                       data: bytes, log_ns: int, stamp: int) -> None:
        """The derived standard topics of one message of ``topic`` (graph topic ``source``,
        a key of acc_common.derived.SOURCE_FIELDS), as its node would publish them, written
        beside it; a message that is not its node's layout rebuilds nothing (counted
        malformed)."""
        try:  # the node's bytes, read as its consumers read them (acc_common.wire)
            rebuilt = self._derived.rebuild(source, data, stamp, rebuild)
        except MalformedMessage:
            self.malformed[topic] = self.malformed.get(topic, 0) + 1
            return
        seen = self.progress.seen
        for name, message in rebuilt:
            self.writer.write(self._record_for(name), log_ns, stamp, message)
            seen(name, stamp)

    def has_all(self, published: Mapping[str, int]) -> bool:
        """Every message of ``published`` (count per topic) that this recorder records is in."""
        return not any(self.received.get(t, 0) < n for t, n in published.items()
                       if t in self.received)

    def catch_up(self, published: Callable[[], Mapping[str, int]],
                 spin: Callable[[], None], timeout_s: float = 10.0) -> bool:
        """Spin (``spin()``: one turn of the executor it is on) until it has all that was
        ``published()`` -- counted anew at each turn, since a node on the same executor may
        still publish from a callback of this very loop (an out-of-loop node's last sample;
        CI once lost an /rls/estimate so) -- and a turn then adds nothing; or until
        ``timeout_s``.  Returns whether it caught up."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            counts = dict(published())
            if self.has_all(counts):
                spin()
                if dict(published()) == counts:
                    return True
                continue
            spin()
        return self.has_all(published())

    def _fail(self, reason: str) -> None:
        self.error = reason
        self.get_logger().error(f'recording stopped: {reason}')

    def store_scenario(self, source: str | Path, name: str, duration_s: float,
                       vehicles: int | None = None) -> None:
        """Store the scenario the drive ran (``acc_stack/scenario``: its name, its file's
        text, the duration driven; ``vehicles`` for a platoon), so a what-if can drive it
        again and a reader knows what was driven.  Raises OSError for an unreadable file."""
        values = {'name': name, 'yaml': Path(source).read_text(encoding='utf-8'),
                  'duration_s': str(duration_s)}
        if vehicles is not None:
            values['vehicles'] = str(vehicles)
        self.writer.add_metadata('acc_stack/scenario', values)

    def close(self) -> dict:
        """Finalize the bag; returns its metadata (idempotent)."""
        if self.writer.closed:
            return self.writer.metadata()
        start = time.monotonic()
        import yaml
        self._release_events()
        for node, _, data in self._events_held:  # their node never showed its process
            self._untrusted(PARAMETER_EVENTS, f'/{node} (events of a node that sent no signed '
                            'message)', data)
        self._events_held = []
        if self.parameters:
            self.writer.add_metadata('acc_stack/parameters', {
                node: yaml.safe_dump(values, sort_keys=True)
                for node, values in self.parameters.items()})
        missing = [n for n in self._param_nodes if n not in self.parameters]
        if missing:
            self.get_logger().warning(f'no parameters recorded for {missing}')
        info = self.writer.close()
        self.get_logger().info(
            f'recording finalized: {info["message_count"]} messages in {self.writer.path} '
            f'({time.monotonic() - start:.3f} s to close)')
        return info

    def report_extra(self) -> dict:
        recorded = {name: t.count for name, t in self.writer.topics.items()}
        return {**super().report_extra(), 'received': self.received, 'recorded': recorded,
                'untrusted': dict(self.untrusted),
                'untrusted_not_kept': dict(self.untrusted_dropped),
                'outside': dict(self.outside),
                'faults': {'foreign_writer': sum(self.untrusted.values()),
                           'malformed': sum(self.malformed.values())},
                'error': self.error, 'path': str(self.writer.path)}

    def destroy_node(self) -> None:
        try:
            self.close()
        except RecordingError as err:
            self._fail(str(err))
        super().destroy_node()


def main(args=None) -> int:
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
