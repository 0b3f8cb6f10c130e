"""Sensor and actuator fault models (lesson section 14.1, item 4), pure numpy, seeded.

What the nodes see is not the truth: each measured signal goes through a :class:`Sensor`
(scale and bias error, white or band-limited noise, transport delay in samples, dropout
intervals in which the sensor repeats its last output; the lead's as a radar sees it, range and
range rate: :meth:`Sensors.measure`), and each torque command through an
:class:`Actuator` (quantisation, dead time, first-order lag).  Both are stateful and advance
once per sample, so a drive is reproducible from (scenario, seed); the truth stays on
``/vehicle_sim/truth``.  Everything broadcasts over the plant's batch shape, and every fault
magnitude may be an array of one value per member (a batch scenario): member ``i`` of a batch
then measures exactly what a drive of its own scenario measures, its noise drawn from its own
seed's streams (drawn a block of samples at a time; the same numbers as one at a time).  With
the defaults (no fault) both are the identity, bit for bit, so the lesson's drive is unchanged.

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

from acc_common.types import Real

#: The measured signals and what they perturb.  ``road_friction`` is the road-condition input
#: (docs/safety.md, "The road"): the friction coefficient as the brake system's estimate or a
#: road-condition sensor reports it.  New signals go at the end: each draws from the seed's
#: stream of its index, so the earlier ones keep their noise.
SIGNALS = ('lead_position', 'lead_speed', 'ego_speed', 'ego_accel', 'road_friction')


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
        return bool(np.any(self.noise_std > 0.0) or np.any(self.bias != 0.0)
                    or np.any(self.scale != 1.0) or np.any(self.delay_samples > 0)
                    or bool(self.dropouts))


@dataclass(frozen=True)
class ActuatorFaults:
    """The actuator's dynamics and resolution (all off by default)."""

    lag_s: float = 0.0        #: first-order lag time constant [s]
    dead_time_s: float = 0.0  #: pure delay of the command [s]
    quantum_nm: float = 0.0   #: torque resolution [N m]
    #: the brakes' pressure build-up: from released to full braking (the actuator's
    #: ``torque_min_nm``) in this long at most, at a constant rate; release is not limited [s]
    brake_rise_s: float = 0.0

    @property
    def active(self) -> bool:
        return bool(np.any(self.lag_s > 0.0) or np.any(self.dead_time_s > 0.0)
                    or np.any(self.quantum_nm > 0.0) or np.any(self.brake_rise_s > 0.0))


@dataclass(frozen=True)
class FaultModels:
    """The sensor faults by signal, the actuator's, and the seed of the noise."""

    sensors: dict = field(default_factory=dict)   #: signal -> :class:`SensorFaults`
    actuator: ActuatorFaults = ActuatorFaults()
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.actuator.active or any(f.active for f in self.sensors.values())


class WhiteNoise:
    """Standard normal numbers, one per member and sample: from one generator for the whole
    batch (one seed), or from a generator per member (an array of seeds), drawn ``BLOCK``
    samples at a time."""

    BLOCK = 256

    def __init__(self, seeds: np.random.SeedSequence | list, batch_shape: tuple = ()) -> None:
        self.batch_shape = batch_shape
        self._generators: list | None = None
        if isinstance(seeds, list):
            self._generators = [np.random.default_rng(seq) for seq in seeds]
            self._block = np.zeros((0,) + batch_shape)
            self._next = 0
        else:
            self._generator = np.random.default_rng(seeds)

    def draw(self) -> Real:
        if self._generators is None:
            return self._generator.standard_normal(self.batch_shape)
        if self._next >= len(self._block):
            self._block = np.stack([g.standard_normal(self.BLOCK) for g in self._generators],
                                   axis=-1)
            self._next = 0
        self._next += 1
        return self._block[self._next - 1]


def _delayed(history: deque, delay: Real) -> Real:
    """The value ``delay`` samples ago (the oldest kept when fewer have been seen), per
    member when ``delay`` is an array."""
    newest = len(history) - 1
    if np.ndim(delay) == 0:
        return history[max(newest - int(delay), 0)]
    index = np.maximum(newest - np.asarray(delay, dtype=int), 0)
    stacked = np.stack(list(history))
    return np.take_along_axis(stacked, index[None, ...], axis=0)[0]


