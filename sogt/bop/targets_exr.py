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
from ..fileio import MAX_TARGET_BYTES, atomic_path, regular_file
from ..gt.selfocc import Q_CHANNELS
from ..gt.targets import InstanceTargets

P_CHANNELS = ("P.X", "P.Y", "P.Z")
VALID_CHANNELS = ("valid.x", "valid.y", "valid.z")
MASK_CHANNELS = ("mask.full", "mask.visib")
FLOAT_TYPES = {"float32": np.float32, "float16": np.float16}


def write_target_exr(path: str | Path, target: InstanceTargets, image_size: tuple[int, int], scene_id: int,
                     im_id: int, dtype: str = "float32") -> None:
    """Write one instance's targets atomically: its crop (xyxy, inclusive image pixels), P0,
    Q0 (SO-Pose's order) and its validity, both masks, and its ids in the header.
    image_size: (width, height) of the image the crop lies in."""
    ftype = FLOAT_TYPES[dtype]
    p0, q6, valid, mask_full, mask_visib = target.p0, target.q6, target.valid, target.mask_full, target.mask_visib
    # Two channel-first copies, whose planes are the channels (one copy per channel was 5% of
    # `sogt targets`' time).
    floats = np.moveaxis(np.concatenate([p0, q6], axis=-1), -1, 0).astype(ftype, order="C")
    halves = np.moveaxis(np.concatenate([valid, mask_full[..., None], mask_visib[..., None]], axis=-1), -1, 0)
    halves = halves.astype(np.float16, order="C")
    channels = dict(zip(P_CHANNELS + Q_CHANNELS, floats))
    channels.update(zip(VALID_CHANNELS + MASK_CHANNELS, halves))
    x1, y1, x2, y2 = (int(a) for a in target.xyxy)
    width, height = image_size
    header = {
        "compression": OpenEXR.RLE_COMPRESSION,  # 4% larger than ZIP, 1.6x faster to write
        "type": OpenEXR.scanlineimage,
        "dataWindow": (np.array([x1, y1], np.int32), np.array([x2, y2], np.int32)),
        "displayWindow": (np.array([0, 0], np.int32), np.array([width - 1, height - 1], np.int32)),
        "sogt_units": "mm",
        "sogt_frame": "model",
    }
    ids = {"obj_id": target.obj_id, "scene_id": scene_id, "im_id": im_id, "gt_id": target.gt_id}
    for key, value in ids.items():
        header[f"sogt_{key}"] = int(value)
    with atomic_path(path) as tmp:
        try:
            with OpenEXR.File(header, channels) as exr:
                exr.write(str(tmp))
        except Exception as exc:
            raise SogtError(f"cannot write {path}: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None


PARTS = {"p0": P_CHANNELS, "q6": Q_CHANNELS, "valid": VALID_CHANNELS,
         "mask_full": ("mask.full",), "mask_visib": ("mask.visib",)}


def read_target_exr(path: str | Path, parts=tuple(PARTS)) -> InstanceTargets:
    """Read a target EXR as InstanceTargets (with its image_size), with the requested parts
    among "p0", "q6", "valid", "mask_full", "mask_visib" (the others are None) and the float
    arrays in the type they were written in; its header's obj_id and gt_id, and units "mm".

    Read with OpenEXR's pybind11 API (`OpenEXR.File`), which raises on a corrupt file where
    the older `InputFile` binding crashed the process (tests/e2e/test_fuzz.py found a flipped
    byte in an attribute's name that did). It decodes every channel, as fast at these crop
    sizes as the older binding's read of the three the trainer needs.
    """
    path = regular_file(path, "target", MAX_TARGET_BYTES)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:  # its header empties on closing
            header = exr.header()
            ch = {n: c.pixels for n, c in exr.channels().items()}
            (x1, y1), (x2, y2) = (tuple(int(v) for v in corner) for corner in header["dataWindow"])
            (d0x, d0y), (d1x, d1y) = (tuple(int(v) for v in corner) for corner in header["displayWindow"])
            units = header.get("sogt_units", "")
            ids = {k: int(header[f"sogt_{k}"]) for k in ("obj_id", "gt_id")}
    except Exception:
        raise SogtError(f"cannot read target EXR {path}") from None
    if units != "mm":
        raise SogtError(f"target EXR {path} is not in mm (sogt_units {units!r})")
    if not (d0x == d0y == 0 and 0 <= x1 <= x2 <= d1x and 0 <= y1 <= y2 <= d1y):
        raise SogtError(f"target EXR {path}: its crop [{x1}, {y1}, {x2}, {y2}] lies outside its {d1x + 1}x{d1y + 1} image")
    shape = (y2 - y1 + 1, x2 - x1 + 1)
    for name in (n for part in parts for n in PARTS[part]):
        if name not in ch or ch[name].shape != shape or ch[name].dtype not in (np.float16, np.float32):
            raise SogtError(f"target EXR {path} lacks the channel {name} of its crop, as float")
    out: dict = {}
    for part in parts:
        stack = [ch[n] for n in PARTS[part]]
        if part in ("p0", "q6"):
            out[part] = np.stack(stack, axis=-1)
        elif part == "valid":
            out[part] = np.stack(stack, axis=-1) > 0.5
        else:
            out[part] = stack[0] > 0.5
    return InstanceTargets(ids["gt_id"], ids["obj_id"], [x1, y1, x2, y2], out.get("p0"), out.get("mask_full"),
                           out.get("mask_visib"), q6=out.get("q6"), valid=out.get("valid"),
                           image_size=(d1x + 1, d1y + 1))
