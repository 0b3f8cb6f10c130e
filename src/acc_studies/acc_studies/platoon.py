"""A string of followers behind one lead: string stability measured against its prediction
(lesson section 3.2).  No ROS import.

Two strings, both driven by the outer loop's own law (:func:`acc_outer.policy.accel_reference`,
one call for all followers):

* :func:`kinematic_string`: the model of the prediction.  Each follower's acceleration is
  ``a_ref`` through the actuator of :func:`acc_outer.string_stability.follower_transfer` (a
  first-order lag ``tau``, then a delay ``theta``), integrated exactly over each sample; the
  lead's speed is given.  Its speed errors answer the lead's through ``G(s)`` per vehicle, so
  what is measured here is what python-control predicts (tested).
* :func:`full_stack_platoon`: the whole supervised-or-not stack of each follower (adaptive
  inner loop, RLS, plant with its own powertrain and load) on
  :class:`vehicle_sim.plant.WorldSim` in platoon mode, through :class:`closed_loop.Loop`: what
  the prediction leaves out (the inner loop's tracking, the adaptation's transient,
  heterogeneous vehicles) shows in the measured amplification.

:func:`amplification` gives, vehicle to vehicle, the ratio of the peaks and of the L2 norms of
the speed errors and of the spacing errors; :func:`tone_gain` the steady ratio of a sinusoid's
amplitude, which is ``|G(j omega)|`` for the kinematic string.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from acc_outer.policy import OuterConfig, accel_reference, gap


@dataclass(frozen=True)
class StringDrive:
    """Series of a string: column 0 is the lead, column ``i`` follower ``i``."""

    t_s: np.ndarray          #: (K,)
    speed_mps: np.ndarray    #: (K, n + 1)
    gap_m: np.ndarray        #: (K, n) bumper gap of each follower to the vehicle ahead
    spacing_error_m: np.ndarray  #: (K, n) gap - (s0 + h v)
    collided: np.ndarray     #: (n,) bool

    @property
    def followers(self) -> int:
        return self.gap_m.shape[1]


def kinematic_string(cfg: OuterConfig, lead_speed_mps: np.ndarray, dt_s: float, n: int,
                     lag_s: float = 0.0, delay_s: float = 0.0) -> StringDrive:
    """``n`` identical followers behind a lead whose speed at sample ``k`` is
    ``lead_speed_mps[k]``, all starting at the lead's first speed with the policy's gap.

    Each follower applies ``a_ref`` of sample ``k`` after ``round(delay_s / dt_s)`` samples,
    through a first-order lag ``lag_s`` discretised exactly (zero-order hold), over the sample.
    """
    v_lead = np.asarray(lead_speed_mps, dtype=float)
    samples = len(v_lead)
    v0 = v_lead[0]
    length = cfg.vehicle_length_m
    spacing = cfg.standstill_gap_m + cfg.time_headway_s * v0
    x = np.zeros(n + 1)
    x[1:] = -np.arange(1, n + 1) * (spacing + length)
    v = np.full(n + 1, v0)
    a = np.zeros(n)  # applied acceleration of each follower
    delay = int(round(delay_s / dt_s))
    queue = np.zeros((delay + 1, n))  # a_ref waiting for the delay
    keep = math.exp(-dt_s / lag_s) if lag_s > 0 else 0.0
    speed = np.empty((samples, n + 1))
    gaps = np.empty((samples, n))
    for k in range(samples):
        v[0] = v_lead[k]
        s = gap(x[:-1], x[1:], length)
        speed[k], gaps[k] = v, s
        out = accel_reference(cfg, s, v[1:], v[:-1])
        queue = np.roll(queue, 1, axis=0)
        queue[0] = out.a_ref
        a_start = a
        a = queue[delay] + keep * (a - queue[delay])  # the lag's state at the sample's end
        # exact integration of the lagged acceleration over the sample
        if lag_s > 0:
            mean_a = queue[delay] + (a_start - queue[delay]) * lag_s * (1.0 - keep) / dt_s
            pos_a = queue[delay] + (a_start - queue[delay]) * 2.0 * lag_s / dt_s * (
                1.0 - lag_s * (1.0 - keep) / dt_s)
        else:
            mean_a = pos_a = a
        x[1:] += v[1:] * dt_s + 0.5 * pos_a * dt_s * dt_s
        v[1:] += mean_a * dt_s
        x[0] += 0.5 * (v_lead[k] + v_lead[min(k + 1, samples - 1)]) * dt_s
    t = np.arange(samples) * dt_s
    spacing_error = gaps - (cfg.standstill_gap_m + cfg.time_headway_s * speed[:, 1:])
    return StringDrive(t, speed, gaps, spacing_error, np.any(gaps <= 0.0, axis=0))


def tone_amplitude(signal: np.ndarray, t_s: np.ndarray, omega_radps: float,
                   from_s: float) -> np.ndarray:
    """Amplitude of the ``omega`` component of each column of ``signal`` over ``t >= from_s``
    (least squares on ``[sin, cos, 1]``; use a whole number of periods)."""
    use = t_s >= from_s
    basis = np.column_stack([np.sin(omega_radps * t_s[use]), np.cos(omega_radps * t_s[use]),
                             np.ones(int(use.sum()))])
    coef, *_ = np.linalg.lstsq(basis, np.asarray(signal)[use], rcond=None)
    return np.hypot(coef[0], coef[1])


def tone_gain(cfg: OuterConfig, omega_radps: float, n: int, lag_s: float = 0.0,
              delay_s: float = 0.0, amplitude_mps: float = 0.05, speed_mps: float = 20.0,
              dt_s: float = 0.01, periods: int = 8) -> np.ndarray:
    """Measured ``|v_i| / |v_i-1|`` of a sinusoidal lead speed, follower by follower, once the
    start has died away (the last ``periods`` periods of a drive long enough for it)."""
    period = 2 * math.pi / omega_radps
    settle = 60.0 + 20.0 * n  # the followers' own poles: time constants of a few seconds
    duration = settle + periods * period
    t = np.arange(int(round(duration / dt_s)) + 1) * dt_s
    lead = speed_mps + amplitude_mps * np.sin(omega_radps * t)
    drive = kinematic_string(cfg, lead, dt_s, n, lag_s, delay_s)
    amp = tone_amplitude(drive.speed_mps, t, omega_radps, t[-1] - periods * period)
    return amp[1:] / amp[:-1]


@dataclass(frozen=True)
class Amplification:
    """Vehicle-to-vehicle ratios (follower ``i`` against the vehicle ahead, ``i = 1..n``)."""

    speed_peak: np.ndarray    #: max |e_v,i| / max |e_v,i-1|
    speed_l2: np.ndarray      #: ||e_v,i||_2 / ||e_v,i-1||_2
    spacing_peak: np.ndarray  #: max |e_s,i| / max |e_s,i-1| (from follower 2)
    spacing_l2: np.ndarray


def amplification(drive: StringDrive, from_s: float = 0.0,
                  reference_mps: float | None = None) -> Amplification:
    """Ratios of the speed errors (against ``reference_mps``, default the lead's first speed)
    and of the spacing errors over ``t >= from_s``."""
    use = drive.t_s >= from_s
    ref = drive.speed_mps[0, 0] if reference_mps is None else reference_mps
    ev = drive.speed_mps[use] - ref
    es = drive.spacing_error_m[use] - drive.spacing_error_m[use][:1]
    with np.errstate(divide='ignore', invalid='ignore'):
        peak_v = np.max(np.abs(ev), axis=0)
        l2_v = np.sqrt(np.sum(ev * ev, axis=0))
        peak_s = np.max(np.abs(es), axis=0)
        l2_s = np.sqrt(np.sum(es * es, axis=0))
        return Amplification(peak_v[1:] / peak_v[:-1], l2_v[1:] / l2_v[:-1],
                             peak_s[1:] / peak_s[:-1], l2_s[1:] / l2_s[:-1])


def lead_pulse(speed_mps: float, dt_s: float, duration_s: float, at_s: float = 10.0,
               decel_mps2: float = 1.0, pulse_s: float = 2.0) -> np.ndarray:
    """A lead that cruises, brakes at ``decel_mps2`` for ``pulse_s``, then accelerates back to
    its speed as long: a speed dip of ``decel_mps2 * pulse_s``."""
    t = np.arange(int(round(duration_s / dt_s)) + 1) * dt_s
    accel = np.where((t >= at_s) & (t < at_s + pulse_s), -decel_mps2,
                     np.where((t >= at_s + pulse_s) & (t < at_s + 2 * pulse_s), decel_mps2, 0.0))
    return speed_mps + np.concatenate([[0.0], np.cumsum(accel[:-1]) * dt_s])


# -- the whole stack -------------------------------------------------------------------------
def platoon_scenario(n: int, speed_mps: float = 20.0, duration_s: float = 80.0,
                     pulse_at_s: float = 40.0, decel_mps2: float = 1.0, pulse_s: float = 2.0,
                     gain_spread: float = 0.0, base: str = 'reference',
                     configs: Any = None) -> Any:
    """A batch scenario of ``n`` followers of one lead for :func:`full_stack_platoon`: the base's
    road and powertrain on a flat road, every follower at ``speed_mps`` with the policy's gap
    behind the vehicle ahead; the lead cruises and makes :func:`lead_pulse`'s dip at
    ``pulse_at_s``.  ``gain_spread``: follower ``i``'s propulsion gain is the base's times
    ``1 + gain_spread * (2 i / (n - 1) - 1)`` (heterogeneous vehicles: lighter and heavier)."""
    import copy

    import yaml

    from vehicle_sim.platoon import platoon_dict
    from vehicle_sim.scenario import scenario_from_dict, scenario_path
    outer = configs.outer if configs is not None else OuterConfig()
    data = copy.deepcopy(yaml.safe_load(Path(scenario_path(base)).read_text(encoding='utf-8')))
    length = outer.vehicle_length_m
    spacing = outer.standstill_gap_m + outer.time_headway_s * speed_mps
    data['name'] = 'platoon'
    data['description'] = f'{n} followers of one lead at {speed_mps} m/s; lead speed dip at ' \
                          f'{pulse_at_s} s'
    data['duration_s'] = duration_s
    # follower 1 where the policy wants it behind the lead (the listing's lead is one step
    # ahead of its observation, which a cruising lead does not feel), the others likewise
    data['lead'] = {'x0_m': spacing + length, 'v0_mps': speed_mps, 'v_min_mps': 0.0,
                    'length_m': length,
                    'accel_mps2': {'type': 'piecewise', 'default': 0.0, 'segments': [
                        [pulse_at_s, pulse_at_s + pulse_s, -decel_mps2],
                        [pulse_at_s + pulse_s, pulse_at_s + 2 * pulse_s, decel_mps2]]}}
    data['ego'] = {'x0_m': 0.0, 'v0_mps': speed_mps}
    data['road'] = {**data['road'], 'grade_rad': 0.0}
    gain = data['powertrain']['gain']
    data['powertrain']['gain'] = gain['initial'] if isinstance(gain, dict) else gain
    factors = [1.0 + gain_spread * ((2.0 * i / (n - 1) - 1.0) if n > 1 else 0.0)
               for i in range(n)]
    return scenario_from_dict(platoon_dict(data, n, factors), f'<platoon of {n}>')


def full_stack_platoon(scenario: Any, configs: Any = None) -> tuple[StringDrive, dict]:
    """Drive the whole stack of every follower of a :func:`platoon_scenario` as one string;
    returns the string's series and the closed loop's own (arrays of (K, n))."""
    from acc_studies.closed_loop import LoopConfigs, simulate
    configs = configs or LoopConfigs()
    series = simulate(scenario, configs, platoon=True)
    speeds = np.column_stack([series['v_lead'][:, 0], series['v_ego']])
    outer = configs.outer
    gaps = series['gap_true'] if np.all(np.isfinite(series['gap_true'])) else series['gap']
    spacing_error = gaps - (outer.standstill_gap_m + outer.time_headway_s * series['v_ego'])
    collided = np.isfinite(series['collision_speed']).any(axis=0)
    return StringDrive(series['t'], speeds, gaps, spacing_error, collided), series


def predicted_for(drive: StringDrive, cfg: OuterConfig | None = None) -> Amplification:
    """The prediction for a measured string: the model of section 3.2 (:func:`kinematic_string`,
    ideal actuation) driven by the *measured* lead speed, with as many followers starting in
    equilibrium at the lead's first speed; its ratios are what the linear analysis expects of
    this very disturbance, car by car."""
    cfg = cfg or OuterConfig()
    dt = float(drive.t_s[1] - drive.t_s[0]) if len(drive.t_s) > 1 else 0.01
    model = kinematic_string(cfg, drive.speed_mps[:, 0], dt, drive.followers)
    return amplification(model)


def amplification_figure(measured: Amplification, predicted: Amplification, title: str,
                         path: Path) -> None:
    """Speed-error L2 ratio per car, measured and predicted, against the car's place."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    cars = np.arange(1, len(measured.speed_l2) + 1)
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    ax.plot(cars, measured.speed_l2, 'o-', label='measured (the whole stack)')
    ax.plot(cars, predicted.speed_l2, 's--', label='predicted (section 3.2 model, same lead)')
    ax.axhline(1.0, color='0.5', lw=0.8)
    ax.set_xlabel('car (1 = behind the lead)')
    ax.set_ylabel('speed-error L2 ratio to the car ahead')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- report ----------------------------------------------------------------------------------
def space_time_figure(drive: StringDrive, title: str, path: Path) -> None:
    """Speeds of every vehicle against time, vehicle index on the vertical axis: a disturbance
    travelling down the string is a slanted stripe that widens or fades."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 4.2),
                                   gridspec_kw={'width_ratios': [3, 1.3]})
    error = drive.speed_mps - drive.speed_mps[0, 0]
    limit = max(float(np.max(np.abs(error))), 1e-6)
    mesh = ax.pcolormesh(drive.t_s, np.arange(drive.followers + 1), error.T, cmap='RdBu',
                         vmin=-limit, vmax=limit, shading='nearest')
    fig.colorbar(mesh, ax=ax, label='speed - cruise speed [m/s]')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('vehicle (0 = lead)')
    ax.set_title(title)
    peak = np.max(np.abs(error), axis=0)
    side.plot(np.arange(drive.followers + 1), peak, 'o-')
    side.set_xlabel('vehicle')
    side.set_ylabel('peak |speed error| [m/s]')
    side.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: name, outer-loop overrides, lag [s], delay [s]
CASES: tuple[tuple[str, dict[str, Any], float, float], ...] = (
    ('lesson gains, ideal actuation', {}, 0.0, 0.0),
    ('lesson gains, lag 0.5 s + delay 0.2 s', {}, 0.5, 0.2),
    ('k_d = 0.1 (violates the condition)', {'kd_relative_speed': 0.1}, 0.0, 0.0),
)


def report(out: Path, n: int = 10) -> str:
    """Predicted against measured amplification for :data:`CASES` (kinematic strings of ``n``),
    and the whole stack's; writes ``platoon.md`` and the figures into ``out``."""
    from acc_outer.string_stability import peak_gain
    out.mkdir(parents=True, exist_ok=True)
    rows = ['| case | h^2 k_p + 2 h k_d | predicted peak \\|G\\| (at rad/s) | measured '
            'ratio per vehicle at that frequency (min-max over 10) | growth over 10 vehicles '
            'predicted / measured | pulse: L2 ratio max |',
            '|---|---|---|---|---|---|']
    for index, (name, overrides, lag, delay) in enumerate(CASES):
        cfg = replace(OuterConfig(), **overrides)
        gain = peak_gain(cfg, lag, delay)
        omega = gain.omega_radps if gain.omega_radps > 0.02 else 0.05
        predicted = peak_gain(cfg, lag, delay, np.array([omega])).peak
        measured = tone_gain(cfg, omega, n, lag, delay)
        pulse = kinematic_string(cfg, lead_pulse(20.0, 0.01, 200.0), 0.01, n, lag, delay)
        amp = amplification(pulse)
        rows.append(f'| {name} | {gain.margin:.4f} | {gain.peak:.4f} ({gain.omega_radps:.3g}) | '
                    f'{measured.min():.4f}-{measured.max():.4f} at {omega:.3g} rad/s | '
                    f'{predicted ** n:.3f} / {np.prod(measured):.3f} | '
                    f'{np.max(amp.speed_l2):.4f} |')
        space_time_figure(pulse, f'{name}: lead speed dip', out / f'string_{index}.png')
    lines = ['# String stability: predicted and measured', '',
             f'Made by `python -m acc_studies.platoon --out docs/platoon --vehicles {n}` '
             '(`acc_studies.platoon`; tests in `tests/test_platoon.py`). Section 3.2 of the '
             'lesson predicts how a disturbance travels down a string of followers; here it '
             'is measured.', '',
             f'**Kinematic strings of {n} followers**, the model of the prediction: each '
             "follower's acceleration is the outer loop's `a_ref` (the same law as the node) "
             'through the actuator (lag, then delay), integrated exactly over each 0.01 s '
             'sample. The lead drives a sinusoid of 0.05 m/s about 20 m/s at the frequency '
             "of the predicted peak; the ratio is each follower's amplitude over the one "
             'ahead once the start has died away. The pulse column is a lead speed dip of '
             '2 m/s (brake 1 m/s^2 for 2 s, accelerate back).', '',
             *rows, '',
             'With lag and delay the measured ratio (1.0714) is the prediction for a delay of '
             '0.205 s (1.07141): the zero-order hold of the 0.01 s sample adds half a sample '
             'to the 0.2 s delay, which the continuous-time prediction does not know; over '
             'ten vehicles that compounds to 1.99 against 1.86.', '']
    for index, (name, _, _, _) in enumerate(CASES):
        lines.append(f'![{name}](string_{index}.png)')
    lines.append('')
    for spread in (0.0, 0.2):
        scenario = platoon_scenario(n, gain_spread=spread)
        drive, _ = full_stack_platoon(scenario)
        whole = amplification(drive)
        dip = amplification(drive, from_s=40.0, reference_mps=20.0)
        label = ('identical followers' if spread == 0 else
                 f'propulsion gain spread +-{spread:.0%} (heterogeneous)')
        lines += [f'**Whole stack** (adaptive inner loop, RLS, plant; WorldSim in platoon '
                  'mode, each follower the lead of the next), {label}: speed-error L2 '
                  f'ratio per vehicle from the lead dip at 40 s '
                  f'{np.array2string(dip.speed_l2, precision=3)}; peak ratio '
                  f'{np.array2string(dip.speed_peak, precision=3)}; over the whole drive '
                  f'(the adaptation\'s start-up transient included) peak ratio '
                  f'{np.array2string(whole.speed_peak, precision=3)}; collisions '
                  f'{int(drive.collided.sum())}.', '']
        figure = f'stack_{"hetero" if spread else "same"}.png'
        space_time_figure(drive, f'whole stack, {label}', out / figure)
        lines += [f'![whole stack, {label}]({figure})', '']
    text = '\n'.join(lines)
    (out / 'platoon.md').write_text(text, encoding='utf-8')
    return text


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m acc_studies.platoon', description=(
        'String stability of a platoon: predicted (python-control) against measured '
        '(kinematic strings and the whole stack), with space-time plots.'))
    parser.add_argument('--out', type=Path, default=Path('runs/platoon'), help='output folder')
    parser.add_argument('--vehicles', type=int, default=10, help='followers (default 10)')
    args = parser.parse_args(argv)
    if not 1 <= args.vehicles <= 100:
        print('platoon: --vehicles must be 1..100', file=sys.stderr)
        return 2
    print(report(args.out, args.vehicles))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
