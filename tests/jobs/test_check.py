"""jobs.check: check_target against hand-made sound and broken targets; run_check on a good
tiny dataset and on copies broken one way each; the report's summary."""

import json
import shutil

import imageio.v3 as iio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.bop.scenewise import SceneReader, list_scene_dirs, split_dir
from sogt.bop.targets_exr import read_target_exr, write_target_exr
from sogt.camera import camera_center_in_model
from sogt.catalog import load_object_set
from sogt.errors import SogtError
from sogt.gt.selfocc import q0_channels, q0_from_p0
from sogt.gt.targets import InstanceTargets
from sogt.jobs.check import CheckReport, check_target, run_check
from sogt.testing import make_bop_dataset

BOX_MIN, BOX_MAX = np.array([-50.0, -50.0, -50.0]), np.array([50.0, 50.0, 50.0])
DIAMETER = float(np.linalg.norm(BOX_MAX - BOX_MIN))
POSE = (Rotation.from_euler("xyz", [30, -20, 50], degrees=True).as_matrix(), np.array([20.0, -10.0, 600.0]))


def sound_target() -> InstanceTargets:
    """P0 on the cube's faces, and its Q0 from gt.selfocc for POSE: what check_target accepts."""
    rng = np.random.default_rng(0)
    p0 = rng.uniform(BOX_MIN, BOX_MAX, (6, 5, 3))
    axis = rng.integers(3, size=(6, 5))
    np.put_along_axis(p0, axis[..., None], np.where(rng.random((6, 5, 1)) < 0.5, -50.0, 50.0), axis=2)
    q0, valid = q0_from_p0(p0.reshape(-1, 3), camera_center_in_model(*POSE), BOX_MIN, BOX_MAX)
    full = np.ones((6, 5), bool)
    return InstanceTargets(0, 1, [10, 10, 14, 15], p0, full, full.copy(), q6=q0_channels(q0).reshape(6, 5, 6),
                           valid=valid.reshape(6, 5, 3))


def check(target):
    return check_target(target, *POSE, BOX_MIN, BOX_MAX, DIAMETER)


def test_a_sound_target_has_no_problem():
    target = sound_target()
    assert target.valid.any(axis=(0, 1)).all()  # every plane is exercised
    assert check(target) == []
    # Within the tolerance (1e-3 of the diameter) is still sound.
    target.p0[0, 0] += 0.5e-3 * DIAMETER
    assert check(target) == []


def test_each_kind_of_broken_target_is_named():
    nan = sound_target()
    nan.q6[1, 1, 0] = np.nan
    assert check(nan) == ["NaN or inf in P0/Q0"]
    outside = sound_target()
    outside.p0[2, 3] = [0.0, 0.0, 80.0]
    assert "P0 outside the model's cuboid" in check(outside)
    # Q0 moved along its own plane: still inside the cuboid, off the ray through P0.
    moved = sound_target()
    k = np.argwhere(moved.valid[..., 0])[0]
    moved.q6[k[0], k[1], 0] = -moved.q6[k[0], k[1], 0] * 0.5
    assert check(moved) == ["Q0 on plane x is off the camera ray through P0"]
    far = sound_target()
    k = np.argwhere(far.valid[..., 2])[0]
    far.q6[k[0], k[1], 4] = 500.0
    assert "Q0 on plane z outside the cuboid" in check(far)
    # Outside the full mask nothing is looked at.
    ignored = sound_target()
    ignored.mask_full[2, 3] = False
    ignored.p0[2, 3] = 1e4
    assert check(ignored) == []


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """Two images of three demo objects each, with exact masks and gt_info, and their targets."""
    from sogt.jobs.targets import run_targets

    root = make_bop_dataset(tmp_path_factory.mktemp("check") / "ds", load_object_set("demo"), n_images=2,
                            per_image=3, seed=5)
    run_targets(root, "train_pbr", show_progress=False)
    return root


