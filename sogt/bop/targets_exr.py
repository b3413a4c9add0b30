"""sogt's own target layout: one EXR per instance over its crop.

Channels: P.X P.Y P.Z (P0, model frame, mm), Qx.y Qx.z Qy.x Qy.z Qz.x Qz.y (Q0, mm),
valid.x valid.y valid.z (per-plane Q0 validity), mask.full, mask.visib. The EXR dataWindow
is the crop (inclusive x1, y1, x2, y2) inside a displayWindow of the whole image, so the crop
needs no side file. Header: sogt_obj_id, sogt_scene_id, sogt_im_id, sogt_gt_id, sogt_units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import Imath
import OpenEXR

from ..errors import SogtError
from ..fileio import MAX_TARGET_BYTES, atomic_path, regular_file
from ..gt.selfocc import Q_CHANNELS
from ..gt.targets import InstanceTargets

P_CHANNELS = ("P.X", "P.Y", "P.Z")
VALID_CHANNELS = ("valid.x", "valid.y", "valid.z")
MASK_CHANNELS = ("mask.full", "mask.visib")
FLOAT_TYPES = {"float32": np.float32, "float16": np.float16}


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


PARTS = {"p0": P_CHANNELS, "q6": Q_CHANNELS, "valid": VALID_CHANNELS,
         "mask_full": ("mask.full",), "mask_visib": ("mask.visib",)}
_FLOAT = Imath.PixelType(Imath.PixelType.FLOAT)


def read_target_exr(path: str | Path, parts=tuple(PARTS)) -> InstanceTargets:
    """Read a target EXR as InstanceTargets (with its image_size), with the requested parts
    among "p0", "q6", "valid", "mask_full", "mask_visib" (the others are None) and the float
    arrays in the type they were written in; its header's obj_id and gt_id, and units "mm".

    Reading only the parts needed (the trainer needs P0 and the masks) saves about half of
    the time: OpenEXR then converts only those channels.
    """
    path = regular_file(path, "target", MAX_TARGET_BYTES)
    try:
        exr = OpenEXR.InputFile(str(path))
        try:
            header = exr.header()
            names = [n for part in parts for n in PARTS[part]]
            # One call for all channels (one decode), as float32; halves convert exactly.
            raw = exr.channels(names, _FLOAT)
        finally:
            exr.close()
        box = header["dataWindow"]
        shape = (box.max.y - box.min.y + 1, box.max.x - box.min.x + 1)
        ch = {n: np.frombuffer(b, np.float32).reshape(shape) for n, b in zip(names, raw)}
        written = {n: np.float16 if str(header["channels"][n].type) == "HALF" else np.float32
                   for n in (PARTS[part][0] for part in parts)}
        display = header["displayWindow"]
        units = header.get("sogt_units", b"").decode()
        ids = {k: int(header[f"sogt_{k}"]) for k in ("obj_id", "gt_id")}
    except Exception:
        raise SogtError(f"cannot read target EXR {path}") from None
    if units != "mm":
        raise SogtError(f"target EXR {path} is not in mm (sogt_units {units!r})")
    if not (display.min.x == display.min.y == 0 and 0 <= box.min.x <= box.max.x <= display.max.x
            and 0 <= box.min.y <= box.max.y <= display.max.y):
        raise SogtError(f"target EXR {path}: its crop [{box.min.x}, {box.min.y}, {box.max.x}, {box.max.y}] "
                        f"lies outside its {display.max.x + 1}x{display.max.y + 1} image")
    out: dict = {}
    for part in parts:
        stack = [ch[n] for n in PARTS[part]]
        if part in ("p0", "q6"):
            out[part] = np.stack(stack, axis=-1).astype(written[PARTS[part][0]], copy=False)
        elif part == "valid":
            out[part] = np.stack(stack, axis=-1) > 0.5
        else:
            out[part] = stack[0] > 0.5
    return InstanceTargets(ids["gt_id"], ids["obj_id"], [box.min.x, box.min.y, box.max.x, box.max.y],
                           out.get("p0"), out.get("mask_full"), out.get("mask_visib"), q6=out.get("q6"),
                           valid=out.get("valid"), image_size=(display.max.x + 1, display.max.y + 1))
