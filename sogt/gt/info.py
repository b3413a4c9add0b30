"""BOP gt_info and crop windows, following bop_toolkit's scripts/calc_gt_info.py exactly."""

from __future__ import annotations

import numpy as np

NO_BOX = [-1, -1, -1, -1]


def bbox_xywh(u: np.ndarray, v: np.ndarray) -> list[int]:
    """[x, y, w, h] of pixel coordinates (N,), (N,), with w = x_max − x_min (no +1), as BOP."""
    if len(u) == 0:
        return list(NO_BOX)
    x0, y0 = int(np.min(u)), int(np.min(v))
    return [x0, y0, int(np.max(u)) - x0, int(np.max(v)) - y0]


def crop_xyxy(u: np.ndarray, v: np.ndarray) -> list[int] | None:
    """Inclusive [x1, y1, x2, y2] of pixels (N,), (N,), as GDR-Net's xyz_crop; None if empty."""
    if len(u) == 0:
        return None
    return [int(np.min(u)), int(np.min(v)), int(np.max(u)), int(np.max(v))]


def in_image(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N,) bool: pixel (u, v) lies inside a width x height image."""
    return (u >= 0) & (u < width) & (v >= 0) & (v < height)


def gt_info(
    full_u: np.ndarray,
    full_v: np.ndarray,
    visib_u: np.ndarray,
    visib_v: np.ndarray,
    width: int,
    height: int,
    depth_valid: np.ndarray | None = None,
) -> dict:
    """One scene_gt_info entry.

    full_u, full_v: (N,) pixels of the whole silhouette, including the part outside the
    image (BOP measures it on a 3x canvas); visib_u, visib_v: (M,) visible pixels in the
    image; depth_valid: (H, W) bool where the depth image is non-zero (None: everywhere).
    """
    full_u, full_v = np.asarray(full_u), np.asarray(full_v)
    inside = in_image(full_u, full_v, width, height)
    px_all = int(len(full_u))
    if depth_valid is None:
        px_valid = int(inside.sum())
    else:
        px_valid = int(np.count_nonzero(depth_valid[full_v[inside], full_u[inside]]))
    px_visib = int(len(visib_u))
    return {
        "bbox_obj": bbox_xywh(full_u, full_v) if px_visib > 0 else list(NO_BOX),
        "bbox_visib": bbox_xywh(visib_u, visib_v) if px_visib > 0 else list(NO_BOX),
        "px_count_all": px_all,
        "px_count_valid": px_valid,
        "px_count_visib": px_visib,
        "visib_fract": px_visib / px_all if px_all > 0 else 0.0,
    }
