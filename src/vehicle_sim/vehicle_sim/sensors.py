"""Sensor and actuator fault models (lesson section 14.1, item 4), pure numpy, seeded.

What the nodes see is not the truth: each measured signal goes through a :class:`Sensor`
(scale and bias error, white or band-limited noise, transport delay in samples, dropout
intervals in which the sensor repeats its last output), and each torque command through an
:class:`Actuator` (quantisation, dead time, first-order lag).  Both are stateful and advance
once per sample, so a drive is reproducible from (scenario, seed); the truth stays on
``/vehicle_sim/truth``.  Everything broadcasts over the plant's batch shape.  With the defaults
(no fault) both are the identity, bit for bit, so the lesson's drive is unchanged.

Noise: white ``N(0, std)``, or with ``bandwidth_hz > 0`` a first-order (AR(1)) process of the same
stationary standard deviation, ``n_k = rho n_k-1 + sqrt(1 - rho^2) std w_k``,
``rho = exp(-2 pi f_c dt)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

#: The measured signals and what they perturb.
SIGNALS = ('lead_position', 'lead_speed', 'ego_speed', 'ego_accel')


@dataclass(frozen=True)
class SensorFaults:
    """The faults of one measured signal (all off by default)."""

    noise_std: float = 0.0           #: standard deviation of the noise [signal unit]
    bandwidth_hz: float = 0.0        #: 0: white noise; else the noise's first-order bandwidth
    bias: float = 0.0                #: added offset [signal unit]
    scale: float = 1.0               #: multiplicative scale error [-]
    delay_samples: int = 0           #: transport delay [samples]
    dropouts: tuple = ()             #: ``(t_start, t_end)`` intervals: the last output repeats

    @property
    def active(self) -> bool:
        return (self.noise_std > 0.0 or self.bias != 0.0 or self.scale != 1.0
                or self.delay_samples > 0 or bool(self.dropouts))


@dataclass(frozen=True)
class ActuatorFaults:
    """The actuator's dynamics and resolution (all off by default)."""

    lag_s: float = 0.0        #: first-order lag time constant [s]
    dead_time_s: float = 0.0  #: pure delay of the command [s]
    quantum_nm: float = 0.0   #: torque resolution [N m]

    @property
    def active(self) -> bool:
        return self.lag_s > 0.0 or self.dead_time_s > 0.0 or self.quantum_nm > 0.0


@dataclass(frozen=True)
class FaultModels:
    """The sensor faults by signal, the actuator's, and the seed of the noise."""

    sensors: dict = field(default_factory=dict)   #: signal -> :class:`SensorFaults`
    actuator: ActuatorFaults = ActuatorFaults()
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.actuator.active or any(f.active for f in self.sensors.values())


class Sensor:
    """One measured signal: call :meth:`measure` once per sample with the true value."""

    def __init__(self, faults: SensorFaults, dt_s: float, rng: np.random.Generator,
                 batch_shape: tuple = ()) -> None:
        self.faults = faults
        self.dt_s = dt_s
        self.rng = rng
        self.batch_shape = batch_shape
        self._noise = np.zeros(batch_shape)
        self._rho = (math.exp(-2.0 * math.pi * faults.bandwidth_hz * dt_s)
                     if faults.bandwidth_hz > 0.0 else 0.0)
        self._history: deque = deque(maxlen=faults.delay_samples + 1)
        self._last: np.ndarray | None = None

    def _in_dropout(self, t: float) -> bool:
        return any(start <= t < end for start, end in self.faults.dropouts)

    def measure(self, t: float, value: np.ndarray) -> np.ndarray:
        """The measurement at sim time ``t`` of the true ``value``."""
        f = self.faults
        if not f.active:
            return value
        self._history.append(np.asarray(value, dtype=float))
        delayed = self._history[0]  # the oldest kept: delay_samples ago (or the first)
        if f.noise_std > 0.0:
            white = self.rng.standard_normal(self.batch_shape)
            if self._rho > 0.0:
                self._noise = (self._rho * self._noise
                               + math.sqrt(1.0 - self._rho ** 2) * f.noise_std * white)
            else:
                self._noise = f.noise_std * white
        out = f.scale * delayed + f.bias + self._noise
        if self._last is not None and self._in_dropout(t):
            return self._last  # a dropout: the sensor repeats its last output
        self._last = out
        return out


