"""ROS node of the simulated world: owns /clock, publishes lead and ego state, applies torque.

Lockstep (default): publish the state of ``t_k``, wait for the torque command stamped ``t_k``,
integrate to ``t_k+1``, publish, and so on; deterministic and as fast as the graph allows.  A
command that does not come within ``command_timeout_s`` ends the drive with an error.  Before
``t_0`` the node waits until the graph is connected (``start_subscribers``/``start_publishers``)
and, during the drive, keeps consumers that are outside the loop (``sync_topics``) within
``sync_window_samples`` of the loop, and waits for them at the end, so nothing is dropped.
What to start, apply, step or hold is decided without ROS in :mod:`vehicle_sim.lockstep`
(:class:`~vehicle_sim.lockstep.StartGate`, :class:`~vehicle_sim.lockstep.CommandGate`); this
node steps the world, publishes, and says what it refused.

Real time: steps on a wall-clock timer at ``dt / real_time_factor`` and applies the latest
command (zero-order hold), counting late commands.

Per sample the node publishes (all stamped ``t_k``) /vehicle_sim/state, what the sensors report
(lead and ego position and speed, the ego acceleration realised over ``[t_k-1, t_k]``, the road
pitch (REP 103: uphill is negative pitch), the gear and the applied torque), the one input the
controllers take of it, and /vehicle_sim/truth (with the true bumper gap and, from a contact on,
the relative speed at contact); /clock every ``clock_period_samples``.  The standard topics of
the same measurements, /lead/pose, /lead/twist, /ego/pose (orientation: the pitch), /ego/twist,
/ego/accel and /powertrain/status, go out while they have a subscriber
(:mod:`acc_common.derived`; the recorder rebuilds them from the state).

A platoon (``platoon_vehicles`` N > 0, lockstep): the scenario's lead and N followers in a
string (:mod:`vehicle_sim.platoon`), follower ``i`` under ``car<i>/``: ``car1/ego/pose``, ...,
``car2/lead/pose`` (the state of car1), one ``/clock``; each sample waits for the command of
every follower on ``car<i>/powertrain/torque_cmd``, from ``/car<i>/adaptive_inner`` (or the node
``trusted_writers`` names, in that car's namespace).

A collision (the bumper gap reaches 0; see :mod:`vehicle_sim.plant`) ends the drive at that
sample: it is logged and published on /diagnostics (ERROR) at once, kept in the node's report,
and the process exits with :data:`EXIT_COLLISION`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from acc_common.counting import CountedNode, matched_report
from acc_common.trust import trusted_subscription
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.config import ConfigError
from acc_common.derived import TYPES as DERIVED_TYPES, SerializedDerived
from acc_common.elementwise import any_of
from acc_common.conversions import MalformedMessage, set_time
from acc_common.wire import TORQUE_Y, LabelledOutput, labelled_input, wrench_input
from acc_common.trust import is_own
from acc_common.node_tools import ERROR, OK, WARN, DiagnosticsTimer
from acc_common.params import comma_list, declare_plain
from acc_common.runtime import run_node
from vehicle_sim import ending
from vehicle_sim.dynamics import pitch_from_grade
from vehicle_sim.lockstep import CommandGate, LatencyMeter, Offer, Start, StartGate, Step
from vehicle_sim.plant import WorldSim
from vehicle_sim.platoon import MAX_VEHICLES, load_platoon, section_vehicles
from vehicle_sim.scenario import load_scenario

#: Fields of /vehicle_sim/truth after stamp_s.
TRUTH_FIELDS = LABELLED_FIELDS[topics.TRUTH]

#: Fields of /vehicle_sim/state after stamp_s: what the sensors report.  The gear is the one
#: engaged for [t_k, t_k+1], the torque the one the actuator applied over [t_k-1, t_k].
STATE_FIELDS = LABELLED_FIELDS[topics.VEHICLE_STATE]

MODES = ('lockstep', 'realtime')
#: What the simulator counts of untrusted writers (their sum is its ``foreign_writer``): commands,
#: sync messages (sync_topics) and matched-readers reports not of the node they name.
FOREIGN = ('foreign_commands', 'foreign_sync', 'foreign_reports')


#: Exit code of a drive that ended in a collision (vehicle_sim.ending has them all).
EXIT_COLLISION = ending.EXIT_COLLISION


def _member(x: Any, i: int) -> Any:
    """Member ``i`` of a platoon's value (one shared by every member is that value)."""
    return x[i] if np.ndim(x) else x


