"""Products over the last axis that serve one vector or a batch alike (no ROS import).

For single vectors and matrices they are numpy's ``@``, so a one-vehicle run agrees bit for bit
with code written with ``@`` (the lesson's listing).  For batches they are ``@`` too, on stacks
of row and column vectors (numpy's matmul loops over the leading axes with the same kernel), so
member ``i`` of a batch gets the same bits as the single-vehicle product of its own vectors
(``einsum``, which sums in another order, differed in the last bit for half of all products and
drifted an RLS estimate by 1.4e-8 over a drive).  src/acc_common/test checks the equality.
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a . b`` over the last axis."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:
        return a @ b
    return (np.asarray(a)[..., None, :] @ np.asarray(b)[..., :, None])[..., 0, 0]


def matvec(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``M x`` for matrices ``(..., n, n)`` and vectors ``(..., n)``."""
    if np.ndim(m) == 2 and np.ndim(x) == 1:
        return m @ x
    return (np.asarray(m) @ np.asarray(x)[..., :, None])[..., 0]


def vecmat(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``x^T M`` for vectors ``(..., n)`` and matrices ``(..., n, n)``."""
    if np.ndim(m) == 2 and np.ndim(x) == 1:
        return x @ m
    return (np.asarray(x)[..., None, :] @ np.asarray(m))[..., 0, :]
