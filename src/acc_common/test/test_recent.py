"""acc_common.recent.RecentSamples holds what the deque it replaced held: the same samples, in
the same order, whatever the window asked for at each append (it may grow and shrink), for one
vehicle (numbers) and for a batch (arrays)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from acc_common.recent import RecentSamples


def _reference(samples, keeps):
    """What a deque of the samples holds after each append (the oldest dropped beyond keep)."""
    held: deque = deque()
    for sample, keep in zip(samples, keeps):
        held.append(sample)
        while len(held) > keep:
            held.popleft()
        yield [np.array([s[j] for s in held]) for j in range(len(sample))]


@pytest.mark.parametrize('shape', [(), (5,), (2, 3)])
def test_the_windows_equal_a_deque_of_the_samples(shape) -> None:
    rng = np.random.default_rng(7)
    n = 400
    # the window mostly steady, sometimes shorter or longer (a late sample changes dt)
    keeps = np.where(rng.random(n) < 0.9, 31, rng.integers(1, 80, n))
    samples = []
    for k in range(n):
        value = rng.normal(size=shape)
        if k % 37 == 0:
            value = np.full(shape, np.nan)  # NaN kept as it came
        gear = rng.integers(1, 12, size=shape)
        moving = rng.random(shape) < 0.7
        samples.append(tuple(x.item() if shape == () else x
                             for x in (value, value * 2.0, gear, moving)))
    recent = RecentSamples((float, float, float, bool))
    for (sample, keep), expected in zip(zip(samples, keeps), _reference(samples, keeps)):
        recent.append(sample, keep=int(keep))
        got = recent.windows()
        assert len(recent) == len(expected[0])
        for series, want in zip(got, expected):
            assert series.shape == want.shape
            assert np.array_equal(series, want.astype(series.dtype), equal_nan=True)


def test_a_window_is_a_view_in_time_order_and_clear_empties_it() -> None:
    recent = RecentSamples((float,))
    for k in range(10):
        recent.append((float(k),), keep=4)
    (window,) = recent.windows()
    assert window.tolist() == [6.0, 7.0, 8.0, 9.0]
    assert window.base is not None  # a slice of the buffer, no copy
    recent.clear()
    assert len(recent) == 0 and recent.windows()[0].shape == (0,)
    recent.append((1.5,), keep=4)
    assert recent.windows()[0].tolist() == [1.5]


def test_another_batch_shape_starts_afresh() -> None:
    recent = RecentSamples((float,))
    recent.append((np.zeros(3),), keep=5)
    recent.append((np.ones(3),), keep=5)
    recent.append((np.ones(4),), keep=5)  # a batch of another size: nothing of the old one
    (window,) = recent.windows()
    assert window.shape == (1, 4)
