"""Writing one frame's targets in sogt's layout, SO-Pose's, or both."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .sopose import q0_pkl_path, write_sopose_pickles, xyz_pkl_path
from .targets_exr import target_exr_path, write_target_exr

LAYOUTS = ("sogt", "sopose", "both")


def target_paths(split_path: Path, scene_dir: Path, scene_id: int, im_id: int, gt_id: int, layout: str) -> list[Path]:
    """The files one instance's targets occupy in `layout`."""
    paths = []
    if layout in ("sogt", "both"):
        paths.append(target_exr_path(scene_dir, im_id, gt_id))
    if layout in ("sopose", "both"):
        paths += [xyz_pkl_path(split_path, scene_id, im_id, gt_id), q0_pkl_path(split_path, scene_id, im_id, gt_id)]
    return paths


def write_targets(split_path, scene_dir, scene_id, im_id, targets, layout, image_wh, dtype="float32") -> None:
    """Write InstanceTargets of one image, each file atomically."""
    for tg in targets:
        if tg is None:
            continue
        if layout in ("sogt", "both"):
            write_target_exr(
                target_exr_path(scene_dir, im_id, tg.gt_id), tg.xyxy, image_wh, tg.p0, tg.q6,
                tg.valid, tg.mask_full, tg.mask_visib,
                {"obj_id": tg.obj_id, "scene_id": scene_id, "im_id": im_id, "gt_id": tg.gt_id},
                dtype=dtype,
            )
        if layout in ("sopose", "both"):
            # SO-Pose keeps Q0 only where the pixel is visible and the plane valid.
            keep = np.repeat(tg.valid & tg.mask_visib[..., None], 2, axis=-1)
            write_sopose_pickles(
                xyz_pkl_path(split_path, scene_id, im_id, tg.gt_id),
                q0_pkl_path(split_path, scene_id, im_id, tg.gt_id),
                tg.xyxy, tg.p0, np.where(keep, tg.q6, 0.0),
            )
