"""sogt.arrays: one function, the same values through numpy and through drjit."""

import numpy as np
import pytest

from sogt.arrays import NUMPY_OPS, drjit_ops, numpy_pixel_map


def radial(xp, u, v, c):
    """A map with every op the namespaces offer: a clipped distance to (c0, c1)."""
    d = xp.sqrt((u - c[0]) ** 2 + (v - c[1]) ** 2)
    return xp.select(d > c[2], xp.maximum(d, c[3]), 0.0 * d)


def test_numpy_pixel_map_evaluates_at_the_pixel_centres():
    out = numpy_pixel_map(radial, (2.0, 1.0, 1.5, 3.0), width=5, rows=3)
    want = np.zeros((3, 5))
    for v in range(3):
        for u in range(5):
            d = np.hypot(u - 2.0, v - 1.0)
            want[v, u] = max(d, 3.0) if d > 1.5 else 0.0
    assert out.shape == (3, 5) and out.dtype == np.float64
    assert np.array_equal(out, want)


def test_a_map_of_u_alone_is_broadcast_to_every_row():
    out = numpy_pixel_map(lambda xp, u, v, c: u * c[0], (2.0,), width=4, rows=3)
    assert np.array_equal(out, np.tile(np.arange(4) * 2.0, (3, 1)))
    out[0, 0] = -1.0  # a copy, not a broadcast view
    assert out[1, 0] == 0.0


def test_numpy_and_drjit_namespaces_agree():
    dr = pytest.importorskip("drjit")
    try:
        from drjit.llvm import Float, UInt32

        Float(1.0) + 1.0
    except Exception:  # no libLLVM on this machine
        pytest.skip("drjit's LLVM backend is not available")
    u = np.arange(6, dtype=np.float64) * 0.7
    v = np.arange(6, dtype=np.float64)[::-1] * 0.3
    c = [1.0, 0.5, 1.2, 2.0]
    want = radial(NUMPY_OPS, u, v, c)
    got = radial(drjit_ops(dr), Float(u), Float(v), c)
    assert np.allclose(np.array(got), want, rtol=1e-6, atol=1e-6)
    ops = drjit_ops(dr)
    assert np.array_equal(np.array(ops.gather(Float(u), UInt32([5, 0, 2]))), NUMPY_OPS.gather(u, [5, 0, 2]).astype(np.float32))
