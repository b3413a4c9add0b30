"""SO-Pose's self-occlusion coordinates Q0 (paper §3.1–3.2): the one place this maths lives.

For a visible surface point P0 (model frame, mm) and the camera centre o0 = -Rᵀt, the ray
d0 = P0 - o0 meets each coordinate plane a ∈ {x, y, z} at Q0_a = o0 + s d0 with
s = -o0[a] / d0[a]. Q0_a lies on the camera ray through P0 by construction, which equals the
paper's Eq. 5 whenever P0 lies on the pixel ray.
"""

from __future__ import annotations

import numpy as np

from ..arrays import NUMPY_OPS

# SO-Pose's 6-channel order: the two free coordinates of each Q0_a.
Q_CHANNELS = ("Qx.y", "Qx.z", "Qy.x", "Qy.z", "Qz.x", "Qz.y")
_FREE = ((1, 2), (0, 2), (0, 1))
# The (plane, model axis) of each of the 6 channels; Q_AXES names the axis alone.
_PLANE_AXIS = tuple((a, b) for a, free in enumerate(_FREE) for b in free)
Q_AXES = tuple(b for _, b in _PLANE_AXIS)

# A ray closer to parallel than this (|d0[a]| / |d0|) never meets the plane usefully.
PARALLEL_EPS = 1e-9


def q0_columns(xp, p0, o0, box_min, box_max, eps: float = PARALLEL_EPS):
    """Q0 as columns, written once for numpy and drjit (`sogt.arrays`).

    p0: 3 columns (N,) of model-frame surface points, mm; o0: 3 columns or scalars, the camera
    centre in the model frame; box_min, box_max: 3 columns or scalars, the cuboid Ω.
    Returns (q: 6 columns in Q_CHANNELS order, 0 where invalid; ok: 3 per-plane masks), with
    the validity of `q0_from_p0`. Parallel rays give s = ±inf or NaN, which ok then masks.
    """
    d = [p0[c] - o0[c] for c in range(3)]
    too_flat = (eps * eps) * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    q, ok_planes = [], []
    for a, free in enumerate(_FREE):
        s = -o0[a] / d[a]
        ok = (d[a] * d[a] > too_flat) & (s > 0) & (box_min[a] < 0.0) & (box_max[a] > 0.0)
        coords = [o0[b] + s * d[b] for b in free]
        for b, qb in zip(free, coords):
            ok = ok & (qb > box_min[b]) & (qb < box_max[b])
        q += [xp.select(ok, qb, 0.0) for qb in coords]
        ok_planes.append(ok)
    return q, ok_planes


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
    o0 = np.asarray(o0, dtype=np.float64)
    lo = np.asarray(box_min, dtype=np.float64)
    hi = np.asarray(box_max, dtype=np.float64)
    # Column by column: numpy is much faster on contiguous 1D arrays than on (N, 3) rows.
    with np.errstate(divide="ignore", invalid="ignore"):
        q, ok = q0_columns(NUMPY_OPS, [p0[:, c] for c in range(3)], [o0[..., c] for c in range(3)], lo, hi, eps)
    q0 = np.zeros((len(p0), 3, 3))
    for channel, (a, b) in enumerate(_PLANE_AXIS):
        q0[:, a, b] = q[channel]
    return q0, np.stack(ok, axis=1).reshape(-1, 3)


# Where each channel sits in a flattened (3, 3) q0: plane a, axis b -> 3 a + b.
_CHANNEL_FLAT = [3 * a + b for a, b in _PLANE_AXIS]


def q0_channels(q0: np.ndarray) -> np.ndarray:
    """(..., 6) SO-Pose channels [Qx.y, Qx.z, Qy.x, Qy.z, Qz.x, Qz.y] from (..., 3, 3) q0."""
    return q0.reshape(q0.shape[:-2] + (9,))[..., _CHANNEL_FLAT]


def channel_validity(valid: np.ndarray) -> np.ndarray:
    """(..., 6) bool per channel, from (..., 3) per-plane validity."""
    return np.repeat(valid, 2, axis=-1)
