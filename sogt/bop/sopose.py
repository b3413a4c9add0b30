"""The exact pickles that SO-Pose's and GDR-Net's loaders read.

xyz_crop/{scene:06d}/{im:06d}_{gt:06d}-xyz.pkl = {"xyz_crop": float16 (h, w, 3), "xyxy"}
Q0/{scene:06d}/{im:06d}_{gt:06d}-Q0.pkl = {"occ_crop": float32 (h, w, 6), "xyxy"}
Both in metres, xyxy inclusive (the loaders paste into full[y1:y2+1, x1:x2+1]),
the Q0 crop in the xyz crop's window, Q0 only at visible pixels and 0 where invalid.

The pickles name numpy's classes as numpy 1.x does (`numpy.core.multiarray`), so that the
loaders' own environments (numpy < 1.24, Python 3.7) read them; numpy 2 reads them too.
Reading admits numpy arrays and plain containers only: a pickle that names anything else
is refused before it can run code.
"""

from __future__ import annotations

import importlib
import io
import pickle
from pathlib import Path

import numpy as np

from ..errors import SogtError
from ..fileio import MAX_TARGET_BYTES, read_bytes, write_bytes
from ..gt.targets import InstanceTargets
from . import paths
from .scenewise import SceneReader

MM_TO_M = 1e-3
PROTOCOL = 3  # Python >= 3.0; its GLOBAL opcodes name modules as text, rewritten below
CROP_KEYS = {"xyz": "xyz_crop", "q0": "occ_crop"}
CROP_CHANNELS = {"xyz": 3, "q0": 6}


class _Numpy1Pickler(pickle._Pickler):
    """pickle's Python pickler, naming numpy 2's `numpy._core` classes as `numpy.core`."""

    def save_global(self, obj, name=None):
        module = getattr(obj, "__module__", "") or ""
        if module == "numpy._core" or module.startswith("numpy._core."):
            name = name or obj.__qualname__
            self.write(pickle.GLOBAL + f"numpy.core{module[len('numpy._core'):]}\n{name}\n".encode())
            self.memoize(obj)
            return
        super().save_global(obj, name)


def sopose_pickle(obj: dict) -> bytes:
    """The bytes of a target pickle, readable by numpy 1.17 through 2.x."""
    buf = io.BytesIO()
    _Numpy1Pickler(buf, protocol=PROTOCOL).dump(obj)
    return buf.getvalue()


def write_sopose_pickles(
    xyz_path: Path, q0_path: Path, xyxy: list[int], p0_mm: np.ndarray, q6_mm: np.ndarray
) -> None:
    """Write both pickles atomically. p0_mm (h, w, 3) over the full mask, q6_mm (h, w, 6)
    already zero outside the visible, valid pixels; both in mm, converted to metres here."""
    xyxy = [int(a) for a in xyxy]
    xyz = {CROP_KEYS["xyz"]: (p0_mm * MM_TO_M).astype(np.float16), "xyxy": xyxy}
    occ = {CROP_KEYS["q0"]: (q6_mm * MM_TO_M).astype(np.float32), "xyxy": xyxy}
    write_bytes(xyz_path, sopose_pickle(xyz))
    write_bytes(q0_path, sopose_pickle(occ))


# Everything a target pickle may name: numpy's array and scalar reconstruction, under numpy
# 1.x's and 2.x's module names, and the latin-1 codec of protocol-2 byte strings.
_ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode"),
    *((m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray") for n in ("_reconstruct", "scalar")),
}


def _plain_dtype(*args):
    # Object arrays would unpickle arbitrary objects: only numbers and strings pass.
    dtype = np.dtype(*args)
    if dtype.hasobject:
        raise pickle.UnpicklingError("it holds an object array")
    return dtype


class _ArrayUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"it names {module}.{name}, which a target pickle never holds")
        if (module, name) == ("numpy", "dtype"):
            return _plain_dtype
        if module.startswith("numpy.core") and hasattr(np, "_core"):
            module = "numpy._core" + module[len("numpy.core"):]  # numpy 2's name, without its warning
        return getattr(importlib.import_module(module), name)


