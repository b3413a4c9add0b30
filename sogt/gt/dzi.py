"""Dynamic zoom-in (DZI, CDPN/GDR-Net) windows: the square crops around each object that a
trainer sees, and the pixels they cover. The trainer crops with them (`train.zoom`); the
renderer puts more samples in them, or only on the objects in them (`render.sampling`)."""

from __future__ import annotations

import numpy as np

# GDR-Net's defaults.
DZI_SCALE_RATIO = 0.25
DZI_SHIFT_RATIO = 0.25
DZI_PAD_SCALE = 1.5


def zoom_box(bbox_xywh, rng: np.random.Generator | None, image_wh: tuple[int, int],
             scale_ratio: float = DZI_SCALE_RATIO, shift_ratio: float = DZI_SHIFT_RATIO,
             pad_scale: float = DZI_PAD_SCALE) -> tuple[np.ndarray, float]:
    """(center (2,) pixels, scale pixels) of a square crop around bbox (x, y, w, h).

    With rng, the centre moves by up to shift_ratio x (w, h) and the side by up to
    scale_ratio, uniformly (GDR-Net's 'uniform' DZI); without, the crop is centred.
    The side is pad_scale x max(w, h), at most the image's larger side. The box is then
    snapped to whole pixels (moving it by at most half a pixel): `scale` is an integer and
    the crop's first pixel, center - (scale - 1) / 2, too, so the crop is a plain resize.
    """
    x, y, w, h = (float(a) for a in bbox_xywh)
    center = np.array([x + w / 2.0, y + h / 2.0])
    size = max(w, h, 1.0)
    if rng is not None:
        s = 1.0 + scale_ratio * (2.0 * rng.random() - 1.0)
        shift = shift_ratio * (2.0 * rng.random(2) - 1.0)
        center = center + np.array([w, h]) * shift
        size *= s
    side = max(1, int(round(min(size * pad_scale, max(image_wh)))))
    first = np.floor(center - (side - 1) / 2.0 + 0.5)
    return first + (side - 1) / 2.0, float(side)


def window_pixels(boxes_xywh, image_wh: tuple[int, int], pad_scale: float = DZI_PAD_SCALE) -> np.ndarray:
    """Flat indices v * W + u (ascending, uint32) of the pixels inside any centred DZI window
    (`zoom_box` without jitter) of the (x, y, w, h) boxes; boxes with w or h below 0 (BOP's
    [-1, -1, -1, -1]) have none."""
    width, height = image_wh
    inside = np.zeros((height, width), bool)
    for box in boxes_xywh:
        if min(box[2], box[3]) < 0:
            continue
        center, side = zoom_box(box, None, image_wh, pad_scale=pad_scale)
        x0, y0 = (int(c) for c in center - (side - 1) / 2.0)
        inside[max(y0, 0):max(y0 + int(side), 0), max(x0, 0):max(x0 + int(side), 0)] = True
    return np.flatnonzero(inside).astype(np.uint32)


def object_pixels(masks, margin: int) -> np.ndarray:
    """Flat indices (ascending, uint32) of the pixels within `margin` pixels (a square) of any
    of the (H, W) bool masks: the objects a trainer's crops centre on, and their edges."""
    from scipy.ndimage import binary_dilation

    masks = list(masks)
    if not masks:
        return np.zeros(0, np.uint32)
    union = np.logical_or.reduce(masks)
    if margin > 0:
        union = binary_dilation(union, np.ones((2 * margin + 1, 2 * margin + 1), bool))
    return np.flatnonzero(union).astype(np.uint32)
