"""Writing one frame's targets in sogt's layout, SO-Pose's, or both (names from `paths`)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from . import paths
from .sopose import write_sopose_pickles
from .targets_exr import write_target_exr


def write_targets(split_path, scene_id, im_id, targets, layout, image_wh, dtype="float32") -> None:
    """Write InstanceTargets of one image, each file atomically."""
    for tg in targets:
        if tg is None:
            continue
        if paths.has_exr(layout):
            write_target_exr(paths.target_exr_path(paths.scene_dir(split_path, scene_id), im_id, tg.gt_id), tg,
                             image_wh, scene_id, im_id, dtype)
        if paths.has_pickles(layout):
            # SO-Pose keeps Q0 only where the pixel is visible and the plane valid.
            keep = np.repeat(tg.valid & tg.mask_visib[..., None], 2, axis=-1)
            write_sopose_pickles(
                paths.xyz_pkl_path(split_path, scene_id, im_id, tg.gt_id),
                paths.q0_pkl_path(split_path, scene_id, im_id, tg.gt_id),
                tg.xyxy, tg.p0, np.where(keep, tg.q6, 0.0),
            )


def remove_targets(split_path: Path, scene_id: int, im_id: int, gt_id: int, layout: str) -> int:
    """Delete an instance's target files in `layout` (stale ones of an earlier run); returns
    how many there were."""
    removed = 0
    for path in paths.target_paths(split_path, scene_id, im_id, gt_id, layout):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed += 1
    return removed
