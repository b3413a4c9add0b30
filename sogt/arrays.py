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
