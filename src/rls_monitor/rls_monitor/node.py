"""ROS node of the normalized RLS monitor: torque and ego motion in, powertrain estimates out.

Sample ``t_k`` completes when the ego state of ``t_k`` (/vehicle_sim/state: speed, pitch, the
acceleration realised over ``[t_k-1, t_k]``, gear) and the torque command of ``t_k`` have
arrived.  The estimator then folds
in the interval that just ended: the torque applied over it (the command of ``t_k-1``), the
acceleration realised over it, the grade at its start and the speed at its end, as the lesson's
listing does.  The estimate is published stamped ``t_k``.

With ``gear_mode`` 'banks' or 'reset' (section 6.1) the node folds each interval into the
estimator of the gear it was driven in (see :class:`~rls_monitor.rls.GearRls`); /diagnostics
then lists every bank's b_hat and mass.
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
from acc_common.wire import TORQUE_Y, LabelledInput, LabelledOutput, wrench_input
from acc_common.node_tools import ERROR, OK, WARN, DiagnosticsTimer, GuardedInputs
from acc_common.params import ConfigParameters, declare_plain
from acc_common.runtime import run_node
from rls_monitor.rls import GearRls, RlsConfig, covariance_health

#: Fields of /rls/estimate after stamp_s.
ESTIMATE_FIELDS = LABELLED_FIELDS[topics.RLS_ESTIMATE]
#: The covariance's condition number (an eigen-decomposition, the node's costliest figure per
#: sample) is worked out at every ``HEALTH_EVERY_UPDATES``-th update and held between; its
#: trace at every update.
HEALTH_EVERY_UPDATES = 10


class RlsMonitorNode(CountedNode):
    """Normalized exponentially weighted RLS of b, a0, a1, a2 (and mass), with health."""

    INPUTS = (topics.VEHICLE_STATE, topics.TORQUE_CMD)
    OUTPUTS = (topics.RLS_ESTIMATE,)

    @classmethod
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        return cls.INPUTS, cls.OUTPUTS

    def __init__(self, **kwargs) -> None:
        super().__init__('rls_monitor', **kwargs)
        self.params = ConfigParameters(self, RlsConfig, self._on_config)
        timeout = declare_plain(self, 'input_timeout_s', 0.0,
                                'Wall time a partial sample may wait for its other inputs '
                                'before it is skipped; 0 = only when a newer sample completes '
                                '(the default: out of the loop, the monitor may lag the drive '
                                'by the sync window, and a wall-clock limit would skip samples '
                                'of a loaded machine) [s]', 0.0, 3600.0)
        diag_period = declare_plain(self, 'diagnostics_period_s', 1.0,
                                    'Sim-time period of /diagnostics reports; 0 = off [s]',
                                    0.0, 3600.0)
        self._cond_warn = declare_plain(self, 'condition_warn', 1.0e8,
                                        'Covariance condition number above which the estimate '
                                        'is reported WARN (poor excitation)', 1.0, 1e300)
        self.estimator = GearRls(self.params.config)
        self._previous: tuple | None = None  # (torque, grade, gear) of t_k-1
        self._trace, self._cond = covariance_health(self.estimator.covariance)
        self._updates = 0
        self._last_updated = False
        self._out = LabelledOutput(ESTIMATE_FIELDS)  # its bytes
        self._pub = self.counted_publisher(Float64MultiArray, topics.RLS_ESTIMATE,
                                          topics.SAMPLE_QOS)
        state = LabelledInput(LABELLED_FIELDS[topics.VEHICLE_STATE])  # both read from bytes
        inputs = [(topics.VEHICLE_STATE, Float64MultiArray, state),
                  (topics.TORQUE_CMD, WrenchStamped, wrench_input())]
        self._state = FieldPicker(('ego_v_mps', 'ego_a_mps2', 'pitch_rad', 'gear',
                                   'road_friction'),
                                  state.fields)
        self.inputs = GuardedInputs(self, inputs, self._on_sample, self._on_missing,
                                    topics.SAMPLE_QOS, timeout, on_restart=self._restart)
        self.diagnostics = DiagnosticsTimer(self, diag_period, self._report)
        cfg = self.params.config
        mass = (f'eta_g={cfg.driveline_efficiency}, i_g={list(cfg.gear_ratios)}, '
                f'R_w={cfg.wheel_radius_m} m' if cfg.mass_known else 'no mass (eta_g, i_g, R_w '
                'not given)')
        change = (f'; change detection: CUSUM h={cfg.change_threshold}, sigma ratio '
                  f'{cfg.change_sigma_ratio}' if cfg.change_detection else '')
        self.get_logger().info(
            f'normalized RLS ready: lambda={cfg.forgetting_factor}, scaling T/'
            f'{cfg.torque_scale_nm}, v/{cfg.speed_scale_mps}, P0={cfg.covariance_init} I, {mass}; '
            f'gears: {cfg.gear_mode}{change}')
        self._changes_logged = 0

    def _on_config(self, cfg) -> None:
        self.estimator.set_config(cfg)

    def _on_sample(self, ns: int, parts: dict) -> None:
        v, accel, pitch, gear, friction = self._state(parts[topics.VEHICLE_STATE])
        grade = -pitch
        torque = parts[topics.TORQUE_CMD][TORQUE_Y]
        if self.params.config.gear_mode == 'single':  # one bank: the gear is not its business
            gear = 1.0
        if not all_finite(v, accel, grade, torque, gear):
            self.inputs.fault('nonfinite', f'non-finite input at {ns * 1e-9:.3f} s (v={v}, '
                              f'accel={accel}, grade={grade}, T={torque}, gear={gear}); update '
                              'skipped')
            self._previous = None
            self._publish(ns, updated=False)
            return
        bad = implausible(v=('speed_mps', v), accel=('accel_mps2', accel),
                          grade=('pitch_rad', grade), T=('torque_nm', torque),
                          gear=('gear', gear))
        if bad:
            self.inputs.fault('implausible', f'implausible input at {ns * 1e-9:.3f} s '
                              f'({", ".join(bad)}); update skipped')
            self._previous = None
            self._publish(ns, updated=False)
            return
        updated = False
        if self._previous is not None:
            torque_prev, grade_prev, gear_prev = self._previous
            updated = self.estimator.update(torque_prev, v, accel, grade_prev,
                                            int(gear_prev), friction) is not None
            if updated:
                if self.estimator.changes != self._changes_logged:
                    self._changes_logged = self.estimator.changes
                    self.get_logger().info(
                        f'change detected at {ns * 1e-9:.2f} s (CUSUM over the threshold for '
                        f'{self.params.config.change_persistence_samples} updates with torque '
                        f'applied): re-estimated from its onset with the covariance raised; '
                        f'b_hat now {float(self.estimator.physical[0]):.4g}')
                if self._updates % HEALTH_EVERY_UPDATES == 0:
                    self._trace, self._cond = covariance_health(self.estimator.covariance)
                else:
                    self._trace = np.trace(self.estimator.covariance)
                self._updates += 1
        self._previous = (torque, grade, gear)
        self._publish(ns, updated)

    def _restart(self) -> None:
        """A new drive (the simulator back at t = 0): the estimate starts again from its prior
        (the vehicle may not be the same)."""
        self.estimator = GearRls(self.params.config)
        self._previous = None
        self._trace, self._cond = covariance_health(self.estimator.covariance)
        self._changes_logged = 0

    def _on_missing(self, ns: int, parts: dict) -> None:
        self._previous = None  # the interval that follows has no known torque: skip it
        self._publish(ns, updated=False)

    def _publish(self, ns: int, updated: bool) -> None:
        b, a0, a1, a2 = (float(x) for x in self.estimator.physical)
        mass = self.estimator.mass_kg()
        residual = float(self.estimator.residual) if updated else math.nan
        self._last_updated = updated
        excitation = self.estimator.excitation
        rank, econd = excitation.health() if excitation is not None and excitation.full else (
            0, math.inf)
        frozen = updated and self.estimator.frozen
        self._pub.publish(self._out.pack(ns, {
            'b_hat': b, 'a0_hat_mps2': a0, 'a1_hat_per_s': a1, 'a2_hat_per_m': a2,
            'mass_hat_kg': mass, 'residual_mps2': residual, 'covariance_trace': self._trace,
            'covariance_condition': self._cond, 'updated': updated and not frozen,
            'excitation_rank': rank, 'excitation_condition': econd, 'frozen': frozen,
            'gear': self.estimator.gear, 'validating': self.estimator.validating,
            'change_statistic': self.estimator.change_statistic,
            'changes': self.estimator.changes}))
        self.diagnostics.tick(ns)

    def _report(self):
        b, a0, a1, a2 = (float(x) for x in self.estimator.physical)
        cond = float(self._cond)
        faults = {k: v for k, v in self.inputs.faults.items() if v}
        rejected = int(self.estimator.rejected)
        if rejected:
            level, message = ERROR, (f'{rejected} updates refused as numerically broken '
                                     '(covariance wind-up without excitation?)')
        elif b <= 0.0:
            level, message = ERROR, f'b_hat={b:.4g} is not positive: estimate unusable'
        elif cond > self._cond_warn:
            level, message = WARN, f'covariance condition {cond:.3g}: poor excitation'
        elif faults:
            level, message = WARN, 'input faults: ' + ', '.join(f'{k}={v}' for k, v in
                                                               sorted(faults.items()))
        else:
            level, message = OK, 'estimating'
        return level, message, {'b_hat': b, 'a0_hat': a0, 'a1_hat': a1, 'a2_hat': a2,
                                'mass_hat_kg': self.estimator.mass_kg(),
                                'gear': self.estimator.gear,
                                'bank_switches': self.estimator.switches,
                                'skipped_updates': self.estimator.skipped,
                                **{f'gear{g}_{k}': f'{v:.6g}' for g, bank in
                                   self.estimator.bank_estimates().items()
                                   for k, v in bank.items()},
                                'covariance_trace': float(self._trace),
                                'covariance_condition': cond, 'updates': self._updates,
                                'rejected_updates': rejected,
                                'changes_detected': self.estimator.changes,
                                **self.inputs.faults}


def main(args=None) -> int:
    return run_node(RlsMonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
