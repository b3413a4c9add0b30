"""The exact GT of a rendered frame: first-hit ids, depth, masks, gt_info and P/Q targets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..gt import first_hit, gt_infos, instance_masks
from ..gt.targets import instance_targets


@dataclass
class FrameGT:
    """GT of one view. ids (H, W) int32: the placement hit first (-1: the room); depth (H, W)
    float64 mm of the nearest surface, room included; per target (in placement order):
    obj_ids, poses (R_m2c, t_m2c mm), masks_full / masks_visib (H, W) bool, infos, targets."""

    ids: np.ndarray
    depth: np.ndarray
    obj_ids: list
    poses: list
    masks_full: list
    masks_visib: list
    infos: list
    targets: list


def room_depth(K, R_w2c, t_w2c, half: float, height: float, width: int, rows: int) -> np.ndarray:
    """(rows, width) camera-frame depth (mm) where each pixel ray leaves the room box
    [-half, half]² × [0, height] (the camera is inside it): exact, no ray casting needed."""
    origin = -R_w2c.T @ t_w2c
    # Pixel (u, v)'s ray Rᵀ K⁻¹ [u, v, 1]ᵀ (camera z = 1) moves along world axis a at the rate
    # d_a = alpha u + beta v + gamma, and meets that axis' wall ahead at t = gap / d_a, where
    # gap is hi - o or lo - o, whichever has d_a's sign. So 1 / t is the larger of d_a / gap
    # over both walls (the wrong one is negative, and d_a = 0 gives 0), and the exit is
    # 1 / max over the six walls: six sums of a row and a column vector, no division per wall.
    M = R_w2c.T @ np.linalg.inv(K)
    u, v = np.arange(width, dtype=np.float64), np.arange(rows, dtype=np.float64)
    walls = [(axis, gap) for axis, (lo, hi) in enumerate(((-half, half), (-half, half), (0.0, height)))
             for gap in (hi - origin[axis], lo - origin[axis])]
    inv_t, rate = np.empty((rows, width)), np.empty((rows, width))
    for k, (axis, gap) in enumerate(walls):
        np.add((M[axis, 1] / gap * v)[:, None], ((M[axis, 0] * u + M[axis, 2]) / gap)[None, :],
               out=inv_t if k == 0 else rate)
        if k:
            np.maximum(inv_t, rate, out=inv_t)
    # The rays have camera z = 1, so the ray parameter is the camera-frame depth.
    return np.divide(1.0, inv_t, out=inv_t)


def frame_gt(caster, layout, R_w2c, t_w2c, K, width, height) -> FrameGT:
    """Cast every placement alone (`RayCaster.cast_frame`), resolve first hits, and derive the GT
    of the placements that have it (targets; distractors too with `objects.distractor_gt`)."""
    poses = [(R_w2c @ p.R, R_w2c @ p.t + t_w2c) for p in layout.placements]
    keys = [p.key for p in layout.placements]
    hits = caster.cast_frame(K, poses, keys, width, height, margin=1, with_q0=True)
    ids, zmap = first_hit(hits.inst, hits.u, hits.v, hits.z, width, height)
    depth = room_depth(K, R_w2c, t_w2c, layout.room_half, layout.room_height, width, height)
    depth[ids >= 0] = zmap[ids >= 0]
    gt_slots = [slot for slot, p in enumerate(layout.placements) if layout.has_gt(p)]
    full, visib, full_px, visib_px = instance_masks(hits.inst, hits.u, hits.v, ids, gt_slots, width, height)
    targets = []
    for gt_id, slot in enumerate(gt_slots):
        sl = hits.of(slot)
        targets.append(instance_targets(gt_id, keys[slot], hits.u[sl], hits.v[sl], hits.p0[sl], hits.q6[sl],
                                        hits.valid[sl], visib[gt_id], width, height))
    return FrameGT(ids, depth, [keys[s] for s in gt_slots], [poses[s] for s in gt_slots], list(full),
                   list(visib), gt_infos(full_px, visib_px, len(gt_slots), width, height), targets)
