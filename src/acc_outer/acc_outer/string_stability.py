"""String stability of the CTH follower (lesson section 3.2), predicted with python-control.

Under the policy ``a = k_p (s - s0 - h v) + k_d (v_L - v)`` the speed of a follower answers its
lead's speed through

    G(s) = D(s) (k_d s + k_p) / (s^2 + D(s) ((k_d + h k_p) s + k_p))

where ``D(s) = e^{-theta s} / (tau s + 1)`` is the actuator: a first-order lag ``tau`` and a
delay ``theta`` (a Pade approximation of order ``pade_order``).  With ``D = 1`` this is the
lesson's ``(k_d s + k_p) / (s^2 + (k_d + h k_p) s + k_p)``, whose peak is at most 1 when the
sufficient condition ``h^2 k_p + 2 h k_d >= 2`` holds; lag and delay can break that, which
:func:`peak_gain` shows.  A disturbance grows down a string of identical followers by
``|G(j w)|^N`` at each frequency.  No ROS import.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from acc_outer.policy import OuterConfig, string_gain, string_stability_margin

#: The sufficient condition of section 3.2: ``h^2 k_p + 2 h k_d`` at least this.
MARGIN_REQUIRED = 2.0


def follower_transfer(cfg: OuterConfig, lag_s: float = 0.0, delay_s: float = 0.0,
                      pade_order: int = 3):
    """``G(s)`` from the lead's speed to the follower's, as a python-control ``TransferFunction``
    (the actuator's lag and delay included; see the module notes)."""
    import control
    s = control.tf('s')
    actuator = control.tf(1, 1)
    if lag_s > 0.0:
        actuator = actuator / (lag_s * s + 1)
    if delay_s > 0.0:
        num, den = control.pade(delay_s, pade_order)
        actuator = actuator * control.tf(num, den)
    kp, kd, h = cfg.kp_gap, cfg.kd_relative_speed, cfg.time_headway_s
    return control.minreal(actuator * (kd * s + kp) / (s * s + actuator * ((kd + h * kp) * s
                                                                            + kp)),
                           verbose=False)


class PeakGain(NamedTuple):
    peak: float            #: the largest ``|G(j w)|`` on the grid
    omega_radps: float     #: where it is
    above_one_radps: float  #: the lowest frequency where ``|G| > 1`` (NaN: nowhere)
    margin: float          #: ``h^2 k_p + 2 h k_d`` (the sufficient condition wants >= 2)

    @property
    def string_stable(self) -> bool:
        """No frequency grows down the string (within 1e-9)."""
        return self.peak <= 1.0 + 1e-9


def peak_gain(cfg: OuterConfig, lag_s: float = 0.0, delay_s: float = 0.0,
              omega_radps: np.ndarray | None = None) -> PeakGain:
    """The peak of ``|G(j w)|`` over ``omega_radps`` (default 1e-3..1e2 rad/s, 4000 points,
    logarithmic), with python-control's frequency response of :func:`follower_transfer`."""
    omega = np.logspace(-3, 2, 4000) if omega_radps is None else np.asarray(omega_radps, float)
    if lag_s > 0.0 or delay_s > 0.0:
        import control  # about a second to import: only where an actuator model asks for it
        response = control.frequency_response(follower_transfer(cfg, lag_s, delay_s), omega)
        magnitude = np.abs(np.asarray(response.complex).reshape(-1))
    else:  # ideal actuation: the lesson's closed form (equal to python-control's, a test)
        magnitude = string_gain(cfg, omega)
    k = int(np.argmax(magnitude))
    above = np.flatnonzero(magnitude > 1.0 + 1e-9)
    return PeakGain(float(magnitude[k]), float(omega[k]),
                    float(omega[above[0]]) if len(above) else float('nan'),
                    float(string_stability_margin(cfg)))


def describe(cfg: OuterConfig, lag_s: float = 0.0, delay_s: float = 0.0) -> tuple[bool, str]:
    """``(ok, one line)`` for a start-up log: the lesson's condition and the predicted peak."""
    gain = peak_gain(cfg, lag_s, delay_s)
    ok = gain.margin >= MARGIN_REQUIRED
    line = (f'string stability (section 3.2): h^2 k_p + 2 h k_d = {gain.margin:.4f} '
            f'({"meets" if ok else "VIOLATES"} the sufficient condition >= {MARGIN_REQUIRED:g}, '
            f'margin {gain.margin - MARGIN_REQUIRED:+.4f}); predicted peak |G(jw)| = '
            f'{gain.peak:.4f}')
    if not gain.string_stable:
        line += f' at {gain.omega_radps:.3g} rad/s: a disturbance grows down a string'
    return ok, line
