"""Array namespaces for maths written once for numpy and for drjit (the Mitsuba device arrays).

A function taking `xp` uses only arithmetic, comparisons, `&` and these few calls, so the
same lines run on numpy arrays (tests, the scalar variant) and inside one fused drjit kernel.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

NUMPY_OPS = SimpleNamespace(sqrt=np.sqrt, maximum=np.maximum, select=np.where, gather=lambda a, i: a[i])


def drjit_ops(dr) -> SimpleNamespace:
    """The same calls over drjit arrays of any type."""
    return SimpleNamespace(sqrt=dr.sqrt, maximum=dr.maximum, select=dr.select,
                           gather=lambda a, i: dr.gather(type(a), a, i))


def numpy_pixel_map(fn, constants, width: int, rows: int) -> np.ndarray:
    """(rows, width) float64 fn(NUMPY_OPS, u, v, constants) at the pixel centres (u, v): u is
    a (1, width) row and v a (rows, 1) column, so terms in u or v alone cost one row or column."""
    u = np.arange(width, dtype=np.float64)[None, :]
    v = np.arange(rows, dtype=np.float64)[:, None]
    out = np.asarray(fn(NUMPY_OPS, u, v, [float(c) for c in constants]), np.float64)
    return out if out.shape == (rows, width) else np.broadcast_to(out, (rows, width)).copy()
