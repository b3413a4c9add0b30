"""The exact pickles that SO-Pose's and GDR-Net's loaders read.

xyz_crop/{scene:06d}/{im:06d}_{gt:06d}-xyz.pkl = {"xyz_crop": float16 (h, w, 3), "xyxy"}
Q0/{scene:06d}/{im:06d}_{gt:06d}-Q0.pkl = {"occ_crop": float32 (h, w, 6), "xyxy"}
Both in metres, xyxy inclusive (the loaders paste into full[y1:y2+1, x1:x2+1]),
the Q0 crop in the xyz crop's window, Q0 only at visible pixels and 0 where invalid.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from ..errors import SogtError
from ..fileio import write_bytes

MM_TO_M = 1e-3


def xyz_pkl_path(split_path: Path, scene_id: int, im_id: int, gt_id: int) -> Path:
    return Path(split_path) / "xyz_crop" / f"{scene_id:06d}" / f"{im_id:06d}_{gt_id:06d}-xyz.pkl"


def q0_pkl_path(split_path: Path, scene_id: int, im_id: int, gt_id: int) -> Path:
    return Path(split_path) / "Q0" / f"{scene_id:06d}" / f"{im_id:06d}_{gt_id:06d}-Q0.pkl"


def write_sopose_pickles(
    xyz_path: Path, q0_path: Path, xyxy: list[int], p0_mm: np.ndarray, q6_mm: np.ndarray
) -> None:
    """Write both pickles atomically. p0_mm (h, w, 3) over the full mask, q6_mm (h, w, 6)
    already zero outside the visible, valid pixels; both in mm, converted to metres here."""
    xyxy = [int(a) for a in xyxy]
    xyz = {"xyz_crop": (p0_mm * MM_TO_M).astype(np.float16), "xyxy": xyxy}
    occ = {"occ_crop": (q6_mm * MM_TO_M).astype(np.float32), "xyxy": xyxy}
    write_bytes(xyz_path, pickle.dumps(xyz, protocol=4))
    write_bytes(q0_path, pickle.dumps(occ, protocol=4))


def read_pickle(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        raise SogtError(f"missing {path}") from None
    except Exception:
        raise SogtError(f"cannot read pickle {path}") from None
