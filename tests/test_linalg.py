"""sogt.linalg: the products agree with numpy's and give the same bits on another CPU."""

import os
import subprocess
import sys

import numpy as np

from conftest import ROOT, another_cpu
from sogt.linalg import matmul, matvec, norm

PROBE = """
import hashlib, numpy as np
from sogt.linalg import matmul, matvec, norm
rng = np.random.default_rng(0)
A, B, x = rng.normal(size=(50, 3, 3)), rng.normal(size=(50, 3, 3)), rng.normal(size=(50, 3)) * 700
ours = matmul(A, B), matvec(np.swapaxes(A, -1, -2), x), norm(x)
print(*(hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest() for a in ours))
"""


def _digests(env: dict) -> list:
    return subprocess.run([sys.executable, "-c", PROBE], env=dict(os.environ, PYTHONPATH=str(ROOT), **env),
                          check=True, capture_output=True, text=True).stdout.split()


def test_products_agree_with_numpy():
    rng = np.random.default_rng(1)
    A, B, x = rng.normal(size=(4, 3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(7, 3))
    assert np.allclose(matmul(A, B), A @ B, rtol=1e-14, atol=1e-14)
    assert np.allclose(matvec(B, x), x @ B.T, rtol=1e-14, atol=1e-14)
    assert matvec(A[:, None], x[None]).shape == (4, 7, 3)
    assert np.allclose(norm(x), np.sqrt((x ** 2).sum(axis=1)), rtol=1e-15)
    assert norm(np.array([3.0, 4.0])) == 5.0


def test_same_bits_on_another_cpu():
    # On this project's Xeon, numpy's `A.T @ x` and `np.linalg.norm(x)` change bits here.
    assert _digests({}) == _digests(another_cpu())