@pytest.fixture
def dataset(pristine, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(pristine, root)
    return root


SCENE = ("train_pbr", "000000")


def edit_json(root, name, change):
    path = root.joinpath(*SCENE, name)
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_a_good_dataset_passes(pristine):
    report = run_check(pristine, "train_pbr", show_progress=False)
    assert report.ok and not report.warnings, report.summary()
    assert (report.images, report.instances) == (2, 6)
    assert report.targets + report.no_pixels == 6 and report.targets_missing == 0 and report.targets > 0
    assert len(report.iou) == 6 and min(report.iou) == 1.0
    assert report.summary().splitlines()[-1] == "OK"
    assert run_check(pristine, "train_pbr", max_images=1, show_progress=False).images == 1


def test_a_moved_pose_disagrees_with_its_mask(dataset):
    def move(gt):
        gt["0"][0]["cam_t_m2c"][0] += 40.0

    edit_json(dataset, "scene_gt.json", move)
    report = run_check(dataset, "train_pbr", show_progress=False)
    assert not report.ok
    assert any("scene 0 image 0 gt 0" in e and "mask disagrees with the pose" in e for e in report.errors)
    assert report.summary().splitlines()[-1] == f"FAILED: {len(report.errors)} errors"


def test_gt_info_visible_pixels_and_fraction_are_checked(dataset):
    def wrong(info):
        info["1"][2]["visib_fract"] = 0.123456
        info["1"][1]["px_count_visib"] += 500  # the check allows 1%

    edit_json(dataset, "scene_gt_info.json", wrong)
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert any("image 1 gt 2" in e and "visib_fract 0.123456 != px_count_visib/px_count_all" in e for e in errors)
    assert any("image 1 gt 1" in e and "px_count_visib" in e and "but mask_visib has" in e for e in errors)


def test_a_visible_pixel_outside_the_full_mask(dataset):
    visib = dataset.joinpath(*SCENE, "mask_visib", "000000_000000.png")
    full = iio.imread(dataset.joinpath(*SCENE, "mask", "000000_000000.png"))
    v, u = np.argwhere(full == 0)[0]
    mask = iio.imread(visib)
    mask[v, u] = 255
    iio.imwrite(visib, mask)
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert any("gt 0" in e and "mask_visib has 1 pixels outside mask" in e for e in errors)


def test_missing_files_and_models(dataset):
    dataset.joinpath(*SCENE, "rgb", "000001.png").unlink()

    def unknown(gt):
        gt["0"][1]["obj_id"] = 99

    edit_json(dataset, "scene_gt.json", unknown)
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert "scene_gt uses obj_id [99] with no model" in errors
    assert any(e.startswith("scene 0 image 1: no rgb/gray image") for e in errors)


def test_a_target_file_of_another_object_or_outside_its_cuboid(dataset):
    paths = sorted(dataset.joinpath(*SCENE, "targets").glob("*.exr"))
    assert len(paths) >= 2
    first, second = read_target_exr(paths[0]), read_target_exr(paths[1])
    first.obj_id += 1000
    write_target_exr(paths[0], first, first.image_size, 0, int(paths[0].stem.split("_")[0]))
    second.p0 = second.p0 * 3.0
    write_target_exr(paths[1], second, second.image_size, 0, int(paths[1].stem.split("_")[0]))
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert any(f"target EXR is for obj {first.obj_id}" in e for e in errors)
    assert any(paths[1].name in e and "P0 outside the model's cuboid" in e for e in errors)


def test_bad_settings_and_an_empty_split(dataset, tmp_path):
    for kwargs, message in (({"iou_min": 1.5}, "--iou-min must be a number from 0 to 1"),
                            ({"iou_min": float("nan")}, "--iou-min"), ({"max_images": 0}, "max.images")):
        with pytest.raises(SogtError, match=message):
            run_check(dataset, "train_pbr", show_progress=False, **kwargs)
    shutil.rmtree(dataset / "train_pbr" / "000000")
    with pytest.raises(SogtError, match="holds no scene folders"):
        run_check(dataset, "train_pbr", show_progress=False)


def test_the_summary_shows_twenty_errors_and_ten_warnings():
    report = CheckReport(images=3, instances=4, targets=2, no_pixels=1, targets_missing=1,
                         errors=[f"e{k}" for k in range(25)], warnings=[f"w{k}" for k in range(12)], iou=[0.5, 1.0, 0.9])
    lines = report.summary().splitlines()
    assert lines[0] == ("checked 3 images, 4 instances, 2 target files; 2 instances have none: "
                        "1 cast no pixel in the image, 1 lack their target file")
    assert lines[1] == "silhouette IoU (cast vs mask): min 0.5000, median 0.9000"
    assert lines[2:22] == [f"error: e{k}" for k in range(20)]
    assert lines[22] == "... and 5 more errors"
    assert lines[23:33] == [f"warning: w{k}" for k in range(10)] and lines[33] == "... and 2 more warnings"
    assert lines[-1] == "FAILED: 25 errors" and not report.ok
    assert CheckReport(images=1, instances=1, targets=1).summary().splitlines()[0] == \
        "checked 1 images, 1 instances, 1 target files"


def test_check_counts_the_silhouette_beyond_the_image(tmp_path):
    """px_count_all counts the silhouette on BOP's 3x canvas: for objects cut by the image
    border it exceeds the full mask, and `sogt check` compares it with the cast silhouette
    there, margin included."""
    from sogt.fileio import write_json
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
    assert sum("px_count_all" in e for e in report.errors) == cut and not report.ok, report.summary()


def test_truncated_images_and_boxes_that_disagree_with_the_masks(dataset):
    """Files whose headers read but whose pixels do not, and gt_info boxes that are not the
    masks' or the silhouette's (all of them passed as OK)."""
    for name in ("rgb/000000.png", "depth/000001.png"):
        path = dataset.joinpath(*SCENE, *name.split("/"))
        data = path.read_bytes()
        path.write_bytes(data[:len(data) // 2])

    def boxes(info):
        info["0"][0]["bbox_visib"] = [0, 0, 5, 5]
        info["1"][0]["bbox_obj"] = [600, 400, 10, 10]

    edit_json(dataset, "scene_gt_info.json", boxes)
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert any(e.startswith("scene 0 image 0: cannot read image") for e in errors), errors
    assert any(e.startswith("scene 0 image 1: cannot read depth image") for e in errors), errors
    assert any("image 0 gt 0" in e and "bbox_visib [0, 0, 5, 5] but mask_visib's box is" in e for e in errors)
    assert any("image 1 gt 0" in e and "bbox_obj [600, 400, 10, 10] but the cast silhouette's box" in e for e in errors)


def test_a_missing_target_among_others_fails_and_pickles_count(dataset):
    from sogt.jobs.targets import run_targets

    first = sorted(dataset.joinpath(*SCENE, "targets").glob("*.exr"))[0]
    first.unlink()
    report = run_check(dataset, "train_pbr", show_progress=False)
    assert report.targets_missing == 1 and not report.ok, report.summary()
    assert "1 instances with pixels lack the target file the others have" in report.errors
    # SO-Pose's pickles alone are targets too.
    shutil.rmtree(dataset.joinpath(*SCENE, "targets"))
    run_targets(dataset, "train_pbr", layout="sopose", show_progress=False)
    report = run_check(dataset, "train_pbr", show_progress=False)
    assert report.ok and report.targets + report.no_pixels == 6 and report.targets > 0, report.summary()
    pkl = sorted(dataset.joinpath("train_pbr", "Q0").rglob("*.pkl"))[0]
    pkl.write_bytes(pkl.read_bytes()[:20])
    assert any(pkl.name in e for e in run_check(dataset, "train_pbr", show_progress=False).errors)


def test_a_render_with_images_still_to_come_is_named(dataset):
    """A sogt render's manifest says how many images the run makes: fewer here (a shard not
    run yet, a killed run) is a warning that names --resume."""
    (dataset / "sogt_render.json").write_text(json.dumps({"split": "train_pbr", "n": 10}))
    report = run_check(dataset, "train_pbr", show_progress=False)
    assert report.ok and report.warnings == [
        "2 of the render's 10 images are here: shards still to run, or a killed run that `sogt render --resume` finishes"]
    (dataset / "sogt_render.json").write_text(json.dumps({"split": "train_pbr", "n": 2}))
    assert not run_check(dataset, "train_pbr", show_progress=False).warnings


def test_shards_are_checked_against_their_scene_folders(dataset):
    """The webdataset shards of `sogt targets --format wds` pass; a truncated shard, a member
    that differs from its file, an image or a shard that is missing, and a key_to_shard.json
    that disagrees each fail, by name; targets made after the shards are a warning."""
    import io
    import tarfile

    from sogt.bop.wds import read_shard
    from sogt.jobs.targets import run_targets

    run_targets(dataset, "train_pbr", fmt="wds", show_progress=False)
    shard = dataset / "wds" / "shard-000000.tar"
    good = shard.read_bytes()
    report = run_check(dataset, "train_pbr", show_progress=False)
    assert report.ok and report.shards == 1 and not report.warnings, report.summary()
    assert "2 images, 6 instances, " in report.summary() and ", 1 shards" in report.summary()

    def rewrite(change):
        records = [(key, dict(record)) for key, record in read_shard(shard)]
        with tarfile.open(shard, "w") as tar:
            for key, record in change(records):
                for suffix, data in record.items():
                    info = tarfile.TarInfo(f"{key}.{suffix}")
                    info.size = len(data)
                    tar.addfile(info, io.BytesIO(data))
        return run_check(dataset, "train_pbr", show_progress=False)

    shard.write_bytes(good[:len(good) // 2])
    assert run_check(dataset, "train_pbr", show_progress=False).errors == [
        f"{shard} is truncated or not a tar file (unexpected end of data)"]
    shard.write_bytes(good)

    def depth_of_the_other(records):
        records[0][1]["depth.png"] = records[1][1]["depth.png"]
        return records
    assert rewrite(depth_of_the_other).errors == [
        "shard-000000.tar 000000_000000: member depth.png differs from the scene folder's file"]
    shard.write_bytes(good)
    assert rewrite(lambda records: records[:1]).errors == ["shard-000000.tar: image 1 of scene 000000 is not in it"]
    shard.write_bytes(good)

    def without_a_target(records):
        name = next(s for s in records[0][1] if s.startswith("target_"))
        del records[0][1][name]
        return records
    report = rewrite(without_a_target)
    assert report.ok and report.warnings == [
        "1 target files in the scene folders are not in their shards (made after them?): remove those shards, "
        "and `sogt targets --format wds --resume` writes them again"], report.summary()
    shard.write_bytes(good)
    index = dataset / "wds" / "key_to_shard.json"
    index.write_text('{"000000_000000": 0, "000000_000001": 3, "000009_000000": 9}\n')
    assert run_check(dataset, "train_pbr", show_progress=False).errors == [
        f"{index} lists 1 images the split lacks (first: 000009_000000)",
        "shard-000000.tar 000000_000001: key_to_shard.json names shard 3 for it"]
    index.unlink()  # one error for the missing index, none per image
    assert run_check(dataset, "train_pbr", show_progress=False).errors == [
        f"{dataset / 'wds'} holds shards but no key_to_shard.json"]
    index.write_text('{"000000_000000": 0, "000000_000001": 0}\n')
    shard.unlink()
    (dataset / "wds" / "shard-000001.tar").write_bytes(good)  # another scene's name: this one's is missing
    errors = run_check(dataset, "train_pbr", show_progress=False).errors
    assert errors == [f"{dataset / 'wds' / 'shard-000001.tar'} is the shard of no scene of the split (a trainer "
                      f"given the folder reads it too)", f"{shard} is missing (other scenes have shards)"]
