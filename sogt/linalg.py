"""Small matrix products that give the same bits on every CPU.

numpy's `@` and the vector case of `np.linalg.norm` call BLAS, and OpenBLAS picks its kernels
per CPU (Haswell, SkylakeX, Zen, ...), each summing in its own order. An ulp of difference in
a pose reaches scene_gt.json, so `--shard k/N` parts rendered on different machines would not
merge byte for byte. These functions use einsum and ufuncs, which round the same everywhere;
every product whose result reaches the output goes through them.
"""

from __future__ import annotations

import numpy as np


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., n, k) @ (..., k, m) -> (..., n, m), broadcast over the leading axes."""
    return np.einsum("...ij,...jk->...ik", np.asarray(a, np.float64), np.asarray(b, np.float64))


def matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(..., n, k) @ (..., k) -> (..., n), broadcast over the leading axes."""
    return np.einsum("...ij,...j->...i", np.asarray(a, np.float64), np.asarray(x, np.float64))


def norm(x: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis: (..., k) -> (...)."""
    x = np.asarray(x, np.float64)
    return np.sqrt(np.einsum("...i,...i->...", x, x))
