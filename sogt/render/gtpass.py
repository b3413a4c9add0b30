"""The exact GT of a rendered frame: the ray cast of its placements, the room's depth, and the
frame's GT from `gt.frame` (first-hit ids, masks, gt_info and P/Q targets)."""

from __future__ import annotations

import numpy as np

from ..arrays import numpy_pixel_map
from ..camera import camera_center_in_model, compose
from ..gt.frame import FrameGT, frame_gt as gt_of_frame
from ..linalg import matmul


def room_exit_rates(K, R_w2c, t_w2c, half: float, height: float) -> np.ndarray:
    """(6, 3) per wall of the room box [-half, half]² × [0, height] (mm; the camera is inside
    it): (alpha, beta, gamma) such that pixel (u, v)'s ray meets that wall's plane, ahead or
    behind, at 1 / (alpha u + beta v + gamma) along its camera-z = 1 direction."""
    origin = camera_center_in_model(R_w2c, t_w2c)
    # The ray Rᵀ K⁻¹ [u, v, 1]ᵀ moves along world axis a at a rate linear in (u, v); dividing
    # by the gap to a wall gives the inverse distance to it, negative for the wall behind.
    M = matmul(R_w2c.T, np.linalg.inv(K))
    return np.array([M[axis] / gap
                     for axis, (lo, hi) in enumerate(((-half, half), (-half, half), (0.0, height)))
                     for gap in (hi - origin[axis], lo - origin[axis])])


def room_depth_of_pixel(xp, u, v, rates):
    """Camera-frame depth (mm) where pixel (u, v)'s ray leaves the room: the nearest wall
    ahead is the one with the largest inverse distance (the walls behind give negatives)."""
    inverse = None
    for wall in range(6):
        alpha, beta, gamma = rates[3 * wall:3 * wall + 3]
        rate = (alpha * u + gamma) + beta * v
        inverse = rate if inverse is None else xp.maximum(inverse, rate)
    return 1.0 / inverse


def room_depth(K, R_w2c, t_w2c, half: float, height: float, width: int, rows: int, caster=None) -> np.ndarray:
    """(rows, width) camera-frame depth (mm) of the room box behind every pixel: exact, no ray
    casting needed. caster: a RayCaster to evaluate it on its device (None: numpy)."""
    rates = room_exit_rates(K, R_w2c, t_w2c, half, height).ravel()
    if caster is None:
        return numpy_pixel_map(room_depth_of_pixel, rates, width, rows)
    return caster.pixel_map(room_depth_of_pixel, rates, width, rows)


def frame_gt(caster, layout, R_w2c, t_w2c, K, width, height) -> FrameGT:
    """Cast every placement alone (`RayCaster.cast_frame`) and derive the GT of the placements
    that have it (targets; distractors too with `objects.distractor_gt`), in placement order;
    its depth (H, W) float64 mm is the nearest surface, room included."""
    poses = [compose(R_w2c, t_w2c, p.R, p.t) for p in layout.placements]
    keys = [p.key for p in layout.placements]
    hits = caster.cast_frame(K, poses, keys, width, height, margin=1, with_q0=True)
    gt_slots = [slot for slot, p in enumerate(layout.placements) if layout.has_gt(p)]
    room = room_depth(K, R_w2c, t_w2c, layout.room_half, layout.room_height, width, height, caster)
    gt = gt_of_frame(hits, gt_slots, list(range(len(gt_slots))), [keys[s] for s in gt_slots], width, height,
                     background=room)
    gt.depth = gt.zmap
    gt.poses = [poses[s] for s in gt_slots]
    return gt
