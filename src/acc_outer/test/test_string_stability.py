"""Section 3.2 with python-control: the lesson's gains are string stable with ideal actuation
(peak |G| <= 1, equal to policy.string_gain), gains that violate the sufficient condition are
not, and actuator lag with delay can break it for the lesson's gains too."""

import numpy as np
import pytest

from acc_common.config import replace
from acc_outer.policy import OuterConfig, string_gain
from acc_outer.string_stability import describe, follower_transfer, peak_gain

LESSON = OuterConfig()


def test_ideal_actuation_is_the_lessons_transfer_function():
    omega = np.logspace(-2, 1.5, 200)
    g = follower_transfer(LESSON)
    assert np.allclose(np.abs(g(1j * omega)), string_gain(LESSON, omega), rtol=1e-9)


def test_the_lessons_gains_are_string_stable_and_say_so():
    gain = peak_gain(LESSON)
    assert gain.margin == pytest.approx(2.6488)
    assert gain.string_stable and gain.peak <= 1.0 + 1e-9 and np.isnan(gain.above_one_radps)
    ok, line = describe(LESSON)
    assert ok and 'meets' in line and '2.6488' in line


def test_gains_that_violate_the_condition_amplify():
    weak = replace(LESSON, kd_relative_speed=0.1)  # 1.96 * 0.28 + 2.8 * 0.1 = 0.83 < 2
    gain = peak_gain(weak)
    assert gain.margin < 2.0 and not gain.string_stable and gain.peak > 1.1
    ok, line = describe(weak)
    assert not ok and 'VIOLATES' in line and 'grows down a string' in line


def test_lag_alone_keeps_the_lessons_gains_stable_lag_and_delay_do_not():
    assert peak_gain(LESSON, lag_s=0.5).string_stable
    delayed = peak_gain(LESSON, lag_s=0.5, delay_s=0.2)
    assert not delayed.string_stable and 1.0 < delayed.peak < 1.2
    assert 0.3 < delayed.omega_radps < 3.0
