"""ROS node of the adaptive inner loop: acceleration reference in, torque command out.

The command is ``geometry_msgs/WrenchStamped`` in the ego frame: ``wrench.torque.y`` is the
generalized driveline torque T [N m] about the wheel axis (+y, REP 103), positive to propel,
negative to brake; the other fields are zero.  It goes to /powertrain/torque_cmd, or with
``supervised`` to /powertrain/torque_request, which the safety supervisor passes on (or not).

Its inputs per sample: /acc_outer/state (the reference ``a_ref_mps2``, the outer loop's one
message) and /vehicle_sim/state (speed and pitch).  With
``use_powertrain_status`` the law also takes the powertrain's part of the state: the gear (for
``gear_scheduling``) and the torque the vehicle applied over the last interval, which tells the
law whether its last command was overridden (saturation gating, bumpless transfer).
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import WrenchStamped
from std_msgs.msg import Float64MultiArray
from acc_common.counting import CountedNode

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.plausible import implausible
from acc_common.conversions import FieldPicker, all_finite
from acc_common.wire import LabelledInput, LabelledOutput, WrenchOutput
from acc_common.node_tools import DiagnosticsTimer, GuardedInputs, fault_level
from acc_common.params import ConfigParameters, declare_plain
from acc_common.runtime import run_node
from adaptive_inner.law import AdaptiveConfig, AdaptiveInnerLoop

#: Fields of /adaptive_inner/state after stamp_s; theta_* is the estimate used for this torque.
STATE_FIELDS = LABELLED_FIELDS[topics.INNER_STATE]


class AdaptiveInnerNode(CountedNode):
    """Direct adaptive torque law on each sample of (a_ref, speed, pitch)."""

    INPUTS = (topics.OUTER_STATE, topics.VEHICLE_STATE)
    OUTPUTS = (topics.TORQUE_CMD, topics.INNER_STATE)

    @classmethod
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        """``(inputs, outputs)`` of the node given its ROS parameters (a graph's wiring)."""
        inputs = cls.INPUTS
        command = topics.TORQUE_REQUEST if params.get('supervised') else topics.TORQUE_CMD
        return inputs, (command, topics.INNER_STATE)

    def __init__(self, **kwargs) -> None:
        super().__init__('adaptive_inner', **kwargs)
        self.params = ConfigParameters(self, AdaptiveConfig, self._on_config)
        supervised = declare_plain(self, 'supervised', False,
                                   f'Publish the command on {topics.TORQUE_REQUEST} for the '
                                   f'safety supervisor instead of {topics.TORQUE_CMD}')
        self.use_status = declare_plain(self, 'use_powertrain_status', False,
                                        'Give the law the powertrain status of each sample '
                                        f'(gear, applied torque, from {topics.VEHICLE_STATE})')
        timeout = declare_plain(self, 'input_timeout_s', 2.0,
                                'Wall time a partial sample may wait for its other inputs '
                                'before it is answered with the safe command; 0 = wait forever '
                                '[s]', 0.0, 3600.0)
        diag_period = declare_plain(self, 'diagnostics_period_s', 1.0,
                                    'Sim-time period of /diagnostics reports; 0 = off [s]',
                                    0.0, 3600.0)
        self.loop: AdaptiveInnerLoop | None = None  # created on the first valid sample
        self._last_torque = 0.0
        self._saturated_samples = 0
        self._samples = 0
        command_topic = topics.TORQUE_REQUEST if supervised else topics.TORQUE_CMD
        self._cmd_pub = self.counted_publisher(WrenchStamped, command_topic, topics.SAMPLE_QOS)
        self._state_pub = self.counted_publisher(Float64MultiArray, topics.INNER_STATE,
                                                topics.SAMPLE_QOS)
        self._state_out, self._cmd_out = LabelledOutput(STATE_FIELDS), WrenchOutput()  # bytes
        outer = LabelledInput(LABELLED_FIELDS[topics.OUTER_STATE])  # both read from bytes
        state = LabelledInput(LABELLED_FIELDS[topics.VEHICLE_STATE])
        inputs = [(topics.OUTER_STATE, Float64MultiArray, outer),
                  (topics.VEHICLE_STATE, Float64MultiArray, state)]
        self._outer = FieldPicker(('a_ref_mps2',), outer.fields)
        self._state = FieldPicker(('ego_v_mps', 'pitch_rad', 'gear', 'torque_applied_nm',
                                   'road_friction', 'torque_accepted_nm'),
                                  state.fields)
        self.inputs = GuardedInputs(self, inputs, self._on_sample, self._on_missing,
                                    topics.SAMPLE_QOS, timeout, on_restart=self._restart)
        self.diagnostics = DiagnosticsTimer(self, diag_period, self._report)
        cfg = self.params.config
        self.get_logger().info(
            f'adaptive inner loop ready: Ts={cfg.sample_time_s} s, k_e={cfg.kv_inner}, '
            f'Gamma={list(cfg.gamma)}, theta0={list(cfg.theta_init)}, T in '
            f'[{cfg.torque_min_nm}, {cfg.torque_max_nm}] N m; command on {command_topic}')

    def _on_config(self, cfg: AdaptiveConfig) -> None:
        if self.loop is not None:
            self.loop.set_config(cfg)

    def _on_sample(self, ns: int, parts: dict) -> None:
        a_ref, = self._outer(parts[topics.OUTER_STATE])
        v, pitch, status_gear, status_applied, friction, status_accepted = self._state(
            parts[topics.VEHICLE_STATE])
        gear: float | None = status_gear if self.use_status else None  # the lesson's law: no
        applied: float | None = status_applied if self.use_status else None  # gear, no torque
        accepted: float | None = status_accepted if self.use_status else None
        if not all_finite(a_ref, v, pitch, *((gear, applied, accepted) if self.use_status
                                             else ())):
            self.inputs.fault('nonfinite', f'non-finite input at {ns * 1e-9:.3f} s (a_ref={a_ref},'
                              f' v={v}, pitch={pitch}, gear={gear}, applied={applied}); no '
                              'propulsion, adaptation frozen')
            self._publish_safe(ns)
            return
        bad = implausible(a_ref=('accel_mps2', a_ref), v=('speed_mps', v),
                          pitch=('pitch_rad', pitch),
                          **({'gear': ('gear', gear), 'applied': ('torque_nm', applied),
                              'accepted': ('torque_nm', accepted)}
                             if self.use_status else {}))
        if bad:
            self.inputs.fault('implausible', f'implausible input at {ns * 1e-9:.3f} s '
                              f'({", ".join(bad)}); no propulsion, adaptation frozen')
            self._publish_safe(ns)
            return
        if self.loop is None:
            self.loop = AdaptiveInnerLoop(self.params.config, v0=v)
        out = self.loop.update(a_ref, v, -pitch, None if gear is None else int(gear), applied,
                               friction, accepted)
        torque = float(out.torque)
        self._last_torque = torque
        self._samples += 1
        self._saturated_samples += out.saturated != 0.0
        self._publish(ns, torque, {
            'v_c_mps': out.v_c, 'a_c_mps2': out.a_c, 'e_mps': out.e,
            'torque_raw_nm': out.torque_raw, 'torque_nm': torque,
            **{f'theta_{i}': out.theta[i] for i in range(5)}, 'saturated': out.saturated,
            'projected': np.count_nonzero(out.at_bound), 'valid': 1.0, 'gated': out.gated,
            'dead_zone': out.in_dead_zone, 'overridden': out.overridden,
            'rate_limited': out.rate_limited, 'gear': out.gear, 'holding': out.holding})

    def _restart(self) -> None:
        """A new drive (the simulator back at t = 0): theta_hat and the command speed start
        again from the configuration, as at start-up."""
        self.loop = None
        self._last_torque = 0.0

    def _on_missing(self, ns: int, parts: dict) -> None:
        self._publish_safe(ns)

    def _publish_safe(self, ns: int) -> None:
        """Safe command: keep braking if braking, never propel; theta_hat and v_c are held."""
        torque = min(self._last_torque, 0.0)
        self._last_torque = torque
        if self.loop is not None:
            self.loop.torque_prev = torque
        theta = self.loop.theta_hat if self.loop is not None else self.params.config.theta_init
        v_c = self.loop.v_c if self.loop is not None else math.nan
        nan = math.nan
        self._publish(ns, torque, {
            **dict.fromkeys(STATE_FIELDS, 0.0), 'v_c_mps': v_c, 'a_c_mps2': nan, 'e_mps': nan,
            'torque_raw_nm': nan, 'torque_nm': torque,
            **{f'theta_{i}': theta[i] for i in range(5)}, 'gated': 1.0, 'gear': nan})

    def _publish(self, ns: int, torque: float, state: dict) -> None:
        self._cmd_pub.publish(self._cmd_out.pack(ns, torque))
        self._state_pub.publish(self._state_out.pack(ns, state))
        self.diagnostics.tick(ns)

    def _report(self):
        level, message = fault_level(self.inputs.faults)
        share = self._saturated_samples / self._samples if self._samples else 0.0
        theta = list(self.loop.theta_hat) if self.loop is not None else []
        return level, message, {**self.inputs.faults, 'torque_nm': self._last_torque,
                                'saturated_share': f'{share:.4f}', 'theta_hat': theta}


def main(args=None) -> int:
    return run_node(AdaptiveInnerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
