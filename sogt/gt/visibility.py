"""First-hit visibility among instances: the exact instance-id map, no depth tolerance."""

from __future__ import annotations

import numpy as np

from .info import in_image, rows_where


def first_hit(
    inst: np.ndarray, u: np.ndarray, v: np.ndarray, depth: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve per-instance hits into the frame's nearest surface.

    inst, u, v: (N,) int instance index and pixel of each hit, grouped by instance, each
    instance hitting a pixel at most once (as RayCaster.cast_frame returns them); hits outside
    the image are ignored. depth: (N,) distance along the same pixel ray (camera Z, mm).

    Returns ids (H, W) int32, the nearest instance per pixel or -1, and depth (H, W) float64
    of that hit (0 where none). Ties go to the lower instance index.
    """
    inst, u, v, depth = (np.asarray(a) for a in (inst, u, v, depth))
    k, u, v, d = rows_where(in_image(u, v, width, height), inst, u, v, depth)
    pix = v.astype(np.int64) * width + u
    ids = np.full(height * width, -1, dtype=np.int32)
    zmap = np.full(height * width, np.inf)
    # A z-buffer, one instance at a time: each instance hits a pixel at most once, so a
    # vectorised compare-and-assign per instance is exact; strict < keeps ties with the first.
    bounds = np.flatnonzero(np.diff(k)) + 1
    for start, stop in zip(np.r_[0, bounds], np.r_[bounds, len(k)]) if len(k) else ():
        p, z = pix[start:stop], d[start:stop]
        nearer = z < zmap[p]
        zmap[p[nearer]] = z[nearer]
        ids[p[nearer]] = k[start]
    zmap[ids < 0] = 0.0
    return ids.reshape(height, width), zmap.reshape(height, width)


def instance_masks(
    inst: np.ndarray, u: np.ndarray, v: np.ndarray, ids: np.ndarray, wanted: list[int], width: int, height: int,
    margin: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    """Full and visible masks of the instances `wanted` (ascending), from every instance's hits.

    inst, u, v: (N,) hits grouped by instance, as for `first_hit` (any outside the image count
    towards the silhouette only); ids (H, W) its first-hit map. margin: optional (inst, u, v)
    of further hits outside the image (`FrameHits.margin`). Returns full, visib
    (len(wanted), H, W) bool in the order of `wanted`, and for `gt_infos` the silhouette
    pixels (row, u, v), margin included, and the visible pixels (row, u, v), each grouped
    into runs by row.
    """
    parts = [(inst, u, v)] + ([margin] if margin is not None else [])
    size = max([int(p[0].max(initial=-1)) for p in parts] + [max(wanted, default=-1)]) + 1
    row = np.full(size, -1, np.int64)
    row[wanted] = np.arange(len(wanted))

    def rows_of_wanted(inst, u, v):  # (row, u, v) of the hits of wanted instances
        r = row[inst]
        return rows_where(r >= 0, r, u, v)

    r, u, v = rows_of_wanted(inst, u, v)
    ri, ui, vi = rows_where(in_image(u, v, width, height), r, u, v)
    silhouette = (r, u, v)
    if margin is not None and len(margin[0]):
        silhouette = tuple(np.concatenate(c) for c in zip(silhouette, rows_of_wanted(*margin)))
    pixel = vi.astype(np.int64) * width + ui
    # Flat indices: numpy scatters into a raveled array much faster than by index tuples.
    at = ri * (height * width) + pixel
    full = np.zeros((len(wanted), height, width), bool)
    full.reshape(-1)[at] = True
    # The visible pixels are an instance's own hits that won the z-buffer.
    won = ids.reshape(-1)[pixel] == np.asarray(wanted, np.int64)[ri]
    visib = np.zeros(full.shape, bool)
    visib.reshape(-1)[at[won]] = True
    return full, visib, silhouette, (ri[won], ui[won], vi[won])


def first_hit_windows(hits, width: int, height: int, background: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """`first_hit` of a frame cast in dense windows (a `render.raycast.FrameHits`): a z-buffer
    over each instance's window in turn, strict < keeping ties with the lower instance.
    background: (H, W) float64 depth (mm) of what lies behind every instance (the room): the
    z-buffer starts from it and writes into it. Returns ids (H, W) int32 (-1: none) and depth
    (H, W) float64 mm, the background's where no instance is nearer (0 without one)."""
    ids = np.full((height, width), -1, dtype=np.int32)
    zmap = np.asarray(background, np.float64) if background is not None else np.full((height, width), np.inf)
    for k in range(len(hits.windows)):
        box, _ = hits.window(k)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        hit, z, zone = hits.hit_window(k), hits.cells(hits.z_cells, k), zmap[v0:v1, u0:u1]
        nearer = hit & (z < zone)
        # In place through the windows' views: masked copies, not boolean-index scatters.
        np.copyto(zone, z, where=nearer)
        np.copyto(ids[v0:v1, u0:u1], k, where=nearer)
    if background is None:
        zmap[ids < 0] = 0.0
    return ids, zmap


def window_masks(hits, ids: np.ndarray, wanted: list[int], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """`instance_masks`' full and visible masks (len(wanted), H, W) bool of the instances
    `wanted`, from a frame cast in dense windows and its first-hit map ids (H, W)."""
    full = np.zeros((len(wanted), height, width), bool)
    visib = np.zeros(full.shape, bool)
    for row, k in enumerate(wanted):
        box, _ = hits.window(k)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        full[row, v0:v1, u0:u1] = hits.hit_window(k)
        # The first hit's instance is k only where k's own ray hit.
        np.equal(ids[v0:v1, u0:u1], k, out=visib[row, v0:v1, u0:u1])
    return full, visib