class Sensor:
    """One measured signal: call :meth:`measure` once per sample with the true value."""

    def __init__(self, faults: SensorFaults, dt_s: float, noise: WhiteNoise | None,
                 batch_shape: tuple = ()) -> None:
        self.faults = faults
        self.dt_s = dt_s
        self.noise = noise
        self.batch_shape = batch_shape
        self.active = faults.active
        self._noisy = bool(np.any(np.asarray(faults.noise_std) > 0.0))
        self._noise = np.zeros(batch_shape)
        bandwidth = np.asarray(faults.bandwidth_hz, dtype=float)
        self._rho = np.where(bandwidth > 0.0, np.exp(-2.0 * np.pi * bandwidth * dt_s), 0.0)
        self._history: deque = deque(maxlen=int(np.max(faults.delay_samples)) + 1)
        self._last: Real | None = None

    def _in_dropout(self, t: float) -> Real:
        inside = np.zeros(self.batch_shape, dtype=bool)
        for start, end in self.faults.dropouts:
            inside = inside | ((start <= t) & (t < end))
        return inside

    def measure(self, t: float, value: Real) -> Real:
        """The measurement at sim time ``t`` of the true ``value``."""
        f = self.faults
        if not self.active:
            return value
        self._history.append(np.asarray(value, dtype=float))
        delayed = _delayed(self._history, f.delay_samples)
        if self._noisy and self.noise is not None:
            white = self.noise.draw()
            rho = self._rho
            self._noise = np.where(rho > 0.0, rho * self._noise
                                   + np.sqrt(1.0 - rho * rho) * f.noise_std * white,
                                   f.noise_std * white)
        out = f.scale * delayed + f.bias + self._noise
        if self._last is not None and f.dropouts:
            out = np.where(self._in_dropout(t), self._last, out)  # the last output repeats
        self._last = out
        return out


class Actuator:
    """The torque actuator: call :meth:`apply` once per sample with the command."""

    def __init__(self, faults: ActuatorFaults, dt_s: float, batch_shape: tuple = (),
                 full_braking_nm: float = -math.inf) -> None:
        self.faults = faults
        self.dt_s = dt_s
        self.active = faults.active
        self._state = np.zeros(batch_shape)
        rise = np.asarray(faults.brake_rise_s, dtype=float)
        self._rising = bool(np.any(rise > 0.0))
        if self._rising and not math.isfinite(full_braking_nm):
            raise ValueError('a brake build-up (brake_rise_s) needs the actuator\'s strongest '
                             'braking torque (torque_min_nm)')
        #: the largest growth of the braking torque in one sample [N m] (inf: no build-up)
        self._rise_step = np.where(rise > 0.0, abs(full_braking_nm) * dt_s
                                   / np.where(rise > 0.0, rise, 1.0), math.inf)
        self._braking = np.zeros(batch_shape)  # the braking torque applied last (<= 0)
        self._dead = np.rint(np.asarray(faults.dead_time_s, dtype=float) / dt_s).astype(int)
        self._queue: deque = deque(maxlen=int(np.max(self._dead)) + 1)
        self._quantised = bool(np.any(np.asarray(faults.quantum_nm) > 0.0))
        self._lagged = bool(np.any(np.asarray(faults.lag_s) > 0.0))

    def apply(self, command: Real) -> Real:
        """The torque the actuator applies over the next interval for ``command``."""
        f = self.faults
        if not self.active:
            return command
        torque = np.asarray(command, dtype=float)
        if self._quantised:
            q = np.asarray(f.quantum_nm, dtype=float)
            step = np.where(q > 0.0, q, 1.0)
            torque = np.where(q > 0.0, np.round(torque / step) * step, torque)
        self._queue.append(torque)
        torque = _delayed(self._queue, self._dead)  # dead time: the command of then
        if self._lagged:  # backward Euler of tau dT/dt = T_cmd - T
            lag = np.asarray(f.lag_s, dtype=float)
            self._state = np.where(lag > 0.0, self._state + self.dt_s / (lag + self.dt_s) * (
                torque - self._state), self._state)
            torque = np.where(lag > 0.0, self._state, torque)
        if self._rising:  # the pressure builds up at a bounded rate; it is let go at once
            braking = np.maximum(np.minimum(torque, 0.0), self._braking - self._rise_step)
            torque = np.where(torque < 0.0, braking, torque)
            self._braking = np.minimum(torque, 0.0)
        return torque

    def rescale_braking(self, factor: Real) -> None:
        """A gear shift: the braking torque in flight (the lag's state, the dead time's queue;
        negative torque) is multiplied by ``factor``, the old gear's gain over the new one's.
        The service brakes act at the wheels: a brake pressure building up or queued is
        continuous at the wheel across the shift, while its equivalent at the engine, the
        unit of the command, changes with the ratio.  Propulsive torque in flight stays (the
        engine's torque is the engine's)."""
        if not self.active:
            return
        factor = np.asarray(factor, dtype=float)
        for i, queued in enumerate(self._queue):
            self._queue[i] = np.where(queued < 0.0, queued * factor, queued)
        if self._lagged:
            self._state = np.where(self._state < 0.0, self._state * factor, self._state)
        if self._rising:
            self._braking = self._braking * factor


class Measurement:
    """What the sensors report at one sample (what the simulator publishes)."""

    __slots__ = ('x_lead', 'v_lead', 'x_ego', 'v_ego', 'accel_ego', 'friction')

    def __init__(self, x_lead, v_lead, x_ego, v_ego, accel_ego, friction=math.nan) -> None:
        self.x_lead, self.v_lead, self.x_ego = x_lead, v_lead, x_ego
        self.v_ego, self.accel_ego, self.friction = v_ego, accel_ego, friction