def _whole(x: Any, i: int) -> Any:
    """The one ego's value, as it is."""
    return x


def parse_counts(text: str, what: str) -> dict[str, int]:
    """``"/a=2,/b=1"`` -> ``{'/a': 2, '/b': 1}``; raises ConfigError naming the bad item."""
    counts = {}
    for item in comma_list(text):
        topic, sep, count = item.partition('=')
        if not sep or not topic.startswith('/') or not count.strip().isdigit():
            raise ConfigError(f'{what}: expected "/topic=N", got {item!r}')
        counts[topic.strip()] = int(count)
    return counts


class VehicleSimNode(CountedNode):
    """Lead and ego vehicles of one scenario, stepped in lockstep with the controller."""

    INPUTS = (topics.TORQUE_CMD,)
    #: /clock, the state and the truth; the derived standard topics on demand (see above).
    OUTPUTS = (topics.CLOCK, topics.VEHICLE_STATE, topics.TRUTH, *topics.DERIVED)
    #: What each vehicle of a platoon has of them (under its car<i>/).
    PER_VEHICLE = OUTPUTS[1:]

    @classmethod
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        n = int(params.get('platoon_vehicles', 0) or 0)
        if n <= 0:
            return cls.INPUTS, cls.OUTPUTS
        cars = [f'/car{i}' for i in range(1, n + 1)]
        return (tuple(c + t for c in cars for t in cls.INPUTS),
                (topics.CLOCK, *(c + t for c in cars for t in cls.PER_VEHICLE)))

    def __init__(self, **kwargs) -> None:
        super().__init__('vehicle_sim', **kwargs)
        p = lambda *a: declare_plain(self, *a)  # noqa: E731
        scenario_name = p('scenario', 'reference', 'Shipped scenario name or path of a scenario '
                          'YAML file')
        self.mode = p('mode', 'lockstep', f'Time mode: one of {MODES}')
        duration = p('duration_s', 0.0, 'Drive length; 0 = the scenario\'s [s]', 0.0, 1e6)
        self.command_timeout_s = p('command_timeout_s', 5.0, 'Lockstep: wall time to wait for '
                                   'the command of a sample before the drive fails [s]',
                                   0.01, 3600.0)
        self.real_time_factor = p('real_time_factor', 1.0, 'Real-time mode: sim seconds per '
                                  'wall second', 0.01, 100.0)
        self._start_subs = parse_counts(p('start_subscribers', '', 'Before t_0, wait until '
                                          'each topic has at least N subscribers: '
                                          '"/topic=N,..."'), 'start_subscribers')
        self._start_pubs = parse_counts(p('start_publishers', f'{topics.TORQUE_CMD}=1',
                                          'Before t_0, wait until each topic has at least N '
                                          'publishers: "/topic=N,..."'), 'start_publishers')
        self.start_settle_s = p('start_settle_s', 0.3, 'Wall time the start condition must hold '
                                'before t_0 is published [s]', 0.0, 60.0)
        self.start_timeout_s = p('start_timeout_s', 60.0, 'Wall time to wait for the start '
                                 'condition before giving up [s]', 0.1, 3600.0)
        sync = p('sync_topics', '', 'Labelled-array topics outside the loop (e.g. '
                 '/rls/estimate) that must stay within sync_window_samples and be complete at '
                 'the end: comma-separated')
        matched = p('start_matched_nodes', '', 'Nodes whose every writer must report on '
                    '/acc_graph/writers_matched at least the readers start_subscribers names '
                    'for its topic before t_0 (DDS matched on the writing side too): '
                    'comma-separated')
        ready = p('start_ready_topics', '', 'Sync topics whose first message (a consumer saying '
                  'all its inputs are matched) must arrive before t_0: comma-separated')
        holds = p('hold_at_s', '', 'Lockstep: sim times at which the drive holds for hold_s of '
                  'wall time once the sample there is answered, before it steps on (acc-run '
                  'sets its fault times, so that a fault injected from outside lands at its '
                  'sample): comma-separated [s]')
        self.hold_s = p('hold_s', 0.5, 'Wall time of each hold of hold_at_s; below '
                        'command_timeout_s [s]', 0.0, 60.0)
        self.clock_period = p('clock_period_samples', 10, 'Publish /clock at t_0, every N-th '
                              'sample and the last one (1 = every sample). The controllers '
                              'run on their samples\' stamps, so this only sets how finely '
                              'sim-time clocks (timers, logs, diagnostics stamps) follow', 1,
                              1000)
        self.sync_window = p('sync_window_samples', 100, 'How far (samples) a sync topic may '
                             'lag the loop; times the messages a sample brings on one topic '
                             '(1, more under a flood of forgeries), keep below the sample QoS '
                             'depth (5000)', 1, 999)
        platoon = p('platoon_vehicles', 0, 'Followers in a string behind the scenario\'s lead, '
                    'follower i under car<i>/ (lockstep); 0 = as many as the scenario\'s '
                    'platoon section says, or its one ego without one', 0, MAX_VEHICLES)
        platoon = platoon or section_vehicles(scenario_name)
        if self.mode not in MODES:
            raise ConfigError(f'vehicle_sim: mode={self.mode!r} is not one of {MODES}')
        try:
            holds_ns = sorted(round(float(t) * 1e9) for t in comma_list(holds))
        except ValueError:
            raise ConfigError(f'vehicle_sim: hold_at_s={holds!r} is not a comma-separated list '
                              'of times [s]') from None
        if holds_ns and self.hold_s >= self.command_timeout_s:
            raise ConfigError(f'vehicle_sim: hold_s={self.hold_s} must be below '
                              f'command_timeout_s={self.command_timeout_s}')
        self._holding: Any = None  # the timer of a hold under way
        if platoon and self.mode != 'lockstep':
            raise ConfigError('vehicle_sim: a platoon runs in lockstep only')
        self.scenario = (load_platoon(scenario_name, platoon) if platoon
                         else load_scenario(scenario_name))
        if duration > 0:
            self.scenario = type(self.scenario)(**{**self.scenario.__dict__,
                                                   'duration_s': duration})
        self.world = WorldSim(self.scenario, platoon=bool(platoon))
        #: each vehicle's topic prefix: '' for the one ego (the names of acc_common.topics)
        self.vehicles = [f'car{i}' for i in range(1, platoon + 1)] if platoon else ['']
        self.done: Future = Future()
        self.exit_code = 0
        self.ended: str | None = None  # how the drive ended (vehicle_sim.ending), once it has
        self.error: str | None = None
        self.collision: dict | None = None  # {'t_s', 'relative_speed_mps'} of the contact
        self.wall_time_s: float | None = None
        self.stats = {'samples_published': 0, 'commands_applied': 0, 'late_commands': 0,
                      'stale_commands': 0, 'nonfinite_commands': 0,
                      'duplicate_commands': 0, 'conflicting_commands': 0, 'future_commands': 0,
                      'malformed_commands': 0, 'malformed_sync': 0, **dict.fromkeys(FOREIGN, 0),
                      'longest_stall_s': 0.0, 'longest_stall_wall_s': 0.0}
        self._late_run = 0  # real time: samples in a row without their own command
        #: from a sample's publication to the command that answers it (wall time)
        self.latency = LatencyMeter()
        self._foreign_seen: set = set()
        self._wait_since = 0.0
        # every topic named in a parameter, resolved in this node's namespace (a vehicle topic
        # moves with it, see acc_common.topics.local), so that all of them compare with the
        # resolved names of the writers' reports and the graph's counts
        here = lambda t: self.resolve_topic_name(topics.local(t))  # noqa: E731
        self._start_subs = {here(t): n for t, n in self._start_subs.items()}
        self._start_pubs = {here(t): n for t, n in self._start_pubs.items()}
        self._sync_topics = [here(t) for t in comma_list(sync)]
        #: which command is applied, when the world steps and holds (vehicle_sim.lockstep)
        self.gate = CommandGate(len(self.vehicles), self.stats, self._sync_topics,
                                self.sync_window, self.scenario.dt_ns, holds_ns,
                                realtime=self.mode == 'realtime')
        self._ready_topics = [here(t) for t in comma_list(ready)]
        self._ready_seen: set[str] = set()
        unknown = set(self._ready_topics) - set(self._sync_topics)
        if unknown:
            raise ConfigError(f'vehicle_sim: start_ready_topics {sorted(unknown)} must also be '
                              'sync_topics')
        self._matched_nodes = comma_list(matched)
        self._matched: dict[str, dict[str, int]] = {}  # node -> topic -> readers matched
        self.start_gate = StartGate(self.start_settle_s, self.start_timeout_s, time.monotonic())
        self._final_ns: int | None = None
        self._make_publishers()
        if platoon:  # each car's command from that car's writer
            self._writer_check = self._platoon_check()
        self._command = wrench_input()  # each command read from its bytes
        self._cmd_subs = [self.create_trusted_subscription(
            WrenchStamped, self._topic(car, topics.TORQUE_CMD), self._command_cb(i),
            topics.SAMPLE_QOS, self._foreign, raw=True) for i, car in enumerate(self.vehicles)]
        # the out-of-loop consumers' stamps, read from their bytes, and only from the node the
        # graph has write each (a forged stamp ahead would let the drive leave them behind)
        sync_check = self._sync_check(comma_list(sync))
        self._sync_subs = [trusted_subscription(
            self, sync_check, Float64MultiArray, t, self._sync_cb(t, labelled_input(
                LABELLED_FIELDS.get(base))), topics.SAMPLE_QOS, self._foreign_sync, raw=True)
            for t, (_, base) in zip(self._sync_topics, map(self._car_topic, comma_list(sync)))]
        if self._matched_nodes:  # a platoon: each car's nodes report in its namespace
            from diagnostic_msgs.msg import DiagnosticStatus
            from acc_common.trust import identifying_check
            cars = self.vehicles + [''] if platoon else self.vehicles  # + a recorder
            names = [f'{car}{topics.WRITERS_MATCHED}' if car else topics.WRITERS_MATCHED
                     for car in cars]
            # each report from the node it is about (an outside writer could otherwise report
            # a node's writers matched for it and start the drive before they are)
            reports = identifying_check(self, names)
            self._matched_subs = [trusted_subscription(
                self, reports, DiagnosticStatus, t, self._matched_cb(car),
                topics.MATCHED_READER_QOS, self._foreign_report, with_writer=True)
                for t, car in zip(names, cars)]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watch = self.create_timer(0.05, self._watchdog, clock=steady)
        self._step_timer: Any = None
        self.diagnostics = DiagnosticsTimer(self, 1.0, self._report)
        sc = self.scenario
        self.get_logger().info(
            f'scenario {sc.name!r} ({sc.source}): {sc.sample_count} samples of {sc.dt_s} s, '
            f'{sc.duration_s} s, mode {self.mode}; waiting for subscribers '
            f'{self._start_subs or "-"} and publishers {self._start_pubs or "-"}')

    # -- publishing ---------------------------------------------------------------------------
    @staticmethod
    def _topic(car: str, topic: str) -> str:
        """``topic`` of vehicle ``car``: the graph's name for the one ego, ``car1/ego/pose``
        (relative, in the simulator's namespace) in a platoon."""
        return car + topic if car else topic

    def _platoon_check(self):
        """The writer check of a platoon's commands: car i's from ``/car<i>/<writer>`` (the
        writers ``trusted_writers`` names for the command topic, in that car's namespace)."""
        from acc_common.trust import writers_of
        from acc_common.trust import WriterCheck, trusted_writers
        allowed = trusted_writers(self._trusted_text, [topics.TORQUE_CMD])
        if allowed is None:
            table = None
        else:
            table = {self._topic(car, topics.TORQUE_CMD):
                     self._car_writers(car, allowed[topics.TORQUE_CMD]) for car in self.vehicles}
        return WriterCheck(table, lambda t: writers_of(self, t), self.get_namespace())

    def _make_publishers(self) -> None:
        q = topics.SAMPLE_QOS
        self._clock_pub = self.counted_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        #: per vehicle: the state, the truth, and the derived topics by name
        self._pubs = []
        for car in self.vehicles:
            self._pubs.append((
                self.counted_publisher(Float64MultiArray, self._topic(car, topics.VEHICLE_STATE),
                                       q),
                self.counted_publisher(Float64MultiArray, self._topic(car, topics.TRUTH), q),
                tuple((topic, self.counted_publisher(DERIVED_TYPES[topic],
                                                     self._topic(car, topic), q))
                      for topic in topics.DERIVED)))
        self._state_out = LabelledOutput(STATE_FIELDS)  # their bytes
        self._truth_out = LabelledOutput(TRUTH_FIELDS)
        self._derived = SerializedDerived()  # their bytes, as the recorder rebuilds them
        self._own_publishers = {pub.topic_name: pub for pub in (
            self._clock_pub, *(pub for state, truth, derived in self._pubs
                               for pub in (state, truth, *(p for _, p in derived))))}
        self._clock_msg = ClockMsg()

    def _publish_state(self) -> int:
        obs = self.world.observe()
        meas = self.world.measure()  # what the sensors report (the truth goes on TRUTH)
        ns = obs.stamp_ns
        sc = self.scenario
        collided = any_of(self.world.collided)  # a platoon's first contact ends it too
        k = self.stats['samples_published']
        if k % self.clock_period == 0 or collided or self.world.finished:
            set_time(self._clock_msg.clock, ns)
            self._clock_pub.publish(self._clock_msg)
        platoon = self.vehicles != ['']
        pick = _member if platoon else _whole
        for i, (state_pub, truth_pub, derived) in enumerate(self._pubs):
            values = (float(pick(meas.x_lead, i)), float(pick(meas.v_lead, i)),
                      float(pick(meas.x_ego, i)), float(pick(meas.v_ego, i)),
                      float(pick(meas.accel_ego, i)),
                      float(pitch_from_grade(pick(obs.grade_rad, i))),
                      float(pick(obs.gear, i)), float(pick(obs.torque_applied, i)),
                      float(pick(meas.friction, i)), float(pick(obs.torque_accepted, i)))
            state_pub.publish(self._state_out.pack(ns, values))
            truth_pub.publish(self._truth_out.pack(ns, {
                'gain_true': pick(obs.gain, i), 'grade_rad': pick(obs.grade_rad, i),
                'lead_accel_mps2': pick(obs.lead_accel, i), 'a0_mps2': pick(sc.a0_mps2, i),
                'a1_per_s': pick(obs.a1_per_s, i), 'a2_per_m': pick(obs.a2_per_m, i),
                'torque_applied_nm': pick(obs.torque_applied, i), 'mass_kg': pick(obs.mass_kg, i),
                'gear': pick(obs.gear, i), 'gap_m': pick(obs.gap_m, i),
                'collision_speed_mps': pick(obs.collision_speed_mps, i),
                'road_friction': pick(obs.friction, i),
                'friction_used': pick(obs.friction_used, i)}))
            # the standard topics, for whoever listens (1 us a topic to ask DDS)
            for topic, pub in derived:
                if pub.get_subscription_count():
                    pub.publish(self._derived.of(topic, ns, values))
        self.latency.published(ns, time.perf_counter_ns())
        self.stats['samples_published'] += 1
        if self.collision is None and collided:
            self._collided(obs)
        self.diagnostics.tick(ns)
        return ns

    # -- start --------------------------------------------------------------------------------
    def _subscriber_count(self, topic: str) -> int:
        """Matched readers for the sim's own topics (what DDS has connected), graph counts
        for the others."""
        own = self._own_publishers.get(topic)
        return own.get_subscription_count() if own is not None else self.count_subscribers(topic)

    def _matched_cb(self, car: str):
        return lambda msg, writer: self._on_matched(msg, writer, car)

    def _on_matched(self, msg, writer: str, car: str = '') -> None:
        """A node's report of its writers' matched readers, taken from that node only; in a
        platoon its name is ``car<i>/<node>`` (``start_matched_nodes`` names them so)."""
        try:
            node, counts = matched_report(msg)
        except ValueError as err:
            self.get_logger().error(f'malformed report on {topics.WRITERS_MATCHED}: {err}',
                                    throttle_duration_sec=1.0)
            return
        name = f'{car}/{node}' if car else node
        if not is_own(writer, name, self.get_namespace()):
            self._foreign_report(topics.WRITERS_MATCHED, f'{writer} (a report for {name})')
            return
        self._matched[name] = counts

    def _foreign_report(self, topic: str, writer: str, msg=None) -> None:
        """A matched-readers report not written by the node it is about: never taken."""
        self._refuse('foreign_reports', topic, f'report from {writer}, not the node it is about')

    def _unmatched_writers(self) -> list[str]:
        """What keeps ``start_matched_nodes`` from being connected, as readable reasons."""
        out = []
        for node in self._matched_nodes:
            counts = self._matched.get(node)
            if counts is None:
                out.append(f'no report from {node} on {topics.WRITERS_MATCHED}')
                continue
            out += [f"{node}'s writer on {t} has {n}/{self._start_subs[t]} readers matched"
                    for t, n in counts.items() if n < self._start_subs.get(t, 0)]
        return out

    def _graph_ready(self) -> bool:
        return (all(self._subscriber_count(t) >= n for t, n in self._start_subs.items())
                and all(self.count_publishers(t) >= n for t, n in self._start_pubs.items())
                and all(t in self._ready_seen for t in self._ready_topics)
                and not self._unmatched_writers())

    def _try_start(self, now: float) -> None:
        state = self.start_gate.update(now, self._graph_ready())
        if state is Start.TIMEOUT:
            missing = [f'{t} has {self._subscriber_count(t)}/{n} subscribers'
                       for t, n in self._start_subs.items() if self._subscriber_count(t) < n]
            missing += [f'no ready message on {t}' for t in self._ready_topics
                        if t not in self._ready_seen]
            missing += [f'{t} has {self.count_publishers(t)}/{n} publishers'
                        for t, n in self._start_pubs.items() if self.count_publishers(t) < n]
            missing += self._unmatched_writers()
            self._fail(f'graph not connected after {self.start_timeout_s} s: '
                       + '; '.join(missing), ending.START_FAILED)
        if state is not Start.START:
            return
        self.get_logger().info(f'graph connected; driving {self.scenario.name!r}')
        self._t_start = time.monotonic()
        if self.mode == 'lockstep':
            self._await(self._publish_state())
        else:
            self._publish_state()
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._step_timer = self.create_timer(self.scenario.dt_s / self.real_time_factor,
                                                 self._realtime_step, clock=steady)

    # -- lockstep -----------------------------------------------------------------------------
    def _await(self, ns: int) -> None:
        self.gate.await_sample(ns)
        self._wait_since = time.monotonic()

    def _command_cb(self, vehicle: int):
        return lambda data: self._on_command(data, vehicle)

    def _on_command(self, data: bytes, vehicle: int = 0) -> None:
        """A command's bytes (``WrenchStamped``, acc_common.wire): what is not one is
        never applied (counted ``malformed_commands``)."""
        try:
            ns, numbers = self._command.decode(data)
        except MalformedMessage as err:
            self.stats['malformed_commands'] += 1
            self.get_logger().error(f'malformed torque command ({err}): ignored',
                                    throttle_duration_sec=1.0)
            return
        torque = numbers[TORQUE_Y]
        gate = self.gate
        taken = gate.taken(vehicle, ns)
        verdict = gate.offer(vehicle, ns, torque)  # every copy judged (vehicle_sim.lockstep)
        if verdict is Offer.CONFLICT:
            self.get_logger().error(
                f'two commands for {ns * 1e-9:.3f} s: {taken!r} applied, {torque!r} N m '
                'refused [conflict]', throttle_duration_sec=1.0)
        elif verdict is Offer.FUTURE:
            self.get_logger().error(f'command stamped {ns * 1e-9:.3f} s, before that sample was '
                                    f'published ({(gate.awaiting_ns or 0) * 1e-9:.3f} s '
                                    'awaited): refused [future]', throttle_duration_sec=1.0)
        elif verdict is Offer.STALE:
            car = f' of {self.vehicles[vehicle]}' if self.vehicles[vehicle] else ''
            self.get_logger().warning(f'command{car} stamped {ns * 1e-9:.3f} s ignored: waiting '
                                      f'for {(gate.awaiting_ns or 0) * 1e-9:.3f} s',
                                      throttle_duration_sec=1.0)
        elif verdict is Offer.TAKEN:
            self.latency.answered(ns, time.perf_counter_ns())
            if not math.isfinite(torque):
                self.get_logger().error(f'non-finite torque command at {ns * 1e-9:.3f} s: '
                                        'applying no propulsion', throttle_duration_sec=1.0)
            if not gate.realtime and gate.ready:
                self._maybe_step()

    def _foreign(self, topic: str, writer: str, msg=None) -> None:
        """A command from a writer the simulator does not trust: never applied."""
        if (self._refuse('foreign_commands', topic,
                         f'command from {writer}, which is not a trusted writer')
                and self.start_gate.started):
            self.diagnostics.publish(self.world.observe().stamp_ns)

    def _refuse(self, stat: str, topic: str, what: str) -> bool:
        """Count an input from an untrusted writer under ``stat``; log the first of each kind
        (True then)."""
        self.stats[stat] += 1
        if what in self._foreign_seen:
            return False
        self._foreign_seen.add(what)
        self.get_logger().error(f'{topic}: {what}: ignored (and every further one)')
        return True

    def _applied(self) -> Any:
        """The commands to apply: a number for the one ego, an array for a platoon."""
        torque = self.gate.torque
        return np.array(torque) if self.vehicles != [''] else torque[0]

    def _car_topic(self, topic: str) -> tuple[str, str]:
        """``('car1', '/rls/estimate')`` of ``/car1/rls/estimate`` in a platoon; ``('',
        topic)`` otherwise."""
        for car in self.vehicles:
            if car and topic.startswith(f'/{car}/'):
                return car, topic[len(car) + 1:]
        return '', topic

    def _car_writers(self, car: str, names) -> list[str]:
        """The writers ``names`` (as trusted_writers gives them) of vehicle ``car``: a relative
        name is that car's node (``/car1/rls_monitor``), a fully qualified one itself."""
        ns = self.get_namespace().rstrip('/')
        return [n if n.startswith('/') or not car else f'{ns}/{car}/{n}' for n in names]

    def _sync_check(self, names: list[str]):
        """The writer check of the sync topics (given as ``names``; resolved in
        ``_sync_topics``): each from the node the graph has write it (acc_common.trust, with
        the overrides of ``trusted_writers``), a platoon car's from that car's node; a topic
        the graph does not know is taken from any writer."""
        from acc_common.trust import writers_of
        from acc_common.trust import WriterCheck, trusted_writers
        table: dict[str, list[str]] = {}
        for name, resolved in zip(names, self._sync_topics):
            car, base = self._car_topic(name)
            allowed = trusted_writers(self._trusted_text, [base])
            if allowed is None:  # "*": every writer
                return WriterCheck(None, lambda t: writers_of(self, t), self.get_namespace())
            if base in allowed:
                table[resolved] = self._car_writers(car, allowed[base])
        return WriterCheck(table, lambda t: writers_of(self, t), self.get_namespace())

    def _foreign_sync(self, topic: str, writer: str, msg=None) -> None:
        """A sync message from a writer the simulator does not trust: it never moves the
        drive on."""
        self._refuse('foreign_sync', topic,
                     f'message from {writer}, which is not a trusted writer')

    def _sync_cb(self, topic: str, reader):
        def receive(data: bytes) -> None:
            try:
                stamp = reader.decode(data)[0]
            except MalformedMessage as err:
                self.stats['malformed_sync'] += 1
                self.get_logger().error(f'{topic}: malformed message ({err}): ignored',
                                        throttle_duration_sec=1.0)
                return
            self._ready_seen.add(topic)
            self.gate.sync(topic, stamp)
            if self.gate.ready:
                self._maybe_step()
        return receive

    def _maybe_step(self) -> None:
        over = self.world.finished or self.collision is not None  # a platoon: the first contact
        step = self.gate.next_step(over, self._holding is not None)
        if step is Step.FINISH:
            self._finish()
        elif step is Step.HOLD:
            ns = self.gate.awaiting_ns or 0
            self.get_logger().info(f'holding at t={ns * 1e-9:.3f} s for {self.hold_s} s of '
                                   'wall time (hold_at_s)')
            self._holding = self.create_timer(self.hold_s, self._end_hold,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        elif step is Step.STEP:
            self.world.advance(self._applied())
            self.stats['commands_applied'] += 1
            self._await(self._publish_state())

    def _end_hold(self) -> None:
        timer, self._holding = self._holding, None
        if timer is not None:
            timer.cancel()
            self.destroy_timer(timer)
        self._wait_since = time.monotonic()  # the command wait starts again after the hold
        self._maybe_step()

    # -- real time ----------------------------------------------------------------------------
    def _realtime_step(self) -> None:
        if self.world.finished:
            self._finish()
            return
        if self.gate.last_ns != self.world.observe().stamp_ns:
            self.stats['late_commands'] += 1  # the last command is held (zero-order hold)
            self._late_run += 1
            self.stats['longest_stall_s'] = max(self.stats['longest_stall_s'],
                                                self._late_run * self.scenario.dt_s)
            self.stats['longest_stall_wall_s'] = (self.stats['longest_stall_s']
                                                  / self.real_time_factor)
        else:
            self._late_run = 0
        self.world.advance(self._applied())
        self.stats['commands_applied'] += 1
        self._publish_state()

    # -- supervision --------------------------------------------------------------------------
    def _watchdog(self) -> None:
        if self.done.done():
            return
        now = time.monotonic()
        if not self.start_gate.started:
            self._try_start(now)
            return
        if self.mode != 'lockstep' or now - self._wait_since < self.command_timeout_s:
            return
        ns = self.gate.awaiting_ns or 0
        if not self.gate.ready:
            missing = [car for i, car in enumerate(self.vehicles)
                       if i not in self.gate.commands_in]
            whose = f' from {", ".join(missing)}' if missing != [''] else ''
            self._fail(f'no torque command{whose} for t={ns * 1e-9:.3f} s within '
                       f'{self.command_timeout_s} s (is adaptive_inner running?)')
        else:
            late = {t: s * 1e-9 for t, s in self.gate.sync_latest.items()}
            self._fail(f'sync topics lag at t={ns * 1e-9:.3f} s for {self.command_timeout_s} s: '
                       f'latest stamps {late}')

    def _collided(self, obs) -> None:
        """Contact with the lead: the drive ends at this sample (once its command is in and
        the out-of-loop consumers have it), reported at once."""
        speed = np.ravel(obs.collision_speed_mps)
        first = int(np.flatnonzero(np.isfinite(speed))[0])
        self.collision = {'t_s': float(obs.t), 'relative_speed_mps': float(speed[first])}
        who = ''
        if self.vehicles != ['']:
            self.collision['vehicle'] = self.vehicles[first]
            who = f'{self.vehicles[first]}: '
        self.exit_code = EXIT_COLLISION
        self.get_logger().error(
            f'{who}COLLISION at t = {obs.t:.2f} s, relative speed '
            f'{float(speed[first]):.2f} m/s: the drive ends here')
        self.diagnostics.publish(obs.stamp_ns)

    def report_extra(self) -> dict:
        """The JSON report: how the drive ended (collision, error) besides the counts."""
        if not hasattr(self, 'stats'):  # refused its configuration while being built
            return super().report_extra()
        return {**super().report_extra(), 'stats': dict(self.stats),
                'faults': {'foreign_writer': sum(self.stats[k] for k in FOREIGN),
                           'conflict': self.stats['conflicting_commands'],
                           'future': self.stats['future_commands'],
                           'malformed': (self.stats['malformed_commands']
                                         + self.stats['malformed_sync'])},
                'collision': self.collision, 'error': self.error,
                'wall_time_s': self.wall_time_s, 'ended': self.ended}

    def _fail(self, reason: str, ended: str = ending.FAILED) -> None:
        self.error = reason
        self.ended = ended
        self.exit_code = ending.EXIT_CODES[ended]
        self.get_logger().error(f'drive failed: {reason}')
        self._end()

    def _finish(self) -> None:
        wall = time.monotonic() - self._t_start
        sim = self.world.t
        self.get_logger().info(
            f'drive {self.scenario.name!r} '
            f'{"ended by a collision" if self.collision else "complete"}: '
            f'{self.stats["samples_published"]} samples, '
            f'{sim:.2f} s sim in {wall:.3f} s wall ({sim / wall:.1f}x real time); '
            f'{self.stats}')
        self.wall_time_s = wall
        self.ended = ending.COLLISION if self.collision else ending.COMPLETE
        self._end()

    def _end(self) -> None:
        if self._step_timer is not None:
            self._step_timer.cancel()
        self.stats.update(self.latency.figures())  # in the last status and the report
        ns = self.world.observe().stamp_ns
        self.diagnostics.publish(ns)
        if not self.done.done():
            self.done.set_result(self.exit_code)

    def _report(self):
        level, message, values = self._status()
        if self.ended is not None:  # the last status: nodes started by hand end with the drive
            values = {**values, 'ended': self.ended}
        return level, message, values

    def _status(self):
        if self.error:
            return ERROR, self.error, dict(self.stats)
        if self.collision is not None:
            c = self.collision
            return ERROR, (f'COLLISION at t = {c["t_s"]:.2f} s, relative speed '
                           f'{c["relative_speed_mps"]:.2f} m/s'), {
                **self.stats, 'collision_t_s': f'{c["t_s"]:.3f}',
                'collision_relative_speed_mps': f'{c["relative_speed_mps"]:.3f}'}
        foreign = [self.stats[k] for k in FOREIGN]
        if self.stats['conflicting_commands'] or self.stats['future_commands']:
            return ERROR, (f'{self.stats["conflicting_commands"]} conflicting and '
                           f'{self.stats["future_commands"]} future commands refused'), {
                **self.stats, 't_s': f'{self.world.t:.3f}'}
        if any(foreign):
            text = '{} commands, {} sync messages and {} reports from untrusted writers ignored'
            return ERROR, text.format(*foreign), {**self.stats, 't_s': f'{self.world.t:.3f}'}
        faults = self.stats['late_commands'] + self.stats['stale_commands'] + self.stats[
            'nonfinite_commands']
        return (WARN if faults else OK), ('command faults' if faults else 'nominal'), {
            **self.stats, 't_s': f'{self.world.t:.3f}'}


def main(args=None) -> int:
    return run_node(VehicleSimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
