"""Room textures: procedural ones from a seeded generator, or images from a folder."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ..errors import SogtError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def procedural_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 3) float32 in [0, 1]: tiles, stripes or smooth noise in two random colours."""
    c0, c1 = rng.uniform(0.05, 0.95, 3), rng.uniform(0.05, 0.95, 3)
    yy, xx = np.mgrid[0:size, 0:size] / size
    kind = rng.integers(3)
    if kind == 0:
        n = int(rng.integers(2, 16))
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    elif kind == 1:
        angle = rng.uniform(0, np.pi)
        n = rng.uniform(3, 30)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * n * (xx * np.cos(angle) + yy * np.sin(angle)))
    else:
        coarse = rng.random((9, 9))
        # Bilinear upsampling of a coarse grid gives smooth blotches.
        gx, gy = xx * 8, yy * 8
        x0, y0 = gx.astype(int), gy.astype(int)
        fx, fy = gx - x0, gy - y0
        t = (coarse[y0, x0] * (1 - fx) * (1 - fy) + coarse[y0, x0 + 1] * fx * (1 - fy)
             + coarse[y0 + 1, x0] * (1 - fx) * fy + coarse[y0 + 1, x0 + 1] * fx * fy)
    grain = rng.normal(0, 0.03, (size, size))
    t = np.clip(t + grain, 0, 1)[..., None]
    return (c0 * (1 - t) + c1 * t).astype(np.float32)


def folder_textures(folder: str | Path) -> list[Path]:
    """Image files of a texture folder (searched recursively), sorted for determinism."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SogtError(f"texture folder not found: {folder}")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise SogtError(f"no .png/.jpg textures in {folder}")
    return files


def check_texture_folder(folder: str | Path) -> list[Path]:
    """`folder_textures`, with every file's image header read, so that a run refuses a broken
    texture before it starts instead of in the drop that draws it."""
    from PIL import Image

    files = folder_textures(folder)
    for path in files:
        try:
            with Image.open(path) as im:
                im.verify()
        except Exception:
            raise SogtError(f"cannot read texture {path}") from None
    return files


def pick_texture(rng: np.random.Generator, source: str, files: list[Path] | None = None) -> np.ndarray:
    """A room texture: procedural when source == 'procedural', else a random image of `files`."""
    if source == "procedural":
        return procedural_texture(rng)
    path = files[int(rng.integers(len(files)))]
    try:
        image = iio.imread(path)
    except Exception:
        raise SogtError(f"cannot read texture {path}") from None
    image = np.atleast_3d(image)[..., :3].astype(np.float32) / (255.0 if image.dtype == np.uint8 else 65535.0)
    return np.repeat(image, 3, axis=2) if image.shape[2] == 1 else image
