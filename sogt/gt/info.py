"""BOP gt_info and crop windows, following bop_toolkit's scripts/calc_gt_info.py exactly."""

from __future__ import annotations

import numpy as np

NO_BOX = [-1, -1, -1, -1]


def bbox_xywh(u: np.ndarray, v: np.ndarray) -> list[int]:
    """[x, y, w, h] of pixel coordinates (N,), (N,), with w = x_max − x_min (no +1), as BOP."""
    return _boxes(np.zeros(len(u), np.int64), np.asarray(u, np.int64), np.asarray(v, np.int64), 1)[0]


def crop_xyxy(u: np.ndarray, v: np.ndarray) -> list[int] | None:
    """Inclusive [x1, y1, x2, y2] of pixels (N,), (N,), as GDR-Net's xyz_crop; None if empty."""
    if len(u) == 0:
        return None
    return [int(np.min(u)), int(np.min(v)), int(np.max(u)), int(np.max(v))]


def in_image(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N,) bool: pixel (u, v) lies inside a width x height image."""
    return (u >= 0) & (u < width) & (v >= 0) & (v < height)


def rows_where(keep: np.ndarray, *arrays: np.ndarray) -> tuple:
    """The rows of each array where keep (N,) is True; the arrays themselves when it is True
    everywhere, as it mostly is for the caster's hits, sparing the copies."""
    return arrays if keep.all() else tuple(a[keep] for a in arrays)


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
    one = lambda u: np.zeros(len(u), np.int64)  # noqa: E731
    return gt_infos((one(full_u), full_u, full_v), (one(visib_u), visib_u, visib_v), 1, width, height,
                    depth_valid)[0]


def gt_infos(full: tuple, visib: tuple, n: int, width: int, height: int,
             depth_valid: np.ndarray | None = None) -> list[dict]:
    """The scene_gt_info entries of n instances at once.

    full = (inst, u, v): (N,) arrays, every silhouette pixel of instance inst, including the
    part outside the image; visib = (inst, u, v): (M,) visible pixels in the image; both
    grouped into runs by instance (an instance may have several runs). depth_valid as in
    `gt_info`.
    """
    full_k, full_u, full_v = (np.asarray(a) for a in full)
    visib_k, visib_u, visib_v = (np.asarray(a) for a in visib)
    inside = in_image(full_u, full_v, width, height)
    if depth_valid is not None:
        inside[inside] = depth_valid[full_v[inside], full_u[inside]]
    px_all = np.bincount(full_k, minlength=n)
    px_valid = np.bincount(full_k[inside], minlength=n)
    px_visib = np.bincount(visib_k, minlength=n)
    box_obj, box_visib = _boxes(full_k, full_u, full_v, n), _boxes(visib_k, visib_u, visib_v, n)
    return [{
        "bbox_obj": box_obj[k] if px_visib[k] > 0 else list(NO_BOX),
        "bbox_visib": box_visib[k] if px_visib[k] > 0 else list(NO_BOX),
        "px_count_all": int(px_all[k]),
        "px_count_valid": int(px_valid[k]),
        "px_count_visib": int(px_visib[k]),
        "visib_fract": float(px_visib[k] / px_all[k]) if px_all[k] > 0 else 0.0,
    } for k in range(n)]


def _boxes(inst: np.ndarray, u: np.ndarray, v: np.ndarray, n: int) -> list:
    """bbox_xywh of each of n instances from pixels grouped into runs by instance."""
    boxes = [list(NO_BOX) for _ in range(n)]
    if len(inst) == 0:
        return boxes
    starts = np.flatnonzero(np.r_[True, inst[1:] != inst[:-1]])
    lo = np.full((2, n), np.iinfo(np.int64).max)
    hi = np.full((2, n), np.iinfo(np.int64).min)
    # A reduction per run, then over the few runs of each instance.
    for axis, c in enumerate((u, v)):
        np.minimum.at(lo[axis], inst[starts], np.minimum.reduceat(c, starts))
        np.maximum.at(hi[axis], inst[starts], np.maximum.reduceat(c, starts))
    for k in np.unique(inst[starts]).tolist():
        boxes[k] = [int(lo[0, k]), int(lo[1, k]), int(hi[0, k] - lo[0, k]), int(hi[1, k] - lo[1, k])]
    return boxes


def mask_bounds(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x_min, y_min, x_max, y_max) of a (h, w) bool mask's True pixels, inclusive; None if none."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def window_gt_infos(hits, visib: np.ndarray, wanted: list[int], bounds: list) -> list[dict]:
    """`gt_infos` of the instances `wanted` from a frame cast in dense windows (the
    silhouette: the window's hits and the margin's), their visible masks (n, H, W), which lie
    inside their windows, and `mask_bounds` of each one's hit window (None: no hit)."""
    infos = []
    for row, k in enumerate(wanted):
        box, _ = hits.window(k)
        margin = hits.margin_of(k)
        mu, mv = hits.margin_u[margin], hits.margin_v[margin]
        px_in = px_visib = 0
        if box is not None:
            seen = visib[row, box[1]:box[3], box[0]:box[2]]
            px_in, px_visib = int(np.count_nonzero(hits.hit_window(k))), int(np.count_nonzero(seen))
        px_all = px_in + len(mu)
        box_obj = box_visib = list(NO_BOX)
        if px_visib > 0:
            b = bounds[row]
            lo, hi = [(b[0] + box[0], b[1] + box[1])], [(b[2] + box[0], b[3] + box[1])]
            if len(mu):
                lo.append((int(mu.min()), int(mv.min())))
                hi.append((int(mu.max()), int(mv.max())))
            (x0, y0), (x1, y1) = np.min(lo, axis=0).tolist(), np.max(hi, axis=0).tolist()
            box_obj = [x0, y0, x1 - x0, y1 - y0]
            x0, y0, x1, y1 = mask_bounds(seen)
            box_visib = [x0 + box[0], y0 + box[1], x1 - x0, y1 - y0]
        infos.append({
            "bbox_obj": box_obj,
            "bbox_visib": box_visib,
            "px_count_all": px_all,
            "px_count_valid": px_in,
            "px_count_visib": px_visib,
            "visib_fract": float(px_visib / px_all) if px_all > 0 else 0.0,
        })
    return infos
