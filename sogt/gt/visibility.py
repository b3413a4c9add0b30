"""First-hit visibility among instances: the exact instance-id map, no depth tolerance."""

from __future__ import annotations

import numpy as np

from .info import in_image


def first_hit(
    inst: np.ndarray, u: np.ndarray, v: np.ndarray, depth: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve per-instance hits into the frame's nearest surface.

    inst, u, v: (N,) int instance index and pixel of each hit, grouped by instance, each
    instance hitting a pixel at most once (as RayCaster.cast_frame returns them); hits outside
    the image are ignored. depth: (N,) distance along the same pixel ray (camera Z, mm).

    Returns ids (H, W) int32, the nearest instance per pixel or -1, and depth (H, W) float64
    of that hit (0 where none). Ties go to the lower instance index.
    """
    inst, u, v, depth = (np.asarray(a) for a in (inst, u, v, depth))
    inside = in_image(u, v, width, height)
    pix = v[inside].astype(np.int64) * width + u[inside]
    d, k = depth[inside], inst[inside]
    ids = np.full(height * width, -1, dtype=np.int32)
    zmap = np.full(height * width, np.inf)
    # A z-buffer, one instance at a time: each instance hits a pixel at most once, so a
    # vectorised compare-and-assign per instance is exact; strict < keeps ties with the first.
    bounds = np.flatnonzero(np.diff(k)) + 1
    for start, stop in zip(np.r_[0, bounds], np.r_[bounds, len(k)]):
        p, z = pix[start:stop], d[start:stop]
        nearer = z < zmap[p]
        zmap[p[nearer]] = z[nearer]
        ids[p[nearer]] = k[start]
    zmap[ids < 0] = 0.0
    return ids.reshape(height, width), zmap.reshape(height, width)
