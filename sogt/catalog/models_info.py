"""BOP models_info: the cuboid Ω and the exact diameter of each object, in millimetres."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.distance import cdist

INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def hull_vertices(vertices: np.ndarray) -> np.ndarray:
    """(H, 3) vertices of the convex hull of (V, 3) points; all points if the hull is degenerate."""
    try:
        return np.asarray(trimesh.convex.convex_hull(vertices).vertices, dtype=np.float64)
    except Exception:  # flat or tiny point sets have no 3D hull
        return np.asarray(vertices, dtype=np.float64)


def exact_diameter(points: np.ndarray, chunk: int = 1024) -> float:
    """Largest pairwise distance (mm) among (N, 3) points, searched exhaustively.

    The maximum is attained by two convex-hull vertices, so callers pass hull vertices to
    keep N small. Distances are computed directly (not via |a|²+|b|²-2ab, which loses digits).
    """
    pts = np.asarray(points, dtype=np.float64)
    best = 0.0
    for start in range(0, len(pts), chunk):
        # Pairs with both ends in earlier chunks were already covered.
        d = cdist(pts[start:start + chunk], pts[start:])
        best = max(best, float(d.max()))
    return best


def compute_models_info(vertices: np.ndarray) -> dict:
    """models_info entry for (V, 3) model-frame vertices in mm.

    Returns {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}, as BOP's
    scripts/calc_model_info.py does, with the diameter exact over the convex hull.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    diameter = exact_diameter(hull_vertices(v))
    size = hi - lo
    return {
        "diameter": diameter,
        "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
    }
