"""ROS node of the CTH outer loop: lead and ego state in (/vehicle_sim/state), acceleration
reference out.

One message per sample, /acc_outer/state: the reference ``a_ref_mps2`` (what adaptive_inner
reads) with how it came about.  The standard ``AccelStamped`` on /acc/accel_ref is derived from
it (acc_common.derived): published while it has a subscriber, rebuilt by the recorder.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import AccelStamped
from std_msgs.msg import Float64MultiArray
from acc_common.counting import CountedNode

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.plausible import implausible
from acc_common.conversions import FieldPicker, all_finite
from acc_common.wire import LabelledInput, LabelledOutput
from acc_common.derived import SerializedDerived
from acc_common.node_tools import DiagnosticsTimer, GuardedInputs, fault_level
from acc_common.params import ConfigParameters, declare_plain
from acc_common.runtime import run_node
from acc_outer.policy import OuterConfig, OuterLoop, gap
from acc_outer.string_stability import describe as describe_string_stability

#: Fields of /acc_outer/state after stamp_s.
STATE_FIELDS = LABELLED_FIELDS[topics.OUTER_STATE]


class AccOuterNode(CountedNode):
    """Constant-time-headway policy on each sample of lead and ego state."""

    INPUTS = (topics.VEHICLE_STATE,)
    #: the state every sample; /acc/accel_ref derived from it, on demand (see above)
    OUTPUTS = (topics.OUTER_STATE, topics.ACCEL_REF)

    def __init__(self, **kwargs) -> None:
        super().__init__('acc_outer', **kwargs)
        self.params = ConfigParameters(self, OuterConfig)
        timeout = declare_plain(self, 'input_timeout_s', 2.0,
                                'Wall time a partial sample may wait for its other inputs '
                                'before it is answered with the safe output; 0 = wait forever '
                                '[s]', 0.0, 3600.0)
        diag_period = declare_plain(self, 'diagnostics_period_s', 1.0,
                                    'Sim-time period of /diagnostics reports; 0 = off [s]',
                                    0.0, 3600.0)
        self._last_a_ref = 0.0
        self._loop = OuterLoop(self.params.config)  # its own track of the lead
        self._last_ns: int | None = None
        stable, line = describe_string_stability(self.params.config)
        (self.get_logger().info if stable else self.get_logger().warning)(line)
        self._state_pub = self.counted_publisher(Float64MultiArray, topics.OUTER_STATE,
                                                topics.SAMPLE_QOS)
        self._accel_pub = self.counted_publisher(AccelStamped, topics.ACCEL_REF,
                                                topics.SAMPLE_QOS)
        self._derived = SerializedDerived()  # its bytes, as the recorder rebuilds them
        self._state_out = LabelledOutput(STATE_FIELDS)
        state = LabelledInput(LABELLED_FIELDS[topics.VEHICLE_STATE])  # read from its bytes
        self._state = FieldPicker(('lead_x_m', 'lead_v_mps', 'ego_x_m', 'ego_v_mps',
                                   'road_friction', 'pitch_rad'), state.fields)
        self.inputs = GuardedInputs(
            self, [(topics.VEHICLE_STATE, Float64MultiArray, state)],
            self._on_sample, self._on_missing, topics.SAMPLE_QOS, timeout,
            on_restart=self._restart)
        self.diagnostics = DiagnosticsTimer(self, diag_period, self._report)
        cfg = self.params.config
        self.get_logger().info(
            f'CTH outer loop ready: h={cfg.time_headway_s} s, s0={cfg.standstill_gap_m} m, '
            f'kp={cfg.kp_gap}, kd={cfg.kd_relative_speed}, kv={cfg.kp_speed}, '
            f'v_set={cfg.speed_setpoint_mps} m/s, a in [{cfg.accel_min_mps2}, '
            f'{cfg.accel_max_mps2}] m/s^2')

    def _on_sample(self, ns: int, parts: dict) -> None:
        x_lead, v_lead, x_ego, v_ego, friction, pitch = self._state(parts[topics.VEHICLE_STATE])
        if not all_finite(x_lead, v_lead, x_ego, v_ego):
            self.inputs.fault('nonfinite', f'non-finite input at {ns * 1e-9:.3f} s (x_L={x_lead},'
                              f' v_L={v_lead}, x={x_ego}, v={v_ego}); holding a_ref <= 0')
            self._publish_safe(ns)
            return
        bad = implausible(x_lead=('position_m', x_lead), v_lead=('lead_speed_mps', v_lead),
                          x_ego=('position_m', x_ego), v_ego=('speed_mps', v_ego))
        if bad:
            self.inputs.fault('implausible', f'implausible input at {ns * 1e-9:.3f} s '
                              f'({", ".join(bad)}); holding a_ref <= 0')
            self._publish_safe(ns)
            return
        cfg = self.params.config
        s = gap(x_lead, x_ego, cfg.vehicle_length_m)
        grade = -pitch if math.isfinite(pitch) else 0.0  # REP 103: uphill is negative pitch
        self._loop.cfg = cfg  # a parameter set at run time applies from this sample
        dt = 0.0 if self._last_ns is None else (ns - self._last_ns) * 1e-9
        self._last_ns = ns
        out = self._loop.update(dt, s, v_ego, v_lead, friction, grade)
        a_ref = float(out.a_ref)
        self._last_a_ref = a_ref
        self._publish(ns, {
            'gap_m': s, 'desired_gap_m': out.desired_gap, 'gap_error_m': out.gap_error,
            'relative_speed_mps': out.relative_speed, 'a_gap_mps2': out.a_gap,
            'a_speed_mps2': out.a_speed, 'a_ref_mps2': a_ref, 'mode': out.mode,
            'saturated': out.saturated, 'valid': 1.0,
            'required_decel_mps2': out.required_decel, 'takeover': out.takeover})

    def _restart(self) -> None:
        """A new drive (the simulator back at t = 0): start from rest, as at start-up."""
        self._last_a_ref = 0.0
        self._loop = OuterLoop(self.params.config)
        self._last_ns = None

    def _on_missing(self, ns: int, parts: dict) -> None:
        self._publish_safe(ns)

    def _publish_safe(self, ns: int) -> None:
        """Safe answer to a bad sample: never ask for more acceleration than before, nor > 0."""
        a_ref = min(self._last_a_ref, 0.0)
        self._last_a_ref = a_ref
        nan = math.nan
        self._publish(ns, {**dict.fromkeys(STATE_FIELDS, nan), 'a_ref_mps2': a_ref,
                                  'saturated': 0.0, 'valid': 0.0})

    def _publish(self, ns: int, state: dict) -> None:
        numbers = self._state_out.numbers(ns, state)
        self._state_pub.publish(self._state_out.layout.pack(numbers))
        if self._accel_pub.get_subscription_count():  # the standard topic, for who listens
            self._accel_pub.publish(self._derived.of(topics.ACCEL_REF, ns, numbers[1:]))
        self.diagnostics.tick(ns)

    def _report(self):
        level, message = fault_level(self.inputs.faults)
        return level, message, {**self.inputs.faults, 'last_a_ref_mps2': self._last_a_ref}


def main(args=None) -> int:
    return run_node(AccOuterNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
