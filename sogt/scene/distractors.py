"""Distractor objects: pybullet_data's 1000 procedural random_urdfs shapes, without GT.

Some shapes of that pool are broken (random_urdfs/168 has only NaN vertices), so the pool is
checked once before a run draws from it. Validity is a function of the files alone, so every
machine and shard excludes the same ones; the check is cached under the pool's content digest.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ..cache import cached_json
from ..catalog.demo import pybullet_data_path
from ..catalog.mesh import ObjectModel, load_mesh, object_from_mesh
from ..errors import SogtError
from ..linalg import norm

# Distractor ids live far above any BOP obj_id, so they never collide with targets.
DISTRACTOR_ID_BASE = 100000
POOL_FOLDER = "random_urdfs"
CHECK_VERSION = 1  # bump when _problem changes, so that cached checks are redone


@dataclass(frozen=True)
class DistractorPool:
    """The random_urdfs shapes in `folder` a scene may draw: `size` indices, of which
    `broken` (index -> why) are never drawn; digest: SHA-256 of the pool's mesh files;
    checked_now: whether this process checked the pool (the check is cached on disk)."""

    folder: str
    size: int
    broken: dict = field(default_factory=dict)
    digest: str = ""
    checked_now: bool = field(default=False, compare=False)

    def draw(self, rng: np.random.Generator) -> int:
        """A usable index, uniform over the pool: broken draws are drawn again, so the draws
        of a seed that never meets a broken shape are those of an unchecked pool."""
        while True:
            index = int(rng.integers(self.size))
            if index not in self.broken:
                return index

    def warning(self) -> str | None:
        """One line naming the excluded shapes when the pool was checked now (once per cache
        of the check), else None. It is a fact of pybullet_data, not a fault of the install."""
        if not (self.broken and self.checked_now):
            return None
        names = ", ".join(f"random_urdfs/{i:03d} ({why})" for i, why in sorted(self.broken.items()))
        return (f"distractors: {names} of pybullet_data cannot be used and will never be drawn; the other "
                f"{self.size - len(self.broken)} shapes are (said once; the check is cached)")

    def load(self, index: int, diameter: float, color: np.ndarray) -> ObjectModel:
        """Shape `index` as an ObjectModel of size `diameter` (`load_distractor`) and flat colour."""
        return load_distractor(index, diameter, color, self.folder)


def _mesh_file(root: Path, index: int) -> Path:
    return root / f"{index:03d}" / f"{index:03d}.obj"


def _problem(path: Path) -> str | None:
    """Why a pool mesh cannot be used (None if it can): unreadable, empty, non-finite, flat."""
    try:
        mesh = load_mesh(path)
    except SogtError as exc:
        text = str(exc)
        return text.split(f"{path} ", 1)[-1] if str(path) in text else text
    if not (np.ptp(np.asarray(mesh.vertices), axis=0) > 0).all():
        return "flat in some axis"
    return None


@functools.lru_cache(maxsize=4)
def distractor_pool(root: str | None = None) -> DistractorPool:
    """The checked pool under `root` (default: pybullet_data/random_urdfs)."""
    folder = Path(root) if root else pybullet_data_path() / POOL_FOLDER
    indices = sorted(int(p.name) for p in folder.glob("[0-9][0-9][0-9]") if p.is_dir())
    if indices != list(range(len(indices))):
        raise SogtError(f"the distractor pool {folder} is not numbered 000, 001, ... without gaps")
    sha = hashlib.sha256()
    for index in indices:
        path = _mesh_file(folder, index)
        sha.update(f"{index}:".encode())
        sha.update(path.read_bytes() if path.is_file() else b"(missing)")
    sha.update(f"check {CHECK_VERSION}".encode())
    digest = sha.hexdigest()

    checked = []

    def check() -> dict:
        checked.append(True)
        problems = {index: _problem(_mesh_file(folder, index)) for index in indices}
        return {str(i): why for i, why in problems.items() if why}

    broken = {int(k): str(v) for k, v in cached_json("distractor-pool", digest, check).items()}
    if len(broken) == len(indices):
        raise SogtError(f"no usable distractor mesh in {folder}")
    return DistractorPool(str(folder), len(indices), broken, digest, checked_now=bool(checked))


def load_distractor(index: int, diameter: float, color: np.ndarray, folder: str | None = None) -> ObjectModel:
    """random_urdfs/NNN (in `folder`, default pybullet_data's) as an ObjectModel centred on its
    box and scaled so that the box's diagonal is `diameter` mm (its true diameter is at most
    that), with a flat RGB colour in [0, 1]."""
    folder = Path(folder) if folder else pybullet_data_path() / POOL_FOLDER
    mesh = load_mesh(_mesh_file(folder, index))
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2
    extent = norm(np.ptp(v, axis=0))
    mesh = trimesh.Trimesh(v * (diameter / extent), np.asarray(mesh.faces), process=False)
    # uint8: trimesh reads float colours as 0-1 and would saturate these.
    rgba = np.round(np.append(np.asarray(color) * 255, 255)).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
    return object_from_mesh(mesh, DISTRACTOR_ID_BASE + index, name=f"random_urdf_{index:03d}",
                            source=f"pybullet_data/{POOL_FOLDER}/{index:03d}")
