"""Object sets, and loading one from a BOP models/ folder (`sogt.catalog.lookup` resolves the
names demo, lm, lmo and ycbv)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bop import paths
from ..camera import Camera
from ..errors import SogtError
from .mesh import ObjectModel, mesh_arrays, object_from_arrays
from .models_info import read_models_info


@dataclass
class ObjectSet:
    """Objects keyed by obj_id, with the default camera of the set.

    K: (3, 3) float64 pixels, or None; width/height in pixels.
    """

    name: str
    objects: dict[int, ObjectModel]
    K: np.ndarray | None = None
    width: int = 640
    height: int = 480
    symmetric_ids: tuple = ()
    models_dir: Path | None = None
    info_computed: bool = False
    extras: dict = field(default_factory=dict)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.objects)

    @property
    def camera(self) -> Camera:
        """The set's default camera (K must be set)."""
        return Camera(self.K, self.width, self.height)

    def __getitem__(self, obj_id: int) -> ObjectModel:
        try:
            return self.objects[int(obj_id)]
        except KeyError:
            raise SogtError(
                f"unknown obj_id {obj_id} in object set '{self.name}' (known: {id_list(self.obj_ids)})"
            ) from None

    def models_info(self) -> dict:
        """The set's models_info.json content, keyed by str(obj_id)."""
        return {str(i): self.objects[i].info for i in self.obj_ids}


def id_list(ids) -> str:
    return ", ".join(str(i) for i in ids) or "none"


def _find_mesh(models_dir: Path, obj_id: int) -> Path | None:
    for suffix in paths.MESH_SUFFIXES:
        path = paths.mesh_path(models_dir, obj_id, suffix)
        if path.is_file():
            return path
    return None


def _ids_in_dir(models_dir: Path) -> list[int]:
    ids = {paths.mesh_obj_id(p) for p in models_dir.glob("obj_*")}
    return sorted(i for i in ids if i is not None)


def available_obj_ids(models_dir: str | Path) -> list[int]:
    """obj_ids of a models folder: models_info.json's keys, else the obj_XXXXXX mesh files."""
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        raise SogtError(f"models folder not found: {models_dir}")
    info_path = models_dir / paths.MODELS_INFO
    if info_path.exists():
        return sorted(read_models_info(info_path))
    return _ids_in_dir(models_dir)


def models_listing(models_dir: str | Path) -> str:
    """Where `available_obj_ids` reads a models folder's obj_ids from, for messages."""
    info_path = Path(models_dir) / paths.MODELS_INFO
    return str(info_path) if info_path.exists() else f"the obj_XXXXXX meshes in {models_dir}"


def check_scale(scale: float) -> None:
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise SogtError(f"--scale must be a positive number, not {scale}")


def load_models_dir(
    models_dir: str | Path,
    obj_ids: list[int] | None = None,
    scale: float = 1.0,
    name: str | None = None,
) -> ObjectSet:
    """Load `obj_XXXXXX.ply|obj` meshes (mm) and models_info.json from a BOP models folder.

    obj_ids selects objects (default: all); `scale` multiplies mesh positions (1000 for metres).
    models_info.json is read when present (as BOP ships it, so that scores equal bop_toolkit's)
    and computed exactly otherwise, symmetries included (`sogt.catalog.symmetry`).
    """
    check_scale(scale)
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        raise SogtError(f"models folder not found: {models_dir}")
    info_path = models_dir / paths.MODELS_INFO
    infos = read_models_info(info_path) if info_path.exists() else None
    available = available_obj_ids(models_dir)
    wanted = available if obj_ids is None else [int(i) for i in obj_ids]
    unknown = [i for i in wanted if i not in available]
    if unknown:
        raise SogtError(
            f"unknown obj_id {id_list(unknown)} in {models_dir} (available: {id_list(available)})"
        )
    objects = {}
    for obj_id in wanted:
        path = _find_mesh(models_dir, obj_id)
        if path is None:
            raise SogtError(f"no mesh obj_{obj_id:06d}.ply or .obj in {models_dir}")
        arrays = mesh_arrays(path, scale)
        info = None if infos is None else infos[obj_id]
        if info is not None:
            _check_units_against_info(arrays["vertices"], info, path, scale)
        objects[obj_id] = object_from_arrays(arrays, obj_id, info=info, source=str(path), symmetries=info is None)
    return ObjectSet(
        name=name or models_dir.name, objects=objects, models_dir=models_dir,
        info_computed=infos is None,
    )


def _check_units_against_info(vertices: np.ndarray, info: dict, path: Path, scale: float = 1.0) -> None:
    """A mesh (its vertices times `scale`) whose extent disagrees with models_info by 2x or
    more is in the wrong units; the message gives the --scale that would fit."""
    size = np.ptp(np.asarray(vertices), axis=0).max()
    expected = max(info["size_x"], info["size_y"], info["size_z"])
    if expected > 0 and not (0.5 < size / expected < 2.0):
        fits = scale * expected / size if size > 0 else float("inf")
        fits = float(f"{fits:.4g}")
        hint = "pass --scale 1 (the default)" if fits == 1 else f"pass --scale {fits:.4g}"
        raise SogtError(f"mesh {path} is {size:.4g} across at --scale {scale:g} but models_info says "
                        f"{expected:.4g} mm; wrong units? {hint}")
