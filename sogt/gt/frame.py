"""The GT of one frame from the hits of its ray cast: first-hit ids, masks, gt_info and the
targets of each GT instance. `sogt render` (render.gtpass) and `sogt targets` (jobs.targets)
both build their frames here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .info import mask_bounds, window_gt_infos
from .targets import InstanceTargets, window_targets
from .visibility import first_hit_windows, window_masks


@dataclass
class FrameGT:
    """GT of one view, per GT instance in the order given: obj_ids, masks_full / masks_visib
    (H, W) bool (masks_full None when the visible masks came from elsewhere: the targets
    hold their full masks, cropped), infos (gt_info dicts; None then too),
    targets (InstanceTargets, None for an instance with no pixel in the image). ids (H, W)
    int32: the cast instance hit first (-1: none), and zmap (H, W) mm its depth (0: none),
    both None when the visible masks came from elsewhere; zmap is the background's depth
    where no instance is nearer when one was given. depth and poses: the scene's depth (mm)
    and the instances' (R, t), set by a renderer that knows them."""

    obj_ids: list
    masks_full: list | None
    masks_visib: list
    infos: list | None
    targets: list[InstanceTargets | None]
    ids: np.ndarray | None = None
    zmap: np.ndarray | None = None
    depth: np.ndarray | None = None
    poses: list | None = None


def frame_gt(hits, slots: list[int], gt_ids: list[int], obj_ids: list[int], width: int, height: int,
             visible: dict | None = None, background: np.ndarray | None = None) -> FrameGT:
    """The GT of the cast instances `slots` (ascending), known as gt_ids and obj_ids.

    hits: the frame's ray cast of every cast instance in dense windows, with Q0 (a
    `render.raycast.FrameHits`). visible: gt_id -> (H, W) bool visible mask from elsewhere (a
    dataset's mask_visib), or None: the first hit among all cast instances decides, and
    gt_info is computed. background: (H, W) depth behind every instance (the room), with
    which zmap becomes the scene's depth (see `first_hit_windows`).
    """
    ids = zmap = infos = None
    bounds = [mask_bounds(hits.hit_window(s)) if hits.windows[s] is not None else None for s in slots]
    if visible is None:
        ids, zmap = first_hit_windows(hits, width, height, background)
        full, visib = window_masks(hits, ids, slots, width, height)
        infos = window_gt_infos(hits, visib, slots, bounds)
        full, visib = list(full), list(visib)
    targets = []
    for k, (slot, gt_id, obj_id) in enumerate(zip(slots, gt_ids, obj_ids)):
        seen = visible[gt_id] if visible is not None else visib[k]
        targets.append(window_targets(hits, slot, gt_id, obj_id, seen, width, height, bounds[k]) if bounds[k] else None)
    if visible is not None:
        full, visib = None, [visible[g] for g in gt_ids]
    return FrameGT(list(obj_ids), full, visib, infos, targets, ids, zmap)
