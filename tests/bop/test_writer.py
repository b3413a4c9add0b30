"""A BOP dataset built from exact GT: masks, depth and gt_info obey BOP's identities."""

import numpy as np
import pytest

from sogt.bop.scenewise import SceneReader, image_size, list_scene_dirs, split_dir
from sogt.camera import project, transform
from sogt.catalog import load_object_set
from sogt.testing import make_bop_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    return make_bop_dataset(root, load_object_set("demo"), n_images=3, per_image=6, seed=3)


def test_masks_depth_and_gt_info(dataset):
    scene = SceneReader(list_scene_dirs(split_dir(dataset, "train_pbr"))[0])
    W, H = image_size(dataset, scene)
    for im_id in scene.im_ids:
        frame = scene.frame(im_id)
        depth = scene.depth(im_id)
        infos = scene.gt_info(im_id)
        union = np.zeros((H, W), int)
        for ins, info in zip(frame.instances, infos):
            full = scene.mask(im_id, ins.gt_id, "mask")
            visib = scene.mask(im_id, ins.gt_id, "mask_visib")
            assert not (visib & ~full).any()
            union += visib
            assert info.px_count_visib == visib.sum()
            assert info.visib_fract == pytest.approx(info.px_count_visib / info.px_count_all)
            assert info.px_count_all >= full.sum()
            # The pose reprojects onto the mask: the projected model origin's box overlaps it.
            uv = project(frame.K, transform(ins.R, ins.t, np.zeros((1, 3))))[0]
            if full.any():
                ys, xs = np.nonzero(full)
                assert xs.min() - 50 <= uv[0] <= xs.max() + 50
        # Masks of different instances never share a pixel (exact first hit).
        assert union.max() <= 1
        assert depth.max() < 65535 * scene.frame(im_id).depth_scale


def test_depth_equals_camera_z_within_half_a_depth_step(dataset):
    from sogt.render.raycast import RayCaster
    from sogt.gt import first_hit

    objset = load_object_set("demo")
    caster = RayCaster(objset.objects)
    scene = SceneReader(list_scene_dirs(split_dir(dataset, "train_pbr"))[0])
    frame = scene.frame(0)
    hits = caster.cast_frame(frame.K, [(i.R, i.t) for i in frame.instances], [i.obj_id for i in frame.instances], 640, 480)
    ids, z = first_hit(hits.inst, hits.u, hits.v, hits.z, 640, 480)
    depth = scene.depth(0)
    assert np.abs(depth[ids >= 0] - z[ids >= 0]).max() <= frame.depth_scale / 2 + 1e-9
    assert (depth[ids < 0] == 0).all()


def test_check_counts_the_silhouette_beyond_the_image(tmp_path):
    """px_count_all counts the silhouette on BOP's 3x canvas: for objects cut by the image
    border it exceeds the full mask, and `sogt check` compares it with the cast silhouette
    there, margin included."""
    from sogt.fileio import write_json
    from sogt.jobs.check import run_check
    from sogt.schema import plain

    root = make_bop_dataset(tmp_path / "ds", load_object_set("demo"), n_images=3, per_image=4, seed=5,
                            centres=(-0.05, 1.05))
    report = run_check(root, "train_pbr", show_progress=False)
    assert report.ok and not report.warnings, report.summary()
    # What a tool that counts only the image's pixels would write is caught.
    scene = SceneReader(list_scene_dirs(split_dir(root, "train_pbr"))[0])
    infos, cut = plain(scene.scene_gt_info), 0
    for im_id in scene.im_ids:
        for ins, info in zip(scene.frame(im_id).instances, infos[str(im_id)]):
            inside = int(scene.mask(im_id, ins.gt_id, "mask").sum())
            if inside < 0.9 * info["px_count_all"]:
                cut += 1
                info["px_count_all"] = inside
                info["visib_fract"] = info["px_count_visib"] / inside if inside else 0.0
    assert cut >= 2, "the dataset must hold objects cut by the image border"
    write_json(scene.path / "scene_gt_info.json", infos)
    report = run_check(root, "train_pbr", show_progress=False)
    assert sum("px_count_all" in w for w in report.warnings) == cut, report.summary()