class Sensors:
    """The measured signals of the plant, each with its own seeded generator."""

    def __init__(self, models: FaultModels, dt_s: float, batch_shape: tuple = ()) -> None:
        self.models = models
        streams: list
        if np.ndim(models.seed) == 0:
            streams = np.random.SeedSequence(int(models.seed)).spawn(len(SIGNALS))
        else:  # a seed per member: each member's signals draw from the streams of its seed
            per_member = [np.random.SeedSequence(int(seed)).spawn(len(SIGNALS))
                          for seed in np.ravel(models.seed)]
            streams = [[member[j] for member in per_member] for j in range(len(SIGNALS))]
        self.sensors = {}
        for name, seq in zip(SIGNALS, streams):
            faults = models.sensors.get(name, SensorFaults())
            noise = (WhiteNoise(seq, batch_shape) if np.any(np.asarray(faults.noise_std) > 0)
                     else None)
            self.sensors[name] = Sensor(faults, dt_s, noise, batch_shape)

    def measure(self, t: float, x_lead, v_lead, x_ego, v_ego, accel_ego,
                friction=math.nan) -> Measurement:
        """The measurement of one sample.  The lead is measured as a radar measures it,
        relative to the ego: ``lead_position``'s faults act on the range ``x_L - x`` and
        ``lead_speed``'s on the range rate ``v_L - v`` (a delay delays the range, a scale
        scales it, a dropout freezes it while the ego moves on), and the lead's position and
        speed are the ego's (true) plus what the radar reports; the gap the controllers compute
        carries the range error.  A sensor without faults reports the truth itself."""
        s = self.sensors
        return Measurement(_relative(s['lead_position'], t, x_lead, x_ego),
                           _relative(s['lead_speed'], t, v_lead, v_ego), x_ego,
                           s['ego_speed'].measure(t, v_ego),
                           s['ego_accel'].measure(t, accel_ego),
                           s['road_friction'].measure(t, friction))


def _relative(sensor: Sensor, t: float, lead, ego):
    """The lead's value as the ego's plus what ``sensor`` reports of the difference; the truth
    itself, bit for bit, where the sensor passed the difference unchanged (no fault, or none
    of this member's in a batch)."""
    if not sensor.active:
        return lead
    true = lead - ego
    reported = sensor.measure(t, true)
    return np.where(reported == true, lead, ego + reported)


def fault_models_from_spec(sensors: dict | None, actuator: dict | None, where: str,
                           number) -> FaultModels:
    """Validate a scenario's ``sensors`` and ``actuator`` sections (``number`` checks one
    value: ``number(section, key, where, lo, hi, default)``)."""
    from acc_common.config import ConfigError
    sensors = dict(sensors or {})
    seed = _integer(number(sensors, 'seed', f'{where}: sensors', 0, 2**31 - 1, 0))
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
            delay_samples=_integer(number(spec, 'delay_samples', at, 0, 10_000, 0)),
            dropouts=_intervals(spec.get('dropouts', []), at))
    actuator = dict(actuator or {})
    at = f'{where}: actuator'
    if set(actuator) - {'lag_s', 'dead_time_s', 'quantum_nm', 'brake_rise_s'}:
        raise ConfigError(f'{at}: expected lag_s, dead_time_s, quantum_nm, brake_rise_s; got '
                          f'{sorted(actuator)}')
    return FaultModels(out, ActuatorFaults(number(actuator, 'lag_s', at, 0.0, 10.0, 0.0),
                                           number(actuator, 'dead_time_s', at, 0.0, 10.0, 0.0),
                                           number(actuator, 'quantum_nm', at, 0.0, 1e4, 0.0),
                                           number(actuator, 'brake_rise_s', at, 0.0, 10.0,
                                                  0.0)),
                       seed)


def _integer(value):
    """An integer, or integers per member (a batch scenario)."""
    return np.rint(value).astype(int) if isinstance(value, np.ndarray) else int(value)


def _intervals(items: Sequence, where: str) -> tuple:
    from acc_common.config import ConfigError

    def number(v) -> bool:
        if isinstance(v, np.ndarray):
            return v.ndim == 1 and v.dtype.kind in 'iuf' and bool(np.all(np.isfinite(v)))
        return isinstance(v, (int, float)) and math.isfinite(v)
    out = []
    for item in items or []:
        if (not isinstance(item, (list, tuple)) or len(item) != 2
                or not all(number(v) for v in item)
                or not np.all(np.asarray(item[0]) < item[1])):
            raise ConfigError(f'{where}: dropouts: expected [t_start, t_end] with '
                              f't_start < t_end, got {item!r}')
        out.append(tuple(np.asarray(v, dtype=float) if isinstance(v, np.ndarray) else float(v)
                         for v in item))
    return tuple(out)
