"""Room materials from a folder: cc_textures / ambientCG PBR sets as downloaded, or plain images.

A folder in which any image is named `*_Color.*` is a PBR library (BlenderProc's cc_textures,
ambientCG's downloads): each `PREFIX_Color` image is one material, with its sibling maps
`PREFIX_Roughness`, `PREFIX_NormalGL` (or `PREFIX_NormalDX`, or the older `PREFIX_Normal`, both
y-down and flipped), `PREFIX_Metalness` and `PREFIX_Displacement` (.png, .jpg or .jpeg, in
the same folder, searched recursively). Any other folder is read as colour images only, one
material each. A missing map falls back: roughness to DEFAULT_ROUGHNESS, the normal map to
one derived from the displacement map or to a flat one, metalness to 0; the library names
what fell back in one warning.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SogtError
from ..fileio import MAX_IMAGE_BYTES, read_bytes, regular_file
from .material import CC_SPECULAR, DEFAULT_ROUGHNESS, RoomMaterial, normal_map

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
COLOR = "_Color"
# Map name -> the stem endings that hold it, first match wins; bool: a y-down normal map.
MAP_ENDINGS = {
    "roughness": (("_Roughness", False),),
    "normal": (("_NormalGL", False), ("_NormalDX", True), ("_Normal", True)),
    "metallic": (("_Metalness", False),),
    "displacement": (("_Displacement", False),),
}
# Maps are read at most this many texels a side (ambientCG ships 1K to 8K): a room plane
# seen from 0.35-1.5 m does not resolve more, and a map costs a worker 4 bytes a texel and
# channel (a 1K colour map 12 MB).
MAX_TEXELS = 1024
# The digest reads this much of each file (with its size): renamed, added, removed, resized
# or re-encoded maps change it, without reading a whole cc_textures set (GBs) at start.
DIGEST_HEAD = 16384
# A displacement map's full range, for its derived normal map, in texels of a 1024 map.
DISPLACEMENT_BUMP = 4.0


@dataclass(frozen=True)
class MaterialFiles:
    """One material's image files; None where the folder has no such map."""

    name: str
    color: Path
    roughness: Path | None = None
    normal: Path | None = None
    normal_y_down: bool = False
    metallic: Path | None = None
    displacement: Path | None = None


@dataclass(frozen=True)
class MaterialLibrary:
    """The materials of a folder, sorted by name; pbr: an ambientCG-style library (else
    colour images); digest: SHA-256 of every file's relative path and size."""

    folder: Path
    materials: tuple[MaterialFiles, ...]
    pbr: bool
    digest: str

    def warning(self) -> str | None:
        """One line naming the maps that fall back, or None."""
        if not self.pbr:
            return None
        parts = []
        for label, lacks in (("roughness", lambda m: m.roughness is None),
                             ("normal", lambda m: m.normal is None and m.displacement is None)):
            names = [m.name for m in self.materials if lacks(m)]
            if names:
                fallback = f"roughness {DEFAULT_ROUGHNESS}" if label == "roughness" else "flat"
                shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
                parts.append(f"{len(names)} without a {label} map ({fallback}): {shown}")
        return f"materials in {self.folder}: " + "; ".join(parts) if parts else None

    def draw(self, rng: np.random.Generator) -> MaterialFiles:
        return self.materials[int(rng.integers(len(self.materials)))]


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def _sibling(color: Path, stems: dict, endings) -> tuple[Path | None, bool]:
    prefix = color.stem[: -len(COLOR)]
    for ending, flag in endings:
        found = stems.get((color.parent, prefix + ending))
        if found is not None:
            return found, flag
    return None, False