class Actuator:
    """The torque actuator: call :meth:`apply` once per sample with the command."""

    def __init__(self, faults: ActuatorFaults, dt_s: float, batch_shape: tuple = ()) -> None:
        self.faults = faults
        self.dt_s = dt_s
        self._state = np.zeros(batch_shape)
        self._queue: deque = deque(maxlen=round(faults.dead_time_s / dt_s) + 1)

    def apply(self, command: np.ndarray) -> np.ndarray:
        """The torque the actuator applies over the next interval for ``command``."""
        f = self.faults
        if not f.active:
            return command
        torque = np.asarray(command, dtype=float)
        if f.quantum_nm > 0.0:
            torque = np.round(torque / f.quantum_nm) * f.quantum_nm
        self._queue.append(torque)
        torque = self._queue[0]  # dead time: the command of dead_time_s ago
        if f.lag_s > 0.0:  # backward Euler of tau dT/dt = T_cmd - T
            self._state = self._state + self.dt_s / (f.lag_s + self.dt_s) * (torque
                                                                              - self._state)
            torque = self._state
        return torque


class Measurement:
    """What the sensors report at one sample (what the simulator publishes)."""

    __slots__ = ('x_lead', 'v_lead', 'x_ego', 'v_ego', 'accel_ego')

    def __init__(self, x_lead, v_lead, x_ego, v_ego, accel_ego) -> None:
        self.x_lead, self.v_lead, self.x_ego = x_lead, v_lead, x_ego
        self.v_ego, self.accel_ego = v_ego, accel_ego


class Sensors:
    """The four measured signals of the plant, each with its own seeded generator."""

    def __init__(self, models: FaultModels, dt_s: float, batch_shape: tuple = ()) -> None:
        self.models = models
        seeds = np.random.SeedSequence(models.seed).spawn(len(SIGNALS))
        self.sensors = {name: Sensor(models.sensors.get(name, SensorFaults()), dt_s,
                                     np.random.default_rng(seq), batch_shape)
                        for name, seq in zip(SIGNALS, seeds)}

    def measure(self, t: float, x_lead, v_lead, x_ego, v_ego, accel_ego) -> Measurement:
        """The measurement of one sample; the lead's position carries the range error, so the
        gap the controllers compute from it carries it too."""
        s = self.sensors
        return Measurement(s['lead_position'].measure(t, x_lead), s['lead_speed'].measure(
            t, v_lead), x_ego, s['ego_speed'].measure(t, v_ego),
            s['ego_accel'].measure(t, accel_ego))


def fault_models_from_spec(sensors: dict | None, actuator: dict | None, where: str,
                           number) -> FaultModels:
    """Validate a scenario's ``sensors`` and ``actuator`` sections (``number`` checks one
    value: ``number(section, key, where, lo, hi, default)``)."""
    from acc_common.config import ConfigError
    sensors = dict(sensors or {})
    seed = int(number(sensors, 'seed', f'{where}: sensors', 0, 2**31 - 1, 0))
    sensors.pop('seed', None)
    unknown = set(sensors) - set(SIGNALS)
    if unknown:
        raise ConfigError(f'{where}: sensors: unknown signals {sorted(unknown)} (one of '
                          f'{list(SIGNALS)}, and seed)')
    keys = {'noise_std', 'bandwidth_hz', 'bias', 'scale', 'delay_samples', 'dropouts'}
    out = {}
    for name, spec in sensors.items():
        at = f'{where}: sensors.{name}'
        if not isinstance(spec, dict) or set(spec) - keys:
            raise ConfigError(f'{at}: expected a mapping of {sorted(keys)}, got {spec!r}')
        out[name] = SensorFaults(
            noise_std=number(spec, 'noise_std', at, 0.0, 1e3, 0.0),
            bandwidth_hz=number(spec, 'bandwidth_hz', at, 0.0, 1e3, 0.0),
            bias=number(spec, 'bias', at, -1e3, 1e3, 0.0),
            scale=number(spec, 'scale', at, 0.0, 10.0, 1.0),
            delay_samples=int(number(spec, 'delay_samples', at, 0, 10_000, 0)),
            dropouts=_intervals(spec.get('dropouts', []), at))
    actuator = dict(actuator or {})
    at = f'{where}: actuator'
    if set(actuator) - {'lag_s', 'dead_time_s', 'quantum_nm'}:
        raise ConfigError(f'{at}: expected lag_s, dead_time_s, quantum_nm; got '
                          f'{sorted(actuator)}')
    return FaultModels(out, ActuatorFaults(number(actuator, 'lag_s', at, 0.0, 10.0, 0.0),
                                           number(actuator, 'dead_time_s', at, 0.0, 10.0, 0.0),
                                           number(actuator, 'quantum_nm', at, 0.0, 1e4, 0.0)),
                       seed)


def _intervals(items: Sequence, where: str) -> tuple:
    from acc_common.config import ConfigError
    out = []
    for item in items or []:
        if (not isinstance(item, (list, tuple)) or len(item) != 2
                or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in item)
                or not item[0] < item[1]):
            raise ConfigError(f'{where}: dropouts: expected [t_start, t_end] with '
                              f't_start < t_end, got {item!r}')
        out.append((float(item[0]), float(item[1])))
    return tuple(out)
