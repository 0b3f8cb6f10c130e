"""ROS node of the safety supervisor: the last stage of the command path (lesson section 6.2).

``adaptive_inner -> /powertrain/torque_request -> safety_supervisor -> /powertrain/torque_cmd ->
vehicle_sim``.  The supervisor has its own input of the vehicle, /vehicle_sim/state from the
simulator (lead and ego position and speed, the measured acceleration, the pitch of the road,
the gear), and trusts nothing of the adaptive loop but the number it requests.  For each sample it
decides, with :class:`~safety_supervisor.supervisor.Supervisor`, the torque that reaches the
vehicle, and publishes it stamped like the sample.

Watchdog (wall clock, so it holds in lockstep and in real time alike): when the state of a sample
is in but the controller's request is not within the wait (``watchdog_timeout_s``, or the longer
``request_wait_s``) of the first unanswered state, the sample is answered without it (the last
command held, then the controlled deceleration of FALLBACK).  In lockstep the simulator does not
advance while the supervisor waits, so the fallback still comes at the first sample without a
command whatever the wait; a longer wait there only keeps a loaded machine from a FALLBACK the
controller did not earn (acc-run waits 2 s in lockstep).  While the controller is silent every
later sample is answered at once; a request that arrives late marks it alive again, and the
supervisor waits for it from the next sample on.  In real time a sample still waiting when the
next one comes is answered then, holding the last command, so that every sample has its command.
A sample whose own input (the state) does not come within the same wait of its request is
answered as a FAULT.

Every mode transition is logged once, published on /diagnostics at once (and recorded), and
counted; /safety_supervisor/state carries the decision of every sample.
"""

from __future__ import annotations

import math
from typing import Any
import time

from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.conversions import FieldPicker, header_ns
from acc_common.joiner import same_copy
from acc_common.wire import LabelledInput, LabelledOutput, WrenchOutput
from acc_common.counting import CountedNode
from acc_common.node_tools import ERROR, OK, WARN, DiagnosticsTimer, GuardedInputs
from acc_common.params import ConfigParameters, declare_plain
from acc_common.runtime import run_node
from safety_supervisor.supervisor import Mode, Supervisor, SupervisorConfig


#: Answered requests kept to judge later copies of them (samples).
ANSWERED_KEPT = 64

#: Fields of /safety_supervisor/state after stamp_s.
STATE_FIELDS = LABELLED_FIELDS[topics.SUPERVISOR_STATE]

_LEVEL = {Mode.NOMINAL: OK, Mode.OVERRIDE: WARN, Mode.FAULT: ERROR, Mode.FALLBACK: ERROR,
          Mode.PARTIAL: WARN}


