"""sogt.bop.scenewise: SceneReader and the image readers on small scene folders written here
with `records`' builders and PNGs of known content, and the errors for bad input."""

import json

import imageio.v3 as iio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.bop import paths, records
from sogt.bop.scenewise import (SceneReader, existing_dataset, image_frame, image_size, list_scene_dirs, mask_size, read_mask,
                                read_rgb, rgb_file, scene_dirs, split_dir)
from sogt.errors import SogtError, SogtWarning

W, H = 8, 6
K = np.array([[50.0, 0.0, 4.0], [0.0, 50.0, 3.0], [0.0, 0.0, 1.0]])


def _write_scene(split, scene_id=0, n_per_image=None, depth_scale=0.5, gt_info=True):
    """A scene folder: images {im_id: n instances} with known poses, masks and depth; returns
    its folder and {(im_id, gt_id): (obj_id, R, t, full mask)}."""
    n_per_image = n_per_image or {2: 2, 10: 1}
    sdir = paths.scene_dir(split, scene_id)
    gt, cam, info, truth = {}, {}, {}, {}
    for im_id, n in n_per_image.items():
        entries = []
        for g in range(n):
            R = Rotation.from_euler("zyx", [30 * g + im_id, 10, -20]).as_matrix()
            t = np.array([g, -im_id, 400.0 + g])
            full = np.zeros((H, W), bool)
            full[g:g + 3, im_id % 5:im_id % 5 + 3] = True
            truth[im_id, g] = (g + 1, R, t, full)
            entries.append(records.gt_entry(R, t, g + 1))
            for kind, mask in ((paths.MASK_FULL, full), (paths.MASK_VISIB, full & (np.arange(W) % 2 == 0))):
                p = paths.mask_path(sdir, im_id, g, kind)
                p.parent.mkdir(parents=True, exist_ok=True)
                iio.imwrite(p, mask.astype(np.uint8) * 255)
        gt[str(im_id)] = entries
        cam[str(im_id)] = records.camera_entry(K, depth_scale)
        info[str(im_id)] = [{"bbox_obj": [0, 0, 1, 1], "bbox_visib": [0, 0, 1, 1], "px_count_all": 9,
                             "px_count_valid": 9, "px_count_visib": 5, "visib_fract": 5 / 9}] * n
        depth = paths.depth_path(sdir, im_id)
        depth.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(depth, (np.arange(W * H, dtype=np.uint16).reshape(H, W) * 1000 + im_id))
    records.SCENE_CAMERA.write(sdir / paths.SCENE_CAMERA, cam)
    if gt_info:
        records.SCENE_GT_INFO.write(sdir / paths.SCENE_GT_INFO, info)
    records.SCENE_GT.write(sdir / paths.SCENE_GT, gt)
    return sdir, truth


