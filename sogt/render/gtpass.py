"""The exact GT of a rendered frame: first-hit ids, depth, masks, gt_info and P/Q targets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import camera_center_in_model
from ..gt import first_hit, gt_info, in_image
from ..gt.targets import InstanceTargets, instance_targets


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
    # World direction of pixel (u, v)'s ray Rᵀ K⁻¹ [u, v, 1]ᵀ (camera z = 1): each component
    # is alpha u + beta v + gamma, so one row vector plus one column vector per axis.
    M = R_w2c.T @ np.linalg.inv(K)
    u, v = np.arange(width, dtype=np.float64), np.arange(rows, dtype=np.float64)
    exit_t = np.full((rows, width), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, (lo, hi) in enumerate(((-half, half), (-half, half), (0.0, height))):
            d = (M[axis, 0] * u + M[axis, 2])[None, :] + (M[axis, 1] * v)[:, None]
            t = np.where(d > 0, hi - origin[axis], lo - origin[axis]) / d
            np.minimum(exit_t, np.where(d != 0, t, np.inf), out=exit_t)
    # The rays have camera z = 1, so the ray parameter is the camera-frame depth.
    return exit_t


def frame_gt(caster, layout, objset, R_w2c, t_w2c, K, width, height) -> FrameGT:
    """Cast every placement alone (one call), resolve first hits, and derive the target GT."""
    poses = [(R_w2c @ p.R, R_w2c @ p.t + t_w2c) for p in layout.placements]
    keys = [p.key for p in layout.placements]
    hits = caster.cast_frame(K, poses, keys, width, height, margin=1)
    ids, zmap = first_hit(hits.inst, hits.u, hits.v, hits.z, width, height)
    depth = room_depth(K, R_w2c, t_w2c, layout.room_half, layout.room_height, width, height)
    depth[ids >= 0] = zmap[ids >= 0]
    out = FrameGT(ids, depth, [], [], [], [], [], [])
    for slot, p in enumerate(layout.placements):
        if not layout.has_gt(p):
            continue
        sl = hits.of(slot)
        u, v = hits.u[sl], hits.v[sl]
        inside = in_image(u, v, width, height)
        ui, vi = u[inside], v[inside]
        full = np.zeros((height, width), bool)
        full[vi, ui] = True
        # The visible pixels are this instance's own hits that won the z-buffer.
        won = ids[vi, ui] == slot
        visib = np.zeros((height, width), bool)
        visib[vi[won], ui[won]] = True
        R, t = poses[slot]
        gt_id = len(out.obj_ids)
        out.obj_ids.append(p.key)
        out.poses.append((R, t))
        out.masks_full.append(full)
        out.masks_visib.append(visib)
        out.infos.append(gt_info(u, v, ui[won], vi[won], width, height))
        obj = layout.model(objset, p.key)
        tg: InstanceTargets | None = instance_targets(
            gt_id, p.key, u, v, hits.p0[sl], camera_center_in_model(R, t), obj.box_min, obj.box_max,
            visib, width, height)
        out.targets.append(tg)
    return out