class SafetySupervisorNode(CountedNode):
    """Independent supervisor between the adaptive inner loop and the vehicle."""

    INPUTS = (topics.VEHICLE_STATE, topics.TORQUE_REQUEST)
    OUTPUTS = (topics.TORQUE_CMD, topics.SUPERVISOR_STATE)

    def __init__(self, **kwargs) -> None:
        super().__init__('safety_supervisor', **kwargs)
        self.params = ConfigParameters(self, SupervisorConfig, self._on_config)
        self.vehicle_length_m = declare_plain(
            self, 'vehicle_length_m', 4.8, 'Lead-vehicle length L in the gap s = x_L - x - L '
            '(the supervisor\'s own calibration) [m]', 0.0, 30.0)
        self._request_wait_s = declare_plain(
            self, 'request_wait_s', 0.0, 'Wall time to wait for the request (and the inputs) of '
            'a sample before answering without them, at least watchdog_timeout_s; longer only '
            'in lockstep, where the simulator waits too (0 = watchdog_timeout_s) [s]', 0.0, 60.0)
        diag_period = declare_plain(self, 'diagnostics_period_s', 1.0,
                                    'Sim-time period of /diagnostics reports (transitions are '
                                    'reported at once); 0 = only transitions [s]', 0.0, 3600.0)
        self.core = Supervisor(self.params.config)
        cfg = self.params.config
        self._cmd_out, self._state_out = WrenchOutput(), LabelledOutput(STATE_FIELDS)  # bytes
        self._cmd_pub = self.counted_publisher(WrenchStamped, topics.TORQUE_CMD,
                                              topics.SAMPLE_QOS)
        self._state_pub = self.counted_publisher(Float64MultiArray, topics.SUPERVISOR_STATE,
                                                topics.SAMPLE_QOS)
        state = LabelledInput(LABELLED_FIELDS[topics.VEHICLE_STATE])  # read from its bytes
        self.inputs = GuardedInputs(
            self, [(topics.VEHICLE_STATE, Float64MultiArray, state)],
            self._on_state, self._on_state_missing, topics.SAMPLE_QOS, self.wait_s,
            on_restart=self._restart)
        self._state = FieldPicker(('lead_x_m', 'lead_v_mps', 'ego_x_m', 'ego_v_mps',
                                   'ego_a_mps2', 'pitch_rad', 'gear', 'road_friction'),
                                  state.fields)
        self._request_sub = self.create_trusted_subscription(
            WrenchStamped, topics.TORQUE_REQUEST, self._on_request, topics.SAMPLE_QOS,
            self.inputs.foreign)
        #: the requests waiting for their sample: stamp -> (torque, wall time it came)
        self._requests: dict[int, tuple[float, float]] = {}
        #: the requests of the last samples answered (stamp -> torque), to judge later copies
        self._answered: dict[int, float] = {}
        self._conflicted: set[int] = set()  # pending stamps with two different requests
        #: (ns, gap, v, v_lead, gear, accel, grade, friction) waiting for its decision
        self._pending: tuple | None = None
        self._waiting_since: float | None = None  # wall time of the first unanswered state
        self._last_answered_ns = -1
        self._last_request_wall: float | None = None
        self._last_ns: int | None = None
        self._controller_silent = False
        self.decision: Any = None  # the last TorqueDecision
        self.stats = {'samples': 0, 'transitions': 0, 'late_requests': 0,
                      'missing_requests': 0, 'nonfinite_requests': 0, 'warnings': 0}
        self._warning = False
        self.time_in_mode_s = {mode.name: 0.0 for mode in Mode}
        self.transitions: list[tuple[float, str, str, str]] = []  # (t, from, to, reason)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(max(0.005, cfg.watchdog_timeout_s / 4), self._watchdog,
                                        clock=steady)
        self.diagnostics = DiagnosticsTimer(self, diag_period, self._report)
        self.get_logger().info(
            f'safety supervisor ready: s_safe = {cfg.standstill_gap_m} m + '
            f'{cfg.time_headway_s} s v + stopping distance after {cfg.reaction_time_s} s at '
            f'the achievable deceleration (<= {cfg.brake_decel_mps2} m/s^2, full braking '
            f'{cfg.torque_min_nm} N m for up to {cfg.mass_ratio_max}x the unladen mass), release '
            f'+{cfg.release_margin_m} m for {cfg.release_time_s} s; limits a in '
            f'[-{cfg.decel_max_mps2}, {cfg.accel_max_mps2}] m/s^2, jerk {cfg.jerk_max_mps3} '
            f'm/s^3; watchdog {cfg.watchdog_timeout_s} s (waits {self.wait_s} s for a sample); '
            f'gains {list(cfg.gear_gains_nominal)}')

    @property
    def wait_s(self) -> float:
        """Wall time a sample waits for its request and inputs."""
        return max(self._request_wait_s, self.core.cfg.watchdog_timeout_s)

    def _on_config(self, cfg: SupervisorConfig) -> None:
        self.core.cfg = cfg
        self.inputs.timeout_s = self.wait_s

    # -- inputs -------------------------------------------------------------------------------
    def _on_state(self, ns: int, parts: dict) -> None:
        x_lead, v_lead, x_ego, v, accel, pitch, gear, friction = self._state(
            parts[topics.VEHICLE_STATE])
        grade = -pitch  # REP 103: uphill is negative pitch
        waiting_since = self._waiting_since
        if self._pending is not None:  # real time: a newer sample before the request came
            self._decide(None)           # answer the old one (hold), so none goes unanswered
        self._pending = (ns, x_lead - x_ego - self.vehicle_length_m, v, v_lead, gear, accel,
                         grade, friction)
        self._waiting_since = waiting_since or time.monotonic()
        self._try_answer()

    def _on_state_missing(self, ns: int, parts: dict) -> None:
        """A sample whose own inputs never completed: answer it as a fault (invalid input)."""
        if ns <= self._last_answered_ns:
            return
        self._pending = (ns, *(math.nan,) * 7)
        request = self._requests.pop(ns, None)
        self._decide(None if request is None else request[0])

    def _restart(self) -> None:
        """A new drive (the simulator back at t = 0): the supervisor starts afresh (once, whether
        the new drive's first state or its first request comes first)."""
        if self._last_answered_ns < 0 and self._last_ns is None:
            return
        self.core.reset()
        self._pending = None
        self._requests.clear()
        self._answered.clear()
        self._conflicted.clear()
        self._waiting_since = None
        self._last_answered_ns = -1
        self._last_ns = None
        self._controller_silent = False

    def _on_request(self, msg: WrenchStamped) -> None:
        ns = header_ns(msg)
        torque = msg.wrench.torque.y
        if ns == 0 and self._last_answered_ns > 0:  # a new drive's first request
            self.get_logger().warning('request at t = 0 after a drive: a new drive, state reset')
            self._restart()
        now = self._last_request_wall = time.monotonic()
        # every copy of a request is judged (no first-copy-wins): the same values again is a
        # duplicate, other values for a stamp already in are a conflict, which the sample
        # answers with no request at all (the last command held: neither copy is believed)
        known = (self._requests[ns][0] if ns in self._requests
                 else self._answered.get(ns))
        if known is not None:
            if same_copy(known, torque):
                self.inputs.fault('duplicate', f'request for {ns * 1e-9:.3f} s again')
            else:
                self.inputs.faults['conflict'] += 1
                self.get_logger().error(
                    f'two requests for {ns * 1e-9:.3f} s: {known!r} and {torque!r} N m '
                    '[conflict]: neither is taken', throttle_duration_sec=1.0)
                if ns in self._requests:
                    self._requests[ns] = (math.nan, self._requests[ns][1])
                    self._conflicted.add(ns)
            return
        if ns <= self._last_answered_ns:
            self.stats['late_requests'] += 1
            self.get_logger().warning(
                f'request for {ns * 1e-9:.3f} s came after that sample was answered without it '
                '(controller late); waiting for the controller again', throttle_duration_sec=1.0)
            self._controller_silent = False
            return
        if not math.isfinite(torque):
            self.stats['nonfinite_requests'] += 1
        self._requests[ns] = (torque, now)
        self._try_answer()

    def _remember(self, ns: int, torque: float) -> None:
        self._answered[ns] = torque
        while len(self._answered) > ANSWERED_KEPT:
            del self._answered[next(iter(self._answered))]

    def _try_answer(self) -> None:
        if self._pending is None:
            return
        ns = self._pending[0]
        for old in [k for k in self._requests if k < ns]:  # superseded (real time) or stale
            del self._requests[old]
        if ns in self._requests:
            torque = self._requests.pop(ns)[0]
            self._remember(ns, torque)
            self._decide(None if ns in self._conflicted else torque)
            self._conflicted.discard(ns)
        elif self._controller_silent:
            self._decide(None)

    def _watchdog(self) -> None:
        now = time.monotonic()
        if self._pending is None:
            self._requests_without_state(now)
            return
        if self._waiting_since is not None and now - self._waiting_since > self.wait_s:
            self._decide(None)

    def _requests_without_state(self, now: float) -> None:
        """A request whose sample's state never came (the one message of the sample lost):
        answered as a FAULT after the wait, as a sample whose inputs stay incomplete is, so no
        sample goes without a command."""
        overdue = sorted(k for k, (_, came) in self._requests.items()
                         if now - came > self.wait_s and k > self._last_answered_ns)
        for ns in overdue:
            self.inputs.fault('missing', f'sample at {ns * 1e-9:.3f} s: its request came, its '
                              f'state not within {self.wait_s} s; answered as a fault')
            self._on_state_missing(ns, {})

    # -- decision -----------------------------------------------------------------------------
    def _decide(self, request: float | None) -> None:
        if self._pending is None:  # nothing waits for a decision
            return
        ns, gap_m, v, v_lead, gear, accel, grade, friction = self._pending
        self._pending = None
        now = time.monotonic()
        dt = (ns - self._last_ns) * 1e-9 if self._last_ns is not None else 0.0
        self._last_ns = ns
        age = 0.0
        if request is None:
            self.stats['missing_requests'] += 1
            age = now - (self._waiting_since or now)
            if age > self.wait_s:
                self._controller_silent = True
            if self._controller_silent:
                age = now - self._last_request_wall if self._last_request_wall else math.inf
        self._waiting_since = None
        previous = self.core.mode
        d = self.core.command(dt, gap_m, v, v_lead, request, age, gear, accel, grade, friction)
        self.decision = d
        self._last_answered_ns = ns
        self.stats['samples'] += 1
        self.time_in_mode_s[previous.name] += dt
        self._cmd_pub.publish(self._cmd_out.pack(ns, d.torque_nm))
        self._state_pub.publish(self._state_out.pack(ns, {
            'mode': d.mode, 'torque_request_nm': math.nan if request is None else request,
            'torque_nm': d.torque_nm, 'accel_cmd_mps2': d.accel_cmd_mps2, 'gap_m': gap_m,
            'safe_gap_m': d.safe_gap_m, 'ttc_s': d.ttc_s, 'command_age_s': age, 'gear': gear,
            'transition': d.transition, 'brake_decel_mps2': d.brake_decel_mps2,
            'loop_correction_mps2': d.loop_correction_mps2, 'accel_meas_mps2': accel,
            'grade_rad': grade, 'friction': d.friction, 'warning': d.warning,
            'takeover': d.takeover, 'required_decel_mps2': d.required_decel_mps2,
            'lead_speed_track_mps': d.lead_speed_mps, 'lead_accel_track_mps2': d.lead_accel_mps2,
            'releasing': d.releasing}))
        if d.warning != self._warning:  # the forward-collision warning: logged and on /diagnostics
            self._warning_changed(ns, d)
        if d.transition:
            self._transition(ns, previous, d.mode, d.reason)
        self.diagnostics.tick(ns)

    def _warning_changed(self, ns: int, d) -> None:
        self._warning = bool(d.warning)
        if self._warning:
            self.stats['warnings'] += 1
            self.get_logger().warning(
                f'FORWARD-COLLISION WARNING at {ns * 1e-9:.3f} s: {d.required_decel_mps2:.2f} '
                'm/s^2 needed to stay behind the lead' + (
                    '; TAKE-OVER REQUEST: beyond the ACC\'s authority' if d.takeover else ''))
        else:
            self.get_logger().info(f'forward-collision warning off at {ns * 1e-9:.3f} s')
        self.diagnostics.publish(ns)

    def _transition(self, ns: int, old: Mode, new: Mode, reason: str) -> None:
        self.stats['transitions'] += 1
        self.transitions.append((ns * 1e-9, old.name, new.name, reason))
        text = f'{old.name} -> {new.name} at {ns * 1e-9:.3f} s: {reason}'
        # one severity per call site (rclpy): nominal is info, everything else a warning
        if new == Mode.NOMINAL:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.diagnostics.publish(ns)

    def report_extra(self) -> dict:
        """The JSON report: input faults, every transition and the time spent in each mode."""
        return {**super().report_extra(), 'stats': dict(self.stats),
                'transitions': [{'t_s': t, 'from': a, 'to': b, 'reason': r}
                                for t, a, b, r in self.transitions],
                'time_in_mode_s': dict(self.time_in_mode_s)}

    def _report(self):
        d = self.decision
        mode = self.core.mode
        message = d.reason if d is not None else 'waiting for the first sample'
        if d is not None and d.warning:
            message = 'FORWARD-COLLISION WARNING' + (', TAKE-OVER REQUEST' if d.takeover
                                                     else '') + f'; {message}'
        values = {'mode': mode.name, **self.stats,
                  **{f'time_{k.lower()}_s': f'{v:.2f}' for k, v in self.time_in_mode_s.items()}}
        if d is not None:
            values.update(torque_nm=f'{d.torque_nm:.1f}', safe_gap_m=f'{d.safe_gap_m:.2f}',
                          ttc_s=f'{d.ttc_s:.2f}')
        level = _LEVEL[mode]
        if d is not None and d.warning and level == OK:
            level = WARN
        return level, f'{mode.name}: {message}', values


def main(args=None) -> int:
    return run_node(SafetySupervisorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
