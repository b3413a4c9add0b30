"""One training sample: the zoomed-in input crop and its dense targets (numpy in, numpy out).

P0 is sampled at the nearest source pixel (never blended), and Q0 is recomputed from that P0
along the ray from the camera centre with the core's `q0_from_p0`, so P0, Q0 and the camera
centre stay collinear in every sample, whatever the crop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_erosion

from ..camera import camera_center_in_model
from ..gt.dzi import DZI_SCALE_RATIO, DZI_SHIFT_RATIO, zoom_box
from ..gt.selfocc import Q_AXES, channel_validity, q0_channels, q0_from_p0
from ..gt.targets import InstanceTargets
from .augment import IDENTITY, draw_background, draw_color, draw_dropout, draw_erosion
from .defaults import DEFAULT_EROSION, DEFAULT_LOSS_MASK
from .zoom import crop_image, nearest_pixels

@dataclass(frozen=True)
class SampleConfig:
    """in_res: input crop side; out_res: side of the dense outputs; augment: the strength
    (0..1) of the DZI jitter, background, colour, inversion and dropout augmentation, which
    scales each one's probability and the jitter's range (1: GDR-Net's; 0: none, as for
    evaluation, and no "output" erosion either; the "image" erosion is part of the target)."""

    in_res: int = 256
    out_res: int = 64
    augment: float = 1.0
    q_source: str = "recompute"  # or "precomputed": resample the stored Q0 instead
    loss_mask: str = DEFAULT_LOSS_MASK  # the pixels the xyz and region losses weigh (LOSS_MASKS)
    jitter: float | None = None  # the DZI jitter's own strength (0..1); None: augment's
    erosion: str = DEFAULT_EROSION  # how the loss mask loses its silhouette (EROSIONS)

    @property
    def stored_q(self) -> bool:
        """Whether samples read the stored Q0 (else it is recomputed from P0)."""
        return self.q_source == "precomputed"


def region_centers(vertices: np.ndarray, n_regions: int) -> np.ndarray:
    """(n_regions, 3) mm surface-region centres: farthest-point sampling of the vertices
    (GDR-Net's choice), started from the vertex nearest the centroid."""
    pts = np.asarray(vertices, float)
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))]
    dist = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(1, min(n_regions, len(pts))):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return pts[chosen]


