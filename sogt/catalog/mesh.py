"""Object meshes in millimetres: loading with trimesh, validation, unit detection."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ..errors import SogtError
from .models_info import compute_models_info, hull_vertices

# A real object whose diameter is under 5 mm is implausible; in metres it is typical.
METRES_DIAMETER_LIMIT_MM = 5.0


@dataclass
class ObjectModel:
    """A rigid object in its model frame.

    vertices: (V, 3) float64, millimetres, model frame.
    faces: (F, 3) int64 vertex indices.
    vertex_colors: (V, 3) float32 in [0, 1], or None.
    uv: (V, 2) float32 texture coordinates, or None; `texture` is then an (H, W, 3) uint8 image.
    info: the models_info entry (diameter, min_x, size_x, ... in mm, symmetries).
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    info: dict
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    source: str = ""
    _hull: np.ndarray | None = field(default=None, repr=False)

    @property
    def diameter(self) -> float:
        return float(self.info["diameter"])

    @property
    def box_min(self) -> np.ndarray:
        """(3,) mm, the lower corner of the models_info cuboid Ω."""
        return np.array([self.info["min_x"], self.info["min_y"], self.info["min_z"]], float)

    @property
    def box_max(self) -> np.ndarray:
        """(3,) mm, the upper corner of Ω."""
        size = np.array([self.info["size_x"], self.info["size_y"], self.info["size_z"]], float)
        return self.box_min + size

    def digest(self) -> str:
        """SHA-256 of all a render takes from the object: geometry, colours, texture and info."""
        sha = hashlib.sha256()
        for array in (self.vertices, self.faces, self.vertex_colors, self.uv, self.texture):
            if array is None:
                sha.update(b"none;")
            else:
                array = np.ascontiguousarray(array)
                sha.update(f"{array.dtype.str}{array.shape};".encode())
                sha.update(array.tobytes())
        sha.update(json.dumps(self.info, sort_keys=True).encode())
        return sha.hexdigest()

    @property
    def hull_vertices(self) -> np.ndarray:
        """(H, 3) mm, the convex hull's vertices (for diameters and projected bounds)."""
        if self._hull is None:
            self._hull = hull_vertices(self.vertices)
        return self._hull


def load_mesh(path: str | Path, scale: float = 1.0) -> trimesh.Trimesh:
    """Load a PLY/OBJ/... file as one triangle mesh, multiplying positions by `scale`.

    Raises SogtError for unreadable, empty or non-finite meshes.
    """
    path = Path(path)
    if not path.is_file():
        raise SogtError(f"mesh file not found: {path}")
    try:
        # trimesh logs a traceback for each texture a PLY names but does not ship.
        logging.getLogger("trimesh").setLevel(logging.CRITICAL)
        mesh = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SogtError(f"cannot read mesh {path}: {first}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise SogtError(f"mesh {path} has no triangles")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        raise SogtError(f"mesh {path} has NaN or infinite vertex positions")
    faces = np.asarray(mesh.faces)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise SogtError(f"mesh {path} has faces that index missing vertices")
    if scale != 1.0:
        mesh.vertices = vertices * float(scale)
    return mesh


def _colors_and_texture(mesh: trimesh.Trimesh):
    """Per-vertex float colours, or (uv, texture image), from a trimesh visual."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        image = getattr(visual.material, "image", None)
        if image is None:
            image = getattr(visual.material, "baseColorTexture", None)
        if image is not None:
            texture = np.asarray(image.convert("RGB"), dtype=np.uint8)
            return None, np.asarray(visual.uv, np.float32), texture
        colors = visual.to_color().vertex_colors
    elif visual is not None and visual.kind == "vertex":
        colors = visual.vertex_colors
    else:
        return None, None, None
    # uchar colours must become floats in [0, 1]; Mitsuba blows out raw bytes.
    colors = np.asarray(colors, dtype=np.float32)[:, :3] / 255.0
    return colors, None, None


def object_from_mesh(
    mesh: trimesh.Trimesh,
    obj_id: int,
    name: str = "",
    info: dict | None = None,
    source: str = "",
    scale_hint: bool = True,
    symmetries: bool = False,
) -> ObjectModel:
    """Wrap a loaded mesh (already in mm) as an ObjectModel, checking its units.

    `info` is the models_info entry; it is computed exactly when None, with the mesh's
    symmetries when `symmetries`.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    computed = info is None
    if computed:
        info = compute_models_info(vertices, faces if symmetries else None)
    diameter = float(info["diameter"])
    if not np.isfinite(diameter) or diameter <= 0:
        raise SogtError(f"object {obj_id} ({source or name}) is degenerate: diameter {diameter}")
    if diameter < METRES_DIAMETER_LIMIT_MM:
        hint = "; pass --scale 1000 to convert metres to millimetres" if scale_hint else ""
        raise SogtError(
            f"object {obj_id} ({source or name}) looks like it is in metres "
            f"(diameter {diameter:.4g}, expected millimetres){hint}"
        )
    colors, uv, texture = _colors_and_texture(mesh)
    return ObjectModel(
        obj_id=int(obj_id), name=name or f"obj_{obj_id:06d}", vertices=vertices, faces=faces,
        info=dict(info), vertex_colors=colors, uv=uv, texture=texture, source=source,
    )