def material_library(folder: str | Path, check: bool = True) -> MaterialLibrary:
    """The library of `folder`; check: read every image's header first, so that a file that is
    no image stops the run before it starts (a body broken past its header fails in the drop
    that draws it: reading every byte of a cc_textures set would take minutes)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SogtError(f"texture folder not found: {folder}")
    files = _images(folder)
    if not files:
        raise SogtError(f"no .png/.jpg textures in {folder}")
    stems = {(p.parent, p.stem): p for p in files}
    colors = [p for p in files if p.stem.endswith(COLOR) and len(p.stem) > len(COLOR)]
    if colors:
        materials = []
        for color in colors:
            maps = {key: _sibling(color, stems, endings) for key, endings in MAP_ENDINGS.items()}
            materials.append(MaterialFiles(
                name=color.relative_to(folder).with_name(color.stem[: -len(COLOR)]).as_posix(), color=color,
                roughness=maps["roughness"][0], normal=maps["normal"][0], normal_y_down=maps["normal"][1],
                metallic=maps["metallic"][0], displacement=maps["displacement"][0]))
        used = {p for m in materials for p in (m.color, m.roughness, m.normal, m.metallic, m.displacement) if p}
    else:
        materials = [MaterialFiles(p.relative_to(folder).as_posix(), p) for p in files]
        used = set(files)
    sha = hashlib.sha256()
    for path in sorted(used):
        if check:
            _check_header(path)
        head = read_bytes(path, "texture", MAX_IMAGE_BYTES, head=DIGEST_HEAD)
        sha.update(f"{path.relative_to(folder).as_posix()}:{path.stat().st_size}:".encode() + head)
    return MaterialLibrary(folder, tuple(materials), bool(colors), sha.hexdigest())


def _check_header(path: Path) -> None:
    from PIL import Image

    regular_file(path, "texture", MAX_IMAGE_BYTES)
    try:
        with Image.open(path) as im:
            if im.width < 1 or im.height < 1:
                raise ValueError
    except Exception:
        raise SogtError(f"cannot read texture {path}") from None


def read_map(path: Path, channels: int, max_texels: int = MAX_TEXELS) -> np.ndarray:
    """(H, W, channels) float32 in [0, 1] of an 8- or 16-bit image, shrunk (box filter) to at
    most max_texels a side; grey images give their one channel, colour images their first
    `channels`."""
    from PIL import Image

    regular_file(path, "texture", MAX_IMAGE_BYTES)
    try:
        with Image.open(path) as im:
            if max(im.size) > max_texels:
                im.draft(im.mode, (max_texels, max_texels))  # JPEG: decode at 1/2, 1/4, 1/8
                factor = max(im.size) // max_texels
                if factor > 1 and im.mode in ("L", "RGB", "RGBA", "I", "F", "LA"):
                    im = im.reduce(factor)  # an integer box filter before any copy
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                im = im.convert("I")  # 16-bit stays 16-bit (a float copy is made below)
                scale = 65535.0
            else:
                im = im.convert("RGB" if channels == 3 else "L")
                scale = 255.0
            if max(im.size) > max_texels:
                ratio = max_texels / max(im.size)
                im = im.resize((max(1, round(im.size[0] * ratio)), max(1, round(im.size[1] * ratio))), Image.BOX)
            data = np.asarray(im, dtype=np.float32) / scale
    except (OSError, ValueError):
        raise SogtError(f"cannot read texture {path}") from None
    data = np.atleast_3d(np.clip(data, 0.0, 1.0))
    return np.ascontiguousarray(np.repeat(data, channels, axis=2) if data.shape[2] < channels else data[..., :channels])


def load_material(files: MaterialFiles, tile_mm: float, max_texels: int = MAX_TEXELS) -> RoomMaterial:
    """The RoomMaterial of one library entry, tiled every tile_mm, its fallbacks applied."""
    color = read_map(files.color, 3, max_texels)
    h, w = color.shape[:2]
    if files.roughness is not None:
        roughness = read_map(files.roughness, 1, max_texels)[..., 0]
    else:
        roughness = np.full((h, w), DEFAULT_ROUGHNESS, np.float32)
    normal = None
    if files.normal is not None:
        normal = read_map(files.normal, 3, max_texels)
        if files.normal_y_down:
            normal[..., 1] = 1.0 - normal[..., 1]
    elif files.displacement is not None:
        height = read_map(files.displacement, 1, max_texels)[..., 0]
        normal = normal_map(height, DISPLACEMENT_BUMP * max(height.shape) / MAX_TEXELS)
    metallic = read_map(files.metallic, 1, max_texels)[..., 0] if files.metallic is not None else None
    return RoomMaterial(files.name, color, roughness, normal, metallic, float(tile_mm), CC_SPECULAR)
