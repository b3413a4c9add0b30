"""SO-Pose's self-occlusion coordinates Q0 (paper §3.1–3.2): the one place this maths lives.

For a visible surface point P0 (model frame, mm) and the camera centre o0 = -Rᵀt, the ray
d0 = P0 - o0 meets each coordinate plane a ∈ {x, y, z} at Q0_a = o0 + s d0 with
s = -o0[a] / d0[a]. Q0_a lies on the camera ray through P0 by construction, which equals the
paper's Eq. 5 whenever P0 lies on the pixel ray.
"""

from __future__ import annotations

import numpy as np

# SO-Pose's 6-channel order: the two free coordinates of each Q0_a.
Q_CHANNELS = ("Qx.y", "Qx.z", "Qy.x", "Qy.z", "Qz.x", "Qz.y")
_FREE = ((1, 2), (0, 2), (0, 1))

# A ray closer to parallel than this (|d0[a]| / |d0|) never meets the plane usefully.
PARALLEL_EPS = 1e-9


def q0_from_p0(
    p0: np.ndarray,
    o0: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    eps: float = PARALLEL_EPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Self-occlusion points on the three coordinate planes.

    p0: (N, 3) model-frame surface points, mm. o0: (3,) or (N, 3) camera centre in the
    model frame, mm. box_min, box_max: (3,) corners of the cuboid Ω, mm.

    Returns q0 (N, 3, 3) with q0[:, a] the point on plane a (q0[:, a, a] == 0 exactly), and
    valid (N, 3) bool: the ray is not parallel to plane a, meets it in front of the camera
    (s > 0) and q0[:, a] lies strictly inside Ω. Invalid entries are 0, never NaN or inf.
    """
    p0 = np.asarray(p0, dtype=np.float64).reshape(-1, 3)
    o0 = np.broadcast_to(np.asarray(o0, dtype=np.float64), p0.shape)
    lo = np.asarray(box_min, dtype=np.float64)
    hi = np.asarray(box_max, dtype=np.float64)
    d0 = p0 - o0
    norm = np.linalg.norm(d0, axis=1, keepdims=True)
    q0 = np.zeros((len(p0), 3, 3))
    valid = np.zeros((len(p0), 3), dtype=bool)
    for a in range(3):
        da = d0[:, a]
        ok = np.abs(da) > eps * norm[:, 0]
        s = np.divide(-o0[:, a], da, out=np.zeros(len(p0)), where=ok)
        ok &= s > 0
        q = o0 + s[:, None] * d0
        q[:, a] = 0.0
        inside = np.all((q > lo) & (q < hi), axis=1)
        ok &= inside
        q0[:, a] = np.where(ok[:, None], q, 0.0)
        valid[:, a] = ok
    return q0, valid


def q0_channels(q0: np.ndarray) -> np.ndarray:
    """(..., 6) SO-Pose channels [Qx.y, Qx.z, Qy.x, Qy.z, Qz.x, Qz.y] from (..., 3, 3) q0."""
    return np.stack([q0[..., a, c] for a, free in enumerate(_FREE) for c in free], axis=-1)


def channel_validity(valid: np.ndarray) -> np.ndarray:
    """(..., 6) bool per channel, from (..., 3) per-plane validity."""
    return np.repeat(valid, 2, axis=-1)