def nearest_region(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(M,) index of the nearest of (R, 3) centres for (M, 3) points, mm. Brute force: for
    GDR-Net's 64 regions it is several times faster than a KD-tree query."""
    c = centers.astype(np.float32)
    d = (c * c).sum(axis=1) - 2.0 * points.astype(np.float32) @ c.T
    return np.argmin(d, axis=1)


def normalise(values: np.ndarray, lo: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Map box coordinates (..., C) in mm to [0, 1] per channel."""
    return (values - lo) / size


@dataclass(frozen=True)
class SampleObject:
    """The object a sample shows: its cuboid Ω (box_min, box_max (3,) mm) and its surface
    regions' centres (R, 3) mm."""

    box_min: np.ndarray
    box_max: np.ndarray
    regions: np.ndarray


def make_sample(rgb, K: np.ndarray, pose: tuple[np.ndarray, np.ndarray], bbox_xywh, target: InstanceTargets,
                obj: SampleObject, rng: np.random.Generator | None, cfg: SampleConfig) -> dict:
    """Build one sample as a dict of arrays (channel-first images, float32 unless noted).

    rgb: the image, (H, W, 3) uint8; K (3, 3); pose (R (3, 3), t (3,) mm) model-to-camera;
    bbox_xywh the box the crop is zoomed on.
    Keys: rgb (3, in, in) uint8, not yet augmented; color (10,), noise_seed (), erode (),
    background (3,) and dropout (cells, cells): what `augment.augment_batch` applies to the
    batch; crop_mask (in, in)
    bool, the crop's pixels on the instance's visible mask; xyz
    (3, out, out) and q (6, out, out) normalised to [0, 1] by Ω; mask_visib, mask_full,
    loss_mask (out, out), loss_mask not yet eroded; q_valid
    (6, out, out); region (out, out) int64, 1 + the surface region on the loss mask, else 0;
    uv (2, out, out) the image pixels the outputs were sampled at; R, t (m), K, center (2,),
    scale ().
    """
    height, width = rgb.shape[:2]
    R, t = pose
    box_min, box_max, regions = obj.box_min, obj.box_max, obj.regions
    strength = float(cfg.augment)
    jitter = strength if cfg.jitter is None else float(cfg.jitter)
    aug = rng if strength > 0 else None
    # DZI's jitter too: at full range it cost a 1,500-step run on the duck set 19 degrees of
    # median rotation error and 16 mm of translation, even scored on noisy boxes.
    center, scale = zoom_box(bbox_xywh, rng if strength > 0 or jitter > 0 else None, (width, height),
                             DZI_SCALE_RATIO * jitter, DZI_SHIFT_RATIO * jitter)
    crop = crop_image(rgb, center, scale, cfg.in_res)
    color, noise_seed = draw_color(aug, strength) if aug is not None else (IDENTITY.copy(), np.int64(0))

    # The output grid's source pixels; the grid rows and columns that meet the target window.
    res = cfg.out_res
    uu, vv = nearest_pixels(center, scale, res)
    u, v = uu[0], vv[:, 0]
    x1, y1, x2, y2 = target.xyxy
    grid_cols = np.flatnonzero((u >= x1) & (u <= x2))
    grid_rows = np.flatnonzero((v >= y1) & (v <= y2))
    covered = target.mask_full[np.ix_(v[grid_rows] - y1, u[grid_cols] - x1)]
    # Everything below works on the M covered pixels only, then scatters into the grid.
    r, c = np.nonzero(covered)
    gi, gj = grid_rows[r], grid_cols[c]
    rows, cols = v[gi] - y1, u[gj] - x1
    pix = gi * res + gj
    seen = target.mask_visib[rows, cols]
    seen_pix = pix[seen]
    p0 = target.p0[rows, cols].astype(np.float64)
    p0_seen = p0[seen]

    size = box_max - box_min
    # SO-Pose supervises Q0 at visible pixels only, so it is made there only.
    if cfg.stored_q and target.q6 is not None:
        q6 = target.q6[rows[seen], cols[seen]].astype(np.float64)
        q_ok = channel_validity(target.valid[rows[seen], cols[seen]])
    else:
        q0, valid = q0_from_p0(p0_seen, camera_center_in_model(R, t), box_min, box_max)
        q6, q_ok = q0_channels(q0), channel_validity(valid)
    axes = list(Q_AXES)

    n = res * res
    full, visib = np.zeros(n, bool), np.zeros(n, bool)
    full[pix], visib[seen_pix] = True, True
    xyz, q, q_valid = np.zeros((3, n), np.float32), np.zeros((6, n), np.float32), np.zeros((6, n), np.float32)
    xyz[:, pix] = normalise(p0, box_min, size).T
    q[:, seen_pix] = np.where(q_ok, normalise(q6, box_min[axes], size[axes]), 0.0).T
    q_valid[:, seen_pix] = q_ok.T
    # Region labels, like xyz, where the loss mask will weigh them; Q0 stays visible-only.
    full_loss = cfg.loss_mask == "full"
    labelled, labelled_p0 = (pix, p0) if full_loss else (seen_pix, p0_seen)
    region = np.zeros(n, np.int64)
    if len(labelled):
        region[labelled] = nearest_region(labelled_p0, regions) + 1
    grid_shape = (res, res)
    visib = visib.reshape(grid_shape)
    loss_mask = full.reshape(grid_shape) if full_loss else visib
    erode = draw_erosion(aug) if aug is not None else np.int64(0)  # drawn in either case: the same stream
    if cfg.erosion == "image":  # SO-Pose's: part of the target, so in every sample, augmented or not
        window = target.mask_full if full_loss else target.mask_visib
        kept = np.zeros(n, bool)
        kept[pix[binary_erosion(window)[rows, cols]]] = True
        loss_mask, erode = kept.reshape(grid_shape), np.int64(0)
    background = draw_background(aug, cfg.in_res, strength)
    dropout = draw_dropout(aug, color, cfg.in_res)
    # The input crop's pixels on the instance's visible mask: a new background goes elsewhere.
    ui, vi = nearest_pixels(center, scale, cfg.in_res)
    inside = (ui >= x1) & (ui <= x2) & (vi >= y1) & (vi <= y2)
    crop_mask = np.zeros(ui.shape, bool)
    crop_mask[inside] = target.mask_visib[vi[inside] - y1, ui[inside] - x1]
    # The source pixels themselves: P0 lies exactly on their rays (2D consistency holds at GT).
    uv = np.empty((2, res, res), np.float32)
    uv[0], uv[1] = uu, vv
    f32 = np.float32
    return {
        "rgb": crop,  # uint8: 4x less to ship from workers than float32
        "color": color,
        "noise_seed": noise_seed,
        "xyz": xyz.reshape(3, *grid_shape),
        "q": q.reshape(6, *grid_shape),
        "q_valid": q_valid.reshape(6, *grid_shape),
        "mask_visib": visib.astype(f32),
        "mask_full": full.reshape(grid_shape).astype(f32),
        "loss_mask": loss_mask.astype(f32),  # eroded on the batch by `erode` pixels
        "erode": erode,
        "background": background,
        "dropout": dropout,
        "crop_mask": crop_mask,
        "region": region.reshape(grid_shape),
        "uv": uv,
        "R": R.astype(f32),
        "t": (t / 1000.0).astype(f32),
        "K": K.astype(f32),
        "center": center.astype(f32),
        "scale": np.float32(scale),
    }