def _edit(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_frames_hold_the_written_poses_in_numeric_image_order(tmp_path):
    sdir, truth = _write_scene(tmp_path / "train_pbr", 4)
    scene = SceneReader(sdir)
    assert scene.scene_id == 4
    assert scene.im_ids == [2, 10]  # by number, not as the strings "10" < "2"
    assert scene.obj_ids == {1, 2} and scene.n_instances(2) == 2 and scene.n_instances(10) == 1
    for im_id in scene.im_ids:
        frame = scene.frame(im_id)
        assert (frame.scene_id, frame.im_id, frame.depth_scale) == (4, im_id, 0.5)
        np.testing.assert_array_equal(frame.K, K)
        assert [i.gt_id for i in frame.instances] == list(range(scene.n_instances(im_id)))
        for ins in frame.instances:
            obj_id, R, t, full = truth[im_id, ins.gt_id]
            assert ins.obj_id == obj_id
            np.testing.assert_allclose(ins.R, R, atol=1e-15)
            np.testing.assert_array_equal(ins.t, t)
            np.testing.assert_array_equal(scene.mask(im_id, ins.gt_id, paths.MASK_FULL), full)
            np.testing.assert_array_equal(scene.mask(im_id, ins.gt_id), full & (np.arange(W) % 2 == 0))
        assert len(scene.gt_info(im_id)) == scene.n_instances(im_id)
    assert scene.has_masks() and scene.has_masks(paths.MASK_FULL)


def test_depth_is_png_times_depth_scale_in_the_asked_type(tmp_path):
    sdir, _ = _write_scene(tmp_path / "s")
    scene = SceneReader(sdir)
    raw = np.arange(W * H, dtype=np.uint16).reshape(H, W) * 1000 + 10
    np.testing.assert_array_equal(scene.depth(10), raw * 0.5)
    d32 = scene.depth(10, np.float32, size=(W, H))
    assert d32.dtype == np.float32
    np.testing.assert_array_equal(d32, raw.astype(np.float32) * np.float32(0.5))
    with pytest.raises(SogtError, match=f"is {W}x{H}, the images are 9x6"):
        scene.depth(10, size=(9, H))


def test_gt_info_missing_or_not_one_per_instance(tmp_path):
    scene = SceneReader(_write_scene(tmp_path / "a", gt_info=False)[0])
    with pytest.raises(SogtError, match="has no scene_gt_info.json"):
        scene.gt_info(2)
    sdir, _ = _write_scene(tmp_path / "b")
    _edit(sdir / paths.SCENE_GT_INFO, lambda d: d["2"].pop())
    scene = SceneReader(sdir)  # opens: only the jobs that need gt_info refuse it
    assert "image 2: does not list one entry per GT instance" in scene.gt_info_problem
    with pytest.raises(SogtError, match="one entry per GT instance"):
        scene.gt_info(10)
    _edit(sdir / paths.SCENE_GT_INFO, lambda d: d["10"][0].update(visib_fract=2.0))
    assert "visib_fract" in SceneReader(sdir).gt_info_problem


def test_bad_scene_files_are_refused_on_opening_naming_image_and_instance(tmp_path):
    sdir, _ = _write_scene(tmp_path / "s")
    cam_path, gt_path = sdir / paths.SCENE_CAMERA, sdir / paths.SCENE_GT
    cam_text, gt_text = cam_path.read_text(), gt_path.read_text()
    _edit(cam_path, lambda d: d.pop("10"))
    with pytest.raises(SogtError, match="has no camera for image 10"):
        SceneReader(sdir)
    cam_path.write_text(cam_text)
    _edit(cam_path, lambda d: d["2"].update(cam_K=[50, 0, 4, 0, -50, 3, 0, 0, 1]))
    with pytest.raises(SogtError, match="image 2: camera K is singular or not a pinhole"):
        SceneReader(sdir)
    cam_path.write_text(cam_text)
    _edit(gt_path, lambda d: d["2"][1].update(cam_R_m2c=[1, 0, 0, 0, 1, 0, 0, 0, -1]))  # a mirror
    with pytest.raises(SogtError, match="image 2 gt 1: cam_R_m2c is not a rotation"):
        SceneReader(sdir)
    gt_path.write_text(gt_text)
    _edit(gt_path, lambda d: d["10"][0].update(obj_id="one"))
    with pytest.raises(SogtError, match="image 10 gt 0 obj_id"):
        SceneReader(sdir)


def test_masks_of_another_size_or_not_images_are_refused(tmp_path):
    sdir, _ = _write_scene(tmp_path / "s")
    scene = SceneReader(sdir)
    assert mask_size(scene.mask_path(2, 0)) == (W, H)
    with pytest.raises(SogtError, match=f"is {W}x{H}, the images are {W}x{H + 1}"):
        scene.mask(2, 0, size=(W, H + 1))
    with pytest.raises(SogtError):
        scene.mask(2, 5)  # no such file
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all, long enough")
    with pytest.raises(SogtError, match="cannot read mask"):
        read_mask(bad)
    with pytest.raises(SogtError, match="cannot read mask"):
        mask_size(bad)
    # A mask in another format: the size from Pillow, any non-zero value inside.
    bmp = tmp_path / "m.bmp"
    mask = np.zeros((3, 5, 3), np.uint8)
    mask[1, 2] = 7
    iio.imwrite(bmp, mask)
    assert mask_size(bmp) == (5, 3)
    np.testing.assert_array_equal(read_mask(bmp), mask[..., 0] > 0)


def test_a_colour_mask_is_inside_where_any_colour_channel_is(tmp_path):
    """Against a per-pixel rule: inside where R, G or B is non-zero, whatever the alpha (a
    mask drawn in green alone read as empty when only the first channel counted)."""
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 2, (6, 7, 4), dtype=np.uint8) * rng.integers(1, 256, (6, 7, 4), dtype=np.uint8)
    for channels in (3, 4):
        path = tmp_path / f"m{channels}.png"
        iio.imwrite(path, pixels[..., :channels])
        want = np.array([[any(pixels[y, x, c] for c in range(3)) for x in range(7)] for y in range(6)])
        np.testing.assert_array_equal(read_mask(path), want)
    green = np.zeros((6, 7, 3), np.uint8)
    green[2:4, 1:5, 1] = 255
    iio.imwrite(tmp_path / "g.png", green)
    assert read_mask(tmp_path / "g.png").sum() == 8


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # imageio's plugins, tried on the garbage bytes
def test_read_rgb_grey_alpha_and_sixteen_bit(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    np.testing.assert_array_equal(read_rgb(iio.imwrite("<bytes>", grey, extension=".png")), np.dstack([grey] * 3))
    rgba = np.random.default_rng(0).integers(0, 256, (3, 4, 4), dtype=np.uint8)
    path = tmp_path / "a.png"
    iio.imwrite(path, rgba)
    out = read_rgb(path)
    np.testing.assert_array_equal(out, rgba[..., :3])
    assert out.flags.c_contiguous
    deep = np.array([[0, 257, 65535]], np.uint16)  # 257 = 65535 / 255: one 8-bit step
    np.testing.assert_array_equal(read_rgb(iio.imwrite("<bytes>", deep, extension=".png"))[..., 0], [[0, 1, 255]])
    with pytest.raises(SogtError, match="cannot read image frame 7"):
        read_rgb(b"garbage", "frame 7")


def test_rgb_file_and_image_size(tmp_path):
    sdir, _ = _write_scene(tmp_path / "ds" / "train_pbr")
    scene = SceneReader(sdir)
    with pytest.raises(SogtError, match="no RGB image for image 2"):
        rgb_file(sdir, 2)
    paths.rgb_path(sdir, 2, "png").parent.mkdir()
    iio.imwrite(paths.rgb_path(sdir, 2, "png"), np.zeros((H, W, 3), np.uint8))
    assert rgb_file(sdir, 2) == paths.rgb_path(sdir, 2, "png")
    ds = tmp_path / "ds"
    assert image_size(ds, scene) == (W, H)  # from the first image: no camera.json
    for stray in (".DS_Store", "._000002.png", "0_notes.txt"):  # sorted before the image
        (paths.rgb_path(sdir, 2, "png").parent / stray).write_bytes(b"\0\5Mac OS X junk")
    assert image_size(ds, scene) == (W, H)
    with pytest.raises(SogtError, match="cannot tell the image size"):
        image_size(ds)
    records.CAMERA.write(ds / paths.CAMERA, records.camera_file(K, 640, 480, 1.0))
    assert image_size(ds, scene) == (640, 480)
    (ds / paths.CAMERA).write_text(json.dumps({"width": 640}))
    with pytest.raises(SogtError, match="one of width and height, not both"):
        image_size(ds, scene)


def test_split_dir_and_scene_listing(tmp_path):
    ds = tmp_path / "ds"
    _write_scene(ds / "train_pbr", 3)
    _write_scene(ds / "train_pbr", 1)
    (ds / "train_pbr" / "000002").mkdir()  # no scene_gt.json: not a scene
    (ds / "train_pbr" / "12345").mkdir()  # five digits
    (ds / "models").mkdir()
    split = split_dir(ds, "train_pbr")
    assert [p.name for p in list_scene_dirs(split)] == ["000001", "000003"]
    with pytest.raises(SogtError, match=r"split 'test' not found .* \(found: train_pbr\)"):
        split_dir(ds, "test")
    with pytest.raises(SogtError, match="plain folder name"):
        split_dir(ds, "../ds/train_pbr")
    with pytest.raises(SogtError, match="dataset folder not found"):
        split_dir(tmp_path / "nowhere", "train_pbr")
    with pytest.raises(SogtError, match="is a file, not a dataset folder"):
        split_dir(ds / "train_pbr" / "000001" / paths.SCENE_GT, "train_pbr")
    assert existing_dataset(ds) == ds
    (ds / "train_pbr" / "000001" / "scene_gt.json").rename(ds / "train_pbr" / "12345" / "scene_gt.json")
    (ds / "train_pbr" / "notes").mkdir()  # neither digits nor a scene_gt.json: no word about it
    with pytest.warns(SogtWarning, match=r"not read as scene folders: 000001 \(no scene_gt.json\), "
                                         r"000002 \(no scene_gt.json\), 12345 \(not six digits\)$"):
        assert [p.name for p in scene_dirs(split)] == ["000003"]
    with pytest.warns(SogtWarning), pytest.raises(SogtError, match=r"--scenes 1: no scene 000001 in .* \(found: 3\)"):
        scene_dirs(split, [3, 1])
    (ds / "train_pbr" / "000003" / "scene_gt.json").unlink()  # none read: one error, no warning before it
    with pytest.raises(SogtError, match=r"holds no scene folders with scene_gt.json \(not read: 000001 \(no "):
        scene_dirs(split)


def test_one_image_s_decoded_entries_make_the_frame_a_scene_reader_makes():
    """A shard's per-image camera and gt entries (the trainer's ShardDataset) give the same
    Frame as the scene-wise reader; a mirrored R is refused by the same check."""
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    camera = records.IMAGE_CAMERA.decode(json.dumps(records.camera_entry(K, 0.25)), "camera")
    gts = records.IMAGE_GT.decode(json.dumps([records.gt_entry(R, [1.0, 2.0, 700.0], 3),
                                              records.gt_entry(np.eye(3), [0.0, 0.0, 900.0], 5)]), "gt")
    frame = image_frame(4, 7, camera, gts)
    assert (frame.scene_id, frame.im_id, frame.depth_scale) == (4, 7, 0.25)
    np.testing.assert_array_equal(frame.K, K)
    assert [(i.gt_id, i.obj_id) for i in frame.instances] == [(0, 3), (1, 5)]
    np.testing.assert_allclose(frame.instances[0].R, R, atol=1e-12)
    np.testing.assert_array_equal(frame.instances[0].t, [1.0, 2.0, 700.0])
    mirrored = records.IMAGE_GT.decode(json.dumps([records.gt_entry(R @ np.diag([1.0, 1.0, -1.0]), [0, 0, 700.0], 3)]),
                                       "gt")
    with pytest.raises(SogtError):
        image_frame(4, 7, camera, mirrored)

