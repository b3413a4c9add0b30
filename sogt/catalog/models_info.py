"""BOP models_info: the cuboid Ω and the exact diameter of each object, in millimetres."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..errors import SogtError
from ..fileio import are_numbers, is_number, object_problem, read_id_keyed_json

INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def _entry_problem(entry) -> str | None:
    problem = object_problem(entry, INFO_KEYS)
    if problem:
        return problem
    bad = [k for k in INFO_KEYS if not is_number(entry[k])]
    if bad:
        return f"{', '.join(bad)} must be finite numbers (mm)"
    if entry["diameter"] <= 0 or min(entry["size_x"], entry["size_y"], entry["size_z"]) < 0:
        return "needs diameter > 0 and sizes >= 0"
    discrete = entry.get("symmetries_discrete", [])
    if not (isinstance(discrete, list) and all(are_numbers(m, 16) for m in discrete)):
        return "symmetries_discrete must be a list of 16-number (4x4 row-major) matrices"
    continuous = entry.get("symmetries_continuous", [])
    if not (isinstance(continuous, list) and all(
            isinstance(c, dict) and are_numbers(c.get("axis"), 3) and are_numbers(c.get("offset"), 3)
            and any(c["axis"]) for c in continuous)):
        return "symmetries_continuous must be a list of {axis: 3 numbers (not all 0), offset: 3 numbers}"
    return None


def read_models_info(path: str | Path) -> dict[int, dict]:
    """models_info.json as {obj_id: entry}, every entry checked (INFO_KEYS finite numbers,
    diameter > 0, well-formed symmetries); SogtError naming the file and obj_id otherwise."""
    entries = read_id_keyed_json(path, "obj_id")
    for obj_id, entry in entries.items():
        problem = _entry_problem(entry)
        if problem:
            raise SogtError(f"{path}: the entry of obj_id {obj_id} {problem}")
    return entries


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
