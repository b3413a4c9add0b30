"""Distractor objects: pybullet_data's 1000 procedural random_urdfs shapes, without GT."""

from __future__ import annotations

import numpy as np
import trimesh

from ..catalog.demo import pybullet_data_path
from ..catalog.mesh import ObjectModel, load_mesh, object_from_mesh
from ..linalg import norm

# Distractor ids live far above any BOP obj_id, so they never collide with targets.
DISTRACTOR_ID_BASE = 100000


def distractor_count() -> int:
    return len(list((pybullet_data_path() / "random_urdfs").glob("[0-9][0-9][0-9]")))


def load_distractor(index: int, diameter: float, color: np.ndarray) -> ObjectModel:
    """random_urdfs/NNN as an ObjectModel of the given diameter (mm) and flat colour."""
    folder = pybullet_data_path() / "random_urdfs" / f"{index:03d}"
    mesh = load_mesh(folder / f"{index:03d}.obj")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2
    extent = norm(np.ptp(v, axis=0))
    mesh = trimesh.Trimesh(v * (diameter / extent), np.asarray(mesh.faces), process=False)
    # uint8: trimesh reads float colours as 0-1 and would saturate these.
    rgba = np.round(np.append(np.asarray(color) * 255, 255)).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
    return object_from_mesh(mesh, DISTRACTOR_ID_BASE + index, name=f"random_urdf_{index:03d}",
                            source=f"pybullet_data/random_urdfs/{index:03d}")
