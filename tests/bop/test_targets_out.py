"""sogt.bop.targets_out: one frame's targets written in each layout, read back by its readers."""

import numpy as np

from sogt.bop import paths
from sogt.bop.sopose import read_crop
from sogt.bop.targets_exr import read_target_exr
from sogt.bop.targets_out import remove_targets, write_targets
from sogt.gt.targets import InstanceTargets


def _target(gt_id: int, rng) -> InstanceTargets:
    h, w = 4, 5
    full = np.ones((h, w), bool)
    full[0, 0] = False
    visib = full.copy()
    visib[:, :2] = False  # the left two columns hidden behind another object
    p0 = np.where(full[..., None], rng.uniform(-50, 50, (h, w, 3)), 0.0)
    valid = rng.random((h, w, 3)) < 0.7
    q6 = np.where(np.repeat(valid, 2, axis=-1), rng.uniform(-50, 50, (h, w, 6)), 0.0)
    return InstanceTargets(gt_id, 7, [10, 20, 10 + w - 1, 20 + h - 1], p0, full, visib, q6=q6, valid=valid)


def test_both_layouts_hold_what_was_written_and_none_targets_are_skipped(tmp_path):
    rng = np.random.default_rng(0)
    targets = [_target(0, rng), None, _target(2, rng)]
    split = tmp_path / "train_pbr"
    write_targets(split, 3, 5, targets, "both", (64, 48))
    for tg in (targets[0], targets[2]):
        exr = read_target_exr(paths.target_exr_path(paths.scene_dir(split, 3), 5, tg.gt_id))
        assert exr.xyxy == tg.xyxy and exr.obj_id == 7 and exr.image_size == (64, 48)
        assert np.allclose(exr.p0, tg.p0, atol=1e-3)  # float32 of mm
        assert np.array_equal(exr.mask_visib, tg.mask_visib) and np.array_equal(exr.valid, tg.valid)
        xyxy, xyz = read_crop(paths.xyz_pkl_path(split, 3, 5, tg.gt_id), "xyz", (64, 48))
        assert xyxy == tg.xyxy and np.allclose(xyz, tg.p0 / 1000.0, atol=1e-4)  # float16 metres
        _, q0 = read_crop(paths.q0_pkl_path(split, 3, 5, tg.gt_id), "q0", (64, 48))
        # SO-Pose's Q0 only where the pixel is visible and the plane valid
        keep = np.repeat(tg.valid & tg.mask_visib[..., None], 2, axis=-1)
        assert np.allclose(q0, np.where(keep, tg.q6, 0.0) / 1000.0, atol=1e-4)
        assert not q0[:, :2].any()
    assert not any(p.exists() for p in paths.target_paths(split, 3, 5, 1, "both"))


def test_one_layout_writes_only_its_files_and_remove_counts_them(tmp_path):
    split = tmp_path / "train_pbr"
    write_targets(split, 0, 1, [_target(0, np.random.default_rng(1))], "sopose", (64, 48))
    assert not paths.target_exr_path(paths.scene_dir(split, 0), 1, 0).exists()
    assert remove_targets(split, 0, 1, 0, "both") == 2  # the two pickles
    assert remove_targets(split, 0, 1, 0, "both") == 0
