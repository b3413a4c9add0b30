"""COCO run-length encoding of binary masks, as bop_toolkit's pycoco_utils writes it."""

from __future__ import annotations

import numpy as np


def binary_mask_to_rle(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE {"counts": [...], "size": [h, w]} of an (H, W) bool mask,
    in column-major order, starting with a run of zeros (possibly empty)."""
    flat = np.asarray(mask, dtype=bool).ravel(order="F")
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts
    return {"counts": counts, "size": [int(mask.shape[0]), int(mask.shape[1])]}


def rle_to_binary_mask(rle: dict) -> np.ndarray:
    """The (H, W) bool mask of an uncompressed COCO RLE."""
    h, w = rle["size"]
    values = np.zeros(len(rle["counts"]), dtype=bool)
    values[1::2] = True
    return np.repeat(values, rle["counts"]).reshape((h, w), order="F")
