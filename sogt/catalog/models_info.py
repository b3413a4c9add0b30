"""BOP models_info: the cuboid Ω and the exact diameter of each object, in millimetres."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..bop.records import MODELS_INFO

def read_models_info(path: str | Path) -> dict[int, dict]:
    """models_info.json as {obj_id: entry}, every entry checked against `records.ModelInfo`
    (finite numbers, diameter > 0, rigid discrete symmetries, continuous axes not 0); the
    entries stay as the file gives them, since an object's digest covers them."""
    return {int(k): v for k, v in MODELS_INFO.read(path, plain=True).items()}


def hull_vertices(vertices: np.ndarray) -> np.ndarray:
    """(H, 3) vertices of the convex hull of (V, 3) points; all points if the hull is degenerate."""
    import trimesh

    try:
        return np.asarray(trimesh.convex.convex_hull(vertices).vertices, dtype=np.float64)
    except Exception:  # flat or tiny point sets have no 3D hull
        return np.asarray(vertices, dtype=np.float64)


# Directions of the 26-DOP: the axes, the face and the space diagonals of a cube.
_DOP_DIRECTIONS = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)
                            if (x, y, z) != (0, 0, 0)], float)
_DOP_DIRECTIONS /= np.linalg.norm(_DOP_DIRECTIONS, axis=1, keepdims=True)


def bounding_vertices(hull: np.ndarray, most: int = 64) -> np.ndarray:
    """(P, 3) vertices of a convex polytope that contains the (H, 3) hull vertices: the hull
    itself when it has at most `most` vertices, else its 26-DOP (at most 48 vertices), which
    bounds projections almost as tightly at a fraction of the cost per frame."""
    if len(hull) <= most:
        return hull
    from scipy.spatial import HalfspaceIntersection

    centre = hull.mean(axis=0)
    reach = ((hull - centre) @ _DOP_DIRECTIONS.T).max(axis=0)
    try:
        corners = HalfspaceIntersection(np.c_[_DOP_DIRECTIONS, -reach], np.zeros(3)).intersections
    except Exception:  # a flat hull has no interior point: keep it as it is
        return hull
    return corners + centre


def exact_diameter(points: np.ndarray, chunk: int = 1024) -> float:
    """Largest pairwise distance (mm) among (N, 3) points, searched exhaustively.

    The maximum is attained by two convex-hull vertices, so callers pass hull vertices to
    keep N small. Distances are computed directly (not via |a|²+|b|²-2ab, which loses digits).
    """
    from scipy.spatial.distance import cdist

    pts = np.asarray(points, dtype=np.float64)
    best = 0.0
    for start in range(0, len(pts), chunk):
        # Pairs with both ends in earlier chunks were already covered.
        d = cdist(pts[start:start + chunk], pts[start:])
        best = max(best, float(d.max()))
    return best


def compute_models_info(vertices: np.ndarray, faces: np.ndarray | None = None) -> dict:
    """models_info entry for (V, 3) model-frame vertices in mm.

    Returns {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}, as BOP's
    scripts/calc_model_info.py does, with the diameter exact over the convex hull; with the
    mesh's faces (F, 3), also its symmetries (`sogt.catalog.symmetry`), cached on disk under
    the mesh's digest since they take a second or two.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    diameter = exact_diameter(hull_vertices(v))
    size = hi - lo
    info = {
        "diameter": diameter,
        "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
    }
    if faces is not None:
        info.update(mesh_symmetries(v, np.asarray(faces), diameter))
    return info


def mesh_symmetries(vertices: np.ndarray, faces: np.ndarray, diameter: float) -> dict:
    """`symmetry.find_symmetries` of a mesh, from the on-disk cache when it was found before."""
    from ..cache import cached_json
    from .symmetry import ALGORITHM, TOLERANCE, find_symmetries

    sha = hashlib.sha256(f"{ALGORITHM} {TOLERANCE} {diameter!r}".encode())
    for array in (vertices, faces):
        array = np.ascontiguousarray(array)
        sha.update(f"{array.dtype.str}{array.shape}".encode())
        sha.update(array.tobytes())
    return cached_json("symmetries", sha.hexdigest(), lambda: find_symmetries(vertices, faces, diameter))
