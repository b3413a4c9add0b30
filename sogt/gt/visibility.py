"""First-hit visibility among instances: the exact instance-id map, no depth tolerance."""

from __future__ import annotations

import numpy as np


def first_hit(
    inst: np.ndarray, u: np.ndarray, v: np.ndarray, depth: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve per-instance hits into the frame's nearest surface.

    inst, u, v: (N,) int instance index and pixel of each hit (hits outside the image are
    ignored); depth: (N,) distance along the same pixel ray (camera Z, mm).

    Returns ids (H, W) int32, the nearest instance per pixel or -1, and depth (H, W) float64
    of that hit (0 where none). Ties go to the lower instance index.
    """
    inst, u, v, depth = (np.asarray(a) for a in (inst, u, v, depth))
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    pix = (v[inside] * width + u[inside]).astype(np.int64)
    d, k = depth[inside], inst[inside]
    order = np.lexsort((k, d, pix))
    pix, d, k = pix[order], d[order], k[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    ids = np.full(height * width, -1, dtype=np.int32)
    zmap = np.zeros(height * width)
    ids[pix[first]] = k[first]
    zmap[pix[first]] = d[first]
    return ids.reshape(height, width), zmap.reshape(height, width)
