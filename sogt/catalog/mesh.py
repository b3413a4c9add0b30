"""Object meshes in millimetres: loading with trimesh, validation, unit detection."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import SogtError
from ..fileio import MAX_MESH_BYTES, regular_file
from .models_info import bounding_vertices, compute_models_info, hull_vertices

if TYPE_CHECKING:
    import trimesh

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
    _bound: np.ndarray | None = field(default=None, repr=False)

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

    @property
    def bound_vertices(self) -> np.ndarray:
        """(P, 3) mm, a convex polytope around the model (`bounding_vertices` of its hull),
        whose projection bounds the pixels the model can cover."""
        if self._bound is None:
            self._bound = bounding_vertices(self.hull_vertices)
        return self._bound


def load_mesh(path: str | Path, scale: float = 1.0) -> trimesh.Trimesh:
    """Load a PLY/OBJ/... file as one triangle mesh, multiplying positions by `scale`.

    Raises SogtError for unreadable, empty or non-finite meshes.
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise SogtError(f"mesh file not found: {path}")
    regular_file(path, "mesh", MAX_MESH_BYTES)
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
    import trimesh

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
    colors, uv, texture = _colors_and_texture(mesh)
    arrays = {"vertices": np.asarray(mesh.vertices, dtype=np.float64), "faces": np.asarray(mesh.faces, dtype=np.int64),
              "colors": colors, "uv": uv, "texture": texture}
    return object_from_arrays(arrays, obj_id, name, info, source, scale_hint, symmetries)


def stored_vertices(vertices: np.ndarray) -> np.ndarray:
    """(V, 3) float64 mm, the vertices rounded to float32 as a BOP PLY stores them; the same
    array when they already are. A render's GT and `sogt targets` on its models/ then solve
    the same triangles, to the bit."""
    vertices = np.asarray(vertices, dtype=np.float64)
    stored = vertices.astype(np.float32).astype(np.float64)
    return vertices if np.array_equal(stored, vertices) else stored


def object_from_arrays(arrays: dict, obj_id: int, name: str = "", info: dict | None = None, source: str = "",
                       scale_hint: bool = True, symmetries: bool = False) -> ObjectModel:
    """`object_from_mesh` of a mesh's arrays (`mesh_arrays`' keys): (V, 3) float64 vertices
    (mm), (F, 3) int64 faces, and where known colors, uv, texture, hull and bound."""
    vertices, faces = stored_vertices(arrays["vertices"]), arrays["faces"]
    # A hull and bound found for the unrounded vertices are found again for these.
    rounded = vertices is not arrays["vertices"]
    hull, bound = (None, None) if rounded else (arrays.get("hull"), arrays.get("bound"))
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
    return ObjectModel(
        obj_id=int(obj_id), name=name or f"obj_{obj_id:06d}", vertices=vertices, faces=faces,
        info=dict(info), vertex_colors=arrays.get("colors"), uv=arrays.get("uv"), texture=arrays.get("texture"),
        source=source, _hull=hull, _bound=bound,
    )


# A mesh file read once is kept, as arrays, under the digest of its bytes and of the files
# beside it that share its name (a BOP model's texture), and of the scale: later runs need
# neither trimesh (half a second to import) nor the parse, nor the hull. Bump when what is
# stored changes (2: the vertices scaled and rounded as `stored_vertices`, with their hull).
MESH_CACHE_VERSION = 2
_MESH_ARRAYS = ("vertices", "faces", "colors", "uv", "texture", "hull", "bound")


def mesh_files_digest(path: Path) -> str:
    """SHA-256 of a mesh file's bytes and of its same-stem siblings (obj_000001.png, .mtl)."""
    sha = hashlib.sha256(f"sogt-mesh-{MESH_CACHE_VERSION};".encode())
    for file in sorted(p for p in path.parent.glob(f"{path.stem}.*") if p.is_file()):
        sha.update(file.name.encode() + b"\0" + file.read_bytes() + b"\0")
    return sha.hexdigest()


def mesh_arrays(path: str | Path, scale: float = 1.0) -> dict:
    """The arrays of a mesh file as `load_mesh` reads it, times `scale`: vertices (rounded as
    `stored_vertices`), faces, and where it has them colors, uv, texture, with the hull and
    bound of those vertices; from the on-disk cache when this file (and its texture) was read
    before at this scale."""
    from ..cache import cache_dir

    path = Path(path)
    if not path.is_file():
        raise SogtError(f"mesh file not found: {path}")
    digest = hashlib.sha256(f"{mesh_files_digest(path)};scale={float(scale)!r}".encode()).hexdigest()
    cached = cache_dir() / "meshes" / f"{digest[:40]}.npz"
    try:
        with np.load(cached, allow_pickle=False) as stored:
            if str(stored["digest"]) == digest:
                return {k: stored[k] for k in _MESH_ARRAYS if k in stored.files}
    except (OSError, ValueError, KeyError, EOFError):
        pass
    mesh = load_mesh(path, scale)
    colors, uv, texture = _colors_and_texture(mesh)
    vertices = stored_vertices(mesh.vertices)
    hull = hull_vertices(vertices)
    arrays = {"vertices": vertices, "faces": np.asarray(mesh.faces, dtype=np.int64), "colors": colors, "uv": uv,
              "texture": texture, "hull": hull, "bound": bounding_vertices(hull)}
    arrays = {k: v for k, v in arrays.items() if v is not None}
    try:
        from ..fileio import atomic_path

        cached.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cached) as tmp, open(tmp, "wb") as f:
            np.savez(f, digest=np.array(digest), **arrays)
    except (OSError, SogtError):
        pass  # a read-only cache costs the parse next time, nothing more
    return arrays
