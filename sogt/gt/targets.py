"""Per-instance training targets over a crop: P0, Q0, validity and both masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .info import crop_xyxy, in_image, mask_bounds, rows_where


@dataclass
class InstanceTargets:
    """Targets of one instance over its crop (inclusive xyxy, image pixels): the one record
    of them from the GT pass through the target files to the trainer.

    p0 (h, w, 3) mm over the full mask; mask_full, mask_visib (h, w) bool; q6 (h, w, 6) mm
    and valid (h, w, 3) bool, Q0 and its per-plane validity (None where not read); iou: the
    cast silhouette against a given mask, when one was given; image_size: (width, height) of
    the image the crop lies in, when known.
    """

    gt_id: int
    obj_id: int
    xyxy: list[int]
    p0: np.ndarray
    mask_full: np.ndarray
    mask_visib: np.ndarray
    q6: np.ndarray | None = None
    valid: np.ndarray | None = None
    iou: float | None = None
    image_size: tuple[int, int] | None = None


def instance_targets(
    gt_id: int,
    obj_id: int,
    u: np.ndarray,
    v: np.ndarray,
    p0: np.ndarray,
    q6: np.ndarray,
    valid: np.ndarray,
    visible: np.ndarray,
) -> InstanceTargets | None:
    """Targets from an instance's amodal hits.

    u, v (N,) pixels, p0 (N, 3) mm, q6 (N, 6) mm and valid (N, 3) bool of the object cast
    alone (`q0_from_p0`'s Q0 as channels; pixels outside the image are dropped); visible
    (H, W) bool, the pixels where this instance is the first hit (its shape is the image's).
    The crop is the full mask's box; None if it is empty.
    """
    height, width = visible.shape
    u, v, p0, q6, valid = rows_where(in_image(u, v, width, height), u, v, p0, q6, valid)
    xyxy = crop_xyxy(u, v)
    if xyxy is None:
        return None
    x1, y1, x2, y2 = xyxy
    h, w = y2 - y1 + 1, x2 - x1 + 1
    # Flat indices into the crop: numpy scatters by one index array faster than by pairs.
    at = (v - y1) * w + (u - x1)
    full = np.zeros(h * w, bool)
    full[at] = True
    full = full.reshape(h, w)
    visib = visible[y1:y2 + 1, x1:x2 + 1] & full
    p0_img = _scattered_rows(p0, at, h * w)
    q6_img = _scattered_rows(q6, at, h * w)
    valid_img = _scattered_rows(valid, at, h * w)
    return InstanceTargets(gt_id, obj_id, xyxy, p0_img.reshape(h, w, 3), full, visib, q6=q6_img.reshape(h, w, 6),
                           valid=valid_img.reshape(h, w, 3), image_size=(width, height))


def window_targets(hits, k: int, gt_id: int, obj_id: int, visible: np.ndarray, width: int, height: int,
                   bounds: tuple | None = None) -> InstanceTargets | None:
    """`instance_targets` of instance k of a frame cast in dense windows (a
    `render.raycast.FrameHits` with Q0): the crop is the box of its hits in the image, and
    its P0, Q0 and validity are slices of the window (zeros where the ray misses). visible
    (H, W) bool: where this instance is the first hit; bounds: `mask_bounds` of its hit
    window when known. None if no ray hits in the image."""
    box, _ = hits.window(k)
    if box is None:
        return None
    hit = hits.hit_window(k)
    inside = bounds if bounds is not None else mask_bounds(hit)
    if inside is None:
        return None
    c0, r0, c1, r1 = inside
    x1, y1, x2, y2 = c0 + box[0], r0 + box[1], c1 + box[0], r1 + box[1]
    crop = (slice(r0, r1 + 1), slice(c0, c1 + 1))
    # (h, w, C) views of the window's columns: a writer copies out the channels it needs.
    view = lambda columns: hits.cells(columns, k)[crop]  # noqa: E731
    full = hit[crop].copy()
    visib = visible[y1:y2 + 1, x1:x2 + 1] & full
    return InstanceTargets(gt_id, obj_id, [x1, y1, x2, y2], view(hits.p0_cells), full, visib,
                           q6=view(hits.q6_cells), valid=view(hits.valid_cells), image_size=(width, height))


def _scattered_rows(rows: np.ndarray, at: np.ndarray, size: int) -> np.ndarray:
    """(size, C) zeros with rows (N, C) placed at indices at (N,): each row moved as one
    opaque item, which numpy scatters about twice as fast as C separate numbers."""
    rows = np.ascontiguousarray(rows)
    out = np.zeros((size, rows.shape[1]), rows.dtype)
    item = np.dtype((np.void, rows.shape[1] * rows.itemsize))
    out.view(item).reshape(-1)[at] = rows.view(item).reshape(-1)
    return out


def mask_iou(given: np.ndarray, target: InstanceTargets) -> float:
    """IoU of a whole-image mask (H, W) with the instance's cast silhouette."""
    x1, y1, x2, y2 = target.xyxy
    inter = np.count_nonzero(given[y1:y2 + 1, x1:x2 + 1] & target.mask_full)
    union = np.count_nonzero(given) + np.count_nonzero(target.mask_full) - inter
    return inter / union if union else 1.0
