"""The last samples of a few series, as contiguous arrays (no ROS import).

A supervisor that looks back over a window every sample (the braking ramp's last 0.9 s) used to
keep a deque of per-sample tuples and build an array of each series from it every sample: for a
batch of 512 vehicles and 91 samples that was 0.4 ms a sample, before any arithmetic.  Here each
series lives in a buffer written twice (at ``i`` and ``i + capacity``), so the newest ``n``
samples are always one slice, a view, in time order, and appending copies one sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class RecentSamples:
    """The newest samples of ``len(dtypes)`` series, each sample of the batch's shape.

    It holds what a deque of the samples would hold after ``append`` and dropping the oldest
    while there are more than ``keep``: the same values in the same order (:meth:`windows`,
    axis 0 is time, the oldest first).
    """

    def __init__(self, dtypes: tuple[Any, ...]) -> None:
        self._dtypes = tuple(np.dtype(d) for d in dtypes)
        self._buffers: list[np.ndarray] = []
        self._capacity = 0
        self._newest = -1  # slot of the newest sample (0 .. capacity - 1)
        self.length = 0     # samples held

    def __len__(self) -> int:
        return self.length

    def clear(self) -> None:
        self.length = 0

    def _grow(self, capacity: int, shape: tuple[int, ...]) -> None:
        """Buffers for ``capacity`` samples, with the held ones carried over, in order."""
        held = self.windows() if self.length and self._buffers and \
            self._buffers[0].shape[1:] == shape else None
        self._buffers = [np.empty((2 * capacity,) + shape, dtype=d) for d in self._dtypes]
        self._capacity = capacity
        if held is None:
            self.length, self._newest = 0, -1
            return
        n = held[0].shape[0]
        for buffer, values in zip(self._buffers, held):
            buffer[:n] = values
            buffer[capacity:capacity + n] = values
        self._newest = n - 1

    def append(self, values: tuple[Any, ...], keep: int) -> None:
        """Add one sample (one value per series, a number or an array of the batch's shape) and
        keep the newest ``keep`` (>= 1) samples."""
        shape = np.shape(values[0])
        if not self._buffers or self._buffers[0].shape[1:] != shape:  # the first, or a new batch
            self._grow(keep, shape)
        elif keep > self._capacity:
            self._grow(max(keep, 2 * self._capacity), shape)
        slot = (self._newest + 1) % self._capacity
        for buffer, value in zip(self._buffers, values):
            buffer[slot] = value
            buffer[slot + self._capacity] = value
        self._newest = slot
        self.length = min(self.length + 1, keep)

    def windows(self) -> list[np.ndarray]:
        """Each series' held samples, the oldest first (views: valid until the next append)."""
        end = self._newest + self._capacity + 1
        return [buffer[end - self.length:end] for buffer in self._buffers]
