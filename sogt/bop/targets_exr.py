"""sogt's own target layout: one EXR per instance over its crop.

Channels: P.X P.Y P.Z (P0, model frame, mm), Qx.y Qx.z Qy.x Qy.z Qz.x Qz.y (Q0, mm),
valid.x valid.y valid.z (per-plane Q0 validity), mask.full, mask.visib. The EXR dataWindow
is the crop (inclusive x1, y1, x2, y2) inside a displayWindow of the whole image, so the crop
needs no side file. Header: sogt_obj_id, sogt_scene_id, sogt_im_id, sogt_gt_id, sogt_units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from ..errors import SogtError
from ..fileio import atomic_path
from ..gt.selfocc import Q_CHANNELS

P_CHANNELS = ("P.X", "P.Y", "P.Z")
VALID_CHANNELS = ("valid.x", "valid.y", "valid.z")
MASK_CHANNELS = ("mask.full", "mask.visib")
FLOAT_TYPES = {"float32": np.float32, "float16": np.float16}


def target_exr_path(scene_dir: Path, im_id: int, gt_id: int) -> Path:
    return Path(scene_dir) / "targets" / f"{im_id:06d}_{gt_id:06d}.exr"


def write_target_exr(
    path: str | Path,
    xyxy: list[int],
    image_size: tuple[int, int],
    p0: np.ndarray,
    q6: np.ndarray,
    valid: np.ndarray,
    mask_full: np.ndarray,
    mask_visib: np.ndarray,
    ids: dict,
    dtype: str = "float32",
) -> None:
    """Write one instance's targets atomically.

    xyxy: inclusive crop in image pixels; image_size: (width, height); p0 (h, w, 3) mm;
    q6 (h, w, 6) mm in SO-Pose order; valid (h, w, 3) bool; masks (h, w) bool, where
    h = y2 - y1 + 1 and w = x2 - x1 + 1. ids: obj_id, scene_id, im_id, gt_id.
    """
    ftype = FLOAT_TYPES[dtype]
    channels = {}
    for c, name in enumerate(P_CHANNELS):
        channels[name] = np.ascontiguousarray(p0[..., c], dtype=ftype)
    for c, name in enumerate(Q_CHANNELS):
        channels[name] = np.ascontiguousarray(q6[..., c], dtype=ftype)
    for c, name in enumerate(VALID_CHANNELS):
        channels[name] = np.ascontiguousarray(valid[..., c], dtype=np.float16)
    channels["mask.full"] = np.ascontiguousarray(mask_full, dtype=np.float16)
    channels["mask.visib"] = np.ascontiguousarray(mask_visib, dtype=np.float16)
    x1, y1, x2, y2 = (int(a) for a in xyxy)
    width, height = image_size
    header = {
        "compression": OpenEXR.RLE_COMPRESSION,  # 4% larger than ZIP, 1.6x faster to write
        "type": OpenEXR.scanlineimage,
        "dataWindow": (np.array([x1, y1], np.int32), np.array([x2, y2], np.int32)),
        "displayWindow": (np.array([0, 0], np.int32), np.array([width - 1, height - 1], np.int32)),
        "sogt_units": "mm",
        "sogt_frame": "model",
    }
    for key in ("obj_id", "scene_id", "im_id", "gt_id"):
        header[f"sogt_{key}"] = int(ids[key])
    with atomic_path(path) as tmp:
        try:
            with OpenEXR.File(header, channels) as exr:
                exr.write(str(tmp))
        except Exception as exc:
            raise SogtError(f"cannot write {path}: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None


def read_target_exr(path: str | Path) -> dict:
    """Read a target EXR: {"xyxy", "image_size", "p0", "q6", "valid", "mask_full",
    "mask_visib", "obj_id", "scene_id", "im_id", "gt_id", "units"} with arrays as written."""
    path = Path(path)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            # Copies: the File's header and pixels die with the context.
            header = dict(exr.header())
            ch = {k: np.array(v.pixels) for k, v in exr.channels().items()}
    except Exception:
        raise SogtError(f"cannot read target EXR {path}") from None
    (x1, y1), (x2, y2) = header["dataWindow"]
    (_, _), (w1, h1) = header["displayWindow"]
    return {
        "xyxy": [int(x1), int(y1), int(x2), int(y2)],
        "image_size": (int(w1) + 1, int(h1) + 1),
        "p0": np.stack([ch[n] for n in P_CHANNELS], axis=-1),
        "q6": np.stack([ch[n] for n in Q_CHANNELS], axis=-1),
        "valid": np.stack([ch[n] for n in VALID_CHANNELS], axis=-1) > 0.5,
        "mask_full": ch["mask.full"] > 0.5,
        "mask_visib": ch["mask.visib"] > 0.5,
        "units": header.get("sogt_units"),
        **{k: int(header[f"sogt_{k}"]) for k in ("obj_id", "scene_id", "im_id", "gt_id")},
    }