def read_pickle(source: Path | bytes, name: str = "") -> object:
    """Unpickle a file (or its bytes, called `name` in errors) that may hold only numpy
    arrays, numbers, strings and containers."""
    name = name or str(source)
    try:
        if isinstance(source, bytes):
            return _ArrayUnpickler(io.BytesIO(source)).load()
        return _ArrayUnpickler(io.BytesIO(read_bytes(source, "pickle", MAX_TARGET_BYTES))).load()
    except SogtError:
        raise
    except pickle.UnpicklingError as exc:
        raise SogtError(f"refused pickle {name}: {exc}") from None
    except Exception:
        raise SogtError(f"cannot read pickle {name}") from None


def read_crop(source: Path | bytes, kind: str, image_size: tuple[int, int] | None = None,
              name: str = "") -> tuple[list[int], np.ndarray]:
    """(xyxy, crop (h, w, C) in metres) of an xyz (kind 'xyz') or Q0 ('q0') target pickle (a
    path, or its bytes called `name`), with its keys, dtype, shape and box checked (inside an
    image of image_size = (width, height) when given)."""
    name = name or str(source)
    data = read_pickle(source, name)
    key = CROP_KEYS[kind]
    crop = data.get(key) if isinstance(data, dict) else None
    xyxy = data.get("xyxy") if isinstance(data, dict) else None
    if not (isinstance(crop, np.ndarray) and crop.dtype.kind == "f" and crop.ndim == 3
            and crop.shape[2] == CROP_CHANNELS[kind] and isinstance(xyxy, (list, tuple)) and len(xyxy) == 4
            and all(isinstance(a, (int, np.integer)) and not isinstance(a, bool) for a in xyxy)):
        raise SogtError(f"{name} is not a {kind} target pickle ({{'{key}': float (h, w, {CROP_CHANNELS[kind]}), "
                        f"'xyxy'}})")
    x1, y1, x2, y2 = (int(a) for a in xyxy)
    width, height = image_size or (x2 + 1, y2 + 1)
    if not (0 <= x1 <= x2 < width and 0 <= y1 <= y2 < height):
        raise SogtError(f"{name}: its box {[x1, y1, x2, y2]} is not inside the {width}x{height} image")
    if crop.shape[:2] != (y2 - y1 + 1, x2 - x1 + 1) or not np.isfinite(crop).all():
        raise SogtError(f"{name}: its crop does not fill its xyxy box or holds NaN/inf")
    return [x1, y1, x2, y2], crop


def pickle_targets(xyz, q0, visible: np.ndarray, gt_id: int, obj_id: int, names=("", "")) -> InstanceTargets:
    """Targets from an instance's SO-Pose/GDR-Net pickles (paths, or their bytes called
    `names`) and its whole-image visible mask (H, W) bool."""
    height, width = visible.shape
    xyxy, xyz = read_crop(xyz, "xyz", (width, height), names[0])
    q0_xyxy, occ = read_crop(q0, "q0", (width, height), names[1])
    if q0_xyxy != xyxy:
        raise SogtError(f"{names[1] or q0}: its box {q0_xyxy} is not the xyz crop's {xyxy}")
    x1, y1, x2, y2 = xyxy
    p0 = np.asarray(xyz, np.float64) / MM_TO_M
    full = np.any(p0 != 0, axis=-1)
    q6 = np.asarray(occ, np.float64) / MM_TO_M
    return InstanceTargets(gt_id, obj_id, xyxy, p0, full, visible[y1:y2 + 1, x1:x2 + 1] & full, q6=q6,
                           valid=(q6 != 0).reshape(q6.shape[:2] + (3, 2)).any(-1), image_size=(width, height))


def sopose_target(split_path: Path, scene: SceneReader, im_id: int, gt_id: int, obj_id: int) -> InstanceTargets:
    """Targets from the split's SO-Pose/GDR-Net pickles; the visible mask from mask_visib."""
    return pickle_targets(paths.xyz_pkl_path(split_path, scene.scene_id, im_id, gt_id),
                          paths.q0_pkl_path(split_path, scene.scene_id, im_id, gt_id),
                          scene.mask(im_id, gt_id, paths.MASK_VISIB), gt_id, obj_id)
