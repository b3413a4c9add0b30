"""The embedded `demo` object set, built from meshes that pybullet_data ships (no download)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from .mesh import load_mesh, object_from_mesh
from .models_info import exact_diameter, hull_vertices
from .objectset import ObjectSet
from .presets import PRESETS

# (obj_id, name, file under pybullet_data, target diameter in mm, colour when untextured)
DEMO_OBJECTS = (
    (1, "duck", "duck.obj", 110.0, None),
    (2, "bunny", "bunny.obj", 150.0, (0.80, 0.62, 0.45)),
    (3, "teddy", "teddy2_VHACD_CHs.obj", 180.0, (0.55, 0.33, 0.18)),
    (4, "lego", "lego/lego.obj", 70.0, (0.85, 0.10, 0.10)),
    (5, "torus", "torus/torus_textured.obj", 120.0, (0.15, 0.45, 0.85)),
    (6, "soccerball", "soccerball.obj", 90.0, None),
)


def pybullet_data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


@functools.lru_cache(maxsize=1)
def _demo_meshes() -> tuple:
    import trimesh

    root = pybullet_data_path()
    out = []
    for obj_id, name, rel, diameter, colour in DEMO_OBJECTS:
        mesh = load_mesh(root / rel)
        v = np.asarray(mesh.vertices, dtype=np.float64)
        # BOP frame: origin at the bbox centre, millimetres.
        v = v - (v.min(axis=0) + v.max(axis=0)) / 2.0
        current = exact_diameter(hull_vertices(v))
        mesh.vertices = v * (diameter / current)
        textured = getattr(getattr(mesh.visual, "material", None), "image", None) is not None
        if colour is not None and not textured:
            rgba = np.round(np.array([*colour, 1.0]) * 255).astype(np.uint8)
            mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
        out.append((obj_id, name, rel, mesh))
    return tuple(out)


def demo_object_set() -> ObjectSet:
    """Six everyday objects, 70–180 mm across, in BOP's frame and units, with LM's camera."""
    objects = {}
    for obj_id, name, rel, mesh in _demo_meshes():
        objects[obj_id] = object_from_mesh(mesh, obj_id, name=name, source=f"pybullet_data/{rel}", symmetries=True)
    lm = PRESETS["lm"]
    return ObjectSet(name="demo", objects=objects, K=lm.K_array, width=lm.width, height=lm.height)
