"""Products over the last axis that serve one vector or a batch alike (no ROS import).

For single vectors and matrices they are numpy's ``@``, so a one-vehicle run agrees bit for bit
with code written with ``@`` (the lesson's listing); for batches they are the equivalent
``einsum`` over the leading axes.
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a . b`` over the last axis."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:
        return a @ b
    return np.einsum('...i,...i->...', a, b)


def matvec(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``M x`` for matrices ``(..., n, n)`` and vectors ``(..., n)``."""
    if np.ndim(m) == 2 and np.ndim(x) == 1:
        return m @ x
    return np.einsum('...ij,...j->...i', m, x)


def vecmat(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``x^T M`` for vectors ``(..., n)`` and matrices ``(..., n, n)``."""
    if np.ndim(m) == 2 and np.ndim(x) == 1:
        return x @ m
    return np.einsum('...i,...ij->...j', x, m)
