"""Slow, independent references for the tests: per-pixel loops and brute-force geometry."""

from __future__ import annotations

import numpy as np


def sopose_q0_per_pixel(K, R, t, pixels, box_min, box_max):
    """SO-Pose's Eq. 5, pixel by pixel: Q = ((R n)ᵀ t / (R n)ᵀ K⁻¹ρ) K⁻¹ρ, taken to the model
    frame and kept when strictly inside the cuboid. Returns (N, 3, 3) and (N, 3) bool."""
    Kinv = np.linalg.inv(K)
    out = np.zeros((len(pixels), 3, 3))
    ok = np.zeros((len(pixels), 3), bool)
    for i, (u, v) in enumerate(pixels):
        ray = Kinv @ np.array([u, v, 1.0])
        for a in range(3):
            n = np.zeros(3)
            n[a] = 1.0
            rn = R @ n
            denom = rn @ ray
            if abs(denom) < 1e-12:
                continue
            q_cam = (rn @ t) / denom * ray
            if q_cam[2] <= 0:
                continue
            q = R.T @ (q_cam - t)
            if all(box_min[c] < q[c] < box_max[c] for c in range(3)):
                out[i, a] = q
                out[i, a, a] = 0.0
                ok[i, a] = True
    return out, ok


def ray_triangles(origin, direction, tri):
    """Nearest hit of one ray with (F, 3, 3) triangles (Möller–Trumbore); (t, point) or None."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not hit.any():
        return None
    k = np.argmin(np.where(hit, t, np.inf))
    return t[k], origin + t[k] * direction


def ray_box(origin, direction, lo, hi):
    """Entry distance of a ray into an axis-aligned box (slab method), or None."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / direction
        t2 = (hi - origin) / direction
    tmin = np.nanmax(np.minimum(t1, t2))
    tmax = np.nanmin(np.maximum(t1, t2))
    if tmax < max(tmin, 0):
        return None
    return tmin
