"""sogt.testing: the builders of test data give what they say: random poses where asked, a BOP
dataset whose masks, depth and gt_info agree with an independent ray-box intersection, material
folders in cc_textures' layout, the dome, a tiny path-traced image, the one-line summary."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from conftest import cube_object
from reference import ray_box
from sogt.bop.scenewise import SceneReader, image_size, list_scene_dirs, split_dir
from sogt.camera import Camera, project, transform
from sogt.catalog import load_object_set
from sogt.catalog.objectset import ObjectSet
from sogt.testing import dome_height, make_bop_dataset, make_material_folder, pose_summary, random_poses, render_shapes

K = np.array([[300.0, 0.0, 31.5], [0.0, 300.0, 23.5], [0.0, 0.0, 1.0]])
W, H = 64, 48


def test_random_poses_put_origins_where_asked():
    poses = random_poses(np.random.default_rng(0), 30, K, W, H, z_range=(600.0, 900.0), centres=(0.25, 0.5))
    R = np.stack([p[0] for p in poses])
    t = np.stack([p[1] for p in poses])
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    assert ((600.0 <= t[:, 2]) & (t[:, 2] <= 900.0)).all()
    uv = project(K, t)
    assert ((0.25 * W <= uv[:, 0]) & (uv[:, 0] <= 0.5 * W) & (0.25 * H <= uv[:, 1]) & (uv[:, 1] <= 0.5 * H)).all()
    again = random_poses(np.random.default_rng(0), 30, K, W, H, z_range=(600.0, 900.0), centres=(0.25, 0.5))
    np.testing.assert_array_equal(np.stack([p[1] for p in again]), t)  # seeded


def test_make_bop_dataset_agrees_with_ray_box_intersection(tmp_path):
    """One cube per image: its visible mask is exactly the pixels whose ray K⁻¹ [u, v, 1] meets
    the cube, its depth the ray's entry depth (to the 0.1 mm depth unit), and gt_info counts them."""
    objset = ObjectSet("cube", {1: cube_object(1, 100.0)}, K=K, width=W, height=H)
    root = make_bop_dataset(tmp_path, objset, n_images=2, per_image=1, seed=1, z_range=(600.0, 900.0),
                            centres=(0.4, 0.6))
    assert json.loads((root / "camera.json").read_text()) == {
        "cx": 31.5, "cy": 23.5, "fx": 300.0, "fy": 300.0, "width": W, "height": H, "depth_scale": 0.1}
    scene = root / "train_pbr" / "000000"
    gt = json.loads((scene / "scene_gt.json").read_text())
    infos = json.loads((scene / "scene_gt_info.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    assert sorted(gt) == sorted(infos) == sorted(cams) == ["0", "1"]
    for im_id in (0, 1):
        (inst,) = gt[str(im_id)]
        (info,) = infos[str(im_id)]
        assert inst["obj_id"] == 1 and cams[str(im_id)]["cam_K"] == K.ravel().tolist()
        R, t = np.reshape(inst["cam_R_m2c"], (3, 3)), np.array(inst["cam_t_m2c"])
        depth = iio.imread(scene / "depth" / f"{im_id:06d}.png") * 0.1
        visib = iio.imread(scene / "mask_visib" / f"{im_id:06d}_000000.png") > 0
        full = iio.imread(scene / "mask" / f"{im_id:06d}_000000.png") > 0
        want = np.zeros((H, W))
        for v in range(H):
            for u in range(W):
                s = ray_box(-R.T @ t, R.T @ np.linalg.solve(K, [u, v, 1.0]), np.full(3, -50.0), np.full(3, 50.0))
                want[v, u] = 0.0 if s is None else s
        np.testing.assert_array_equal(visib, want > 0)
        np.testing.assert_array_equal(full, visib)  # alone in the image: nothing hides it
        np.testing.assert_allclose(depth, want, atol=0.05 + 1e-9)
        ys, xs = np.nonzero(visib)
        # bop_toolkit's calc_2d_bbox: w, h are max - min, without the + 1.
        assert info["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
        assert info["px_count_visib"] == info["px_count_valid"] == visib.sum()
        assert info["visib_fract"] == pytest.approx(visib.sum() / info["px_count_all"])


def test_make_material_folder_layout_and_maps(tmp_path):
    root = make_material_folder(tmp_path / "cc", {"Bricks01": ("Color", "Roughness"),
                                                  "Metal02": ("Metalness", "Displacement", "NormalGL", "NormalDX")},
                                size=16, seed=4)
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == ["Bricks01/Bricks01_2K-PNG_Color.png", "Bricks01/Bricks01_2K-PNG_Roughness.png",
                     "Metal02/Metal02_2K-PNG_Displacement.png", "Metal02/Metal02_2K-PNG_Metalness.png",
                     "Metal02/Metal02_2K-PNG_NormalDX.png", "Metal02/Metal02_2K-PNG_NormalGL.png"]
    read = {f.split("_2K-PNG_")[1][:-4]: iio.imread(root / f) for f in files}
    ramp = np.round(np.arange(16) / 15 * 255).astype(np.uint8)
    np.testing.assert_array_equal(read["Color"][0, :, 0], ramp)  # red follows x, green y
    np.testing.assert_array_equal(read["Color"][:, 0, 1], ramp)
    assert read["Color"].shape == (16, 16, 3) and np.unique(read["Color"][..., 2]).size == 1
    assert np.unique(read["Roughness"]).size == 1 and 0.3 * 255 <= read["Roughness"][0, 0] <= 0.7 * 255 + 1
    np.testing.assert_array_equal(read["Metalness"][:, 8:], 255)
    np.testing.assert_array_equal(read["Metalness"][:, :8], 0)
    np.testing.assert_array_equal(read["Displacement"], (dome_height(16) * 255 + 0.5).astype(np.uint8))
    gl, dx = read["NormalGL"].astype(int), read["NormalDX"].astype(int)
    np.testing.assert_array_equal(gl[..., [0, 2]], dx[..., [0, 2]])
    assert np.abs(gl[..., 1] + dx[..., 1] - 255).max() <= 1  # DirectX flips green
    again = make_material_folder(tmp_path / "again", {"Bricks01": ("Color",)}, size=16, seed=4)
    np.testing.assert_array_equal(iio.imread(again / "Bricks01/Bricks01_2K-PNG_Color.png"), read["Color"])


@pytest.mark.parametrize("size", [5, 8, 33])
def test_dome_height_is_one_minus_four_r_squared(size):
    dome = dome_height(size)
    want = np.zeros((size, size))
    for i in range(size):
        for j in range(size):
            r2 = (i / (size - 1) - 0.5) ** 2 + (j / (size - 1) - 0.5) ** 2
            want[i, j] = max(0.0, 1.0 - 4.0 * r2)
    np.testing.assert_allclose(dome, want, atol=1e-15)
    assert dome[0, 0] == 0.0 and dome[0, size // 2] >= 0.0 and dome.max() <= 1.0
    if size % 2:
        assert dome[size // 2, size // 2] == 1.0  # the centre pixel is the top


def test_render_shapes_sees_opencv_axes_and_integer_pixel_centres():
    """A black ball of 2 px radius centred on pixel (12, 9) before a constant sky: the pixels
    wholly inside its disc are black, those wholly outside the sky's colour."""
    K_small = np.array([[20.0, 0.0, 8.0], [0.0, 20.0, 6.0], [0.0, 0.0, 1.0]])
    black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
    # x right, y down, z forward, metres: (0.2, 0.15, 1) projects at (8 + 4, 6 + 3).
    ball = {"ball": {"type": "sphere", "center": [0.2, 0.15, 1.0], "radius": 0.1, "bsdf": black}}
    sky = {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.25, 1.0]}}}
    image = render_shapes(ball, sky, (np.eye(3), np.zeros(3)), Camera(K_small, 16, 12), spp=4)
    assert image.shape == (12, 16, 3) and image.dtype == np.float64
    v, u = np.mgrid[0:12, 0:16]
    r = np.hypot(u - 12, v - 9)
    np.testing.assert_array_equal(image[r < 2 - np.sqrt(0.5)], 0.0)
    np.testing.assert_allclose(image[r > 2 + np.sqrt(0.5)], np.broadcast_to([0.5, 0.25, 1.0], ((r > 2.71).sum(), 3)),
                               rtol=1e-6)


def test_pose_summary_by_hand():
    errors = {"rot_deg": np.array([1.0, 3.0, 10.0, 2.0]), "t_mm": np.array([5.0, 1.0, 3.0, 7.0]),
              "add_d": np.array([0.01, 0.07, 0.2, 0.04])}
    line = pose_summary(errors)
    assert line.startswith("median rotation   2.50 deg (chance ")
    assert line.endswith("translation    4.0 mm, ADD(-S) 0.1d  75.0%, 0.05d  50.0% over 4 instances")


@pytest.fixture(scope="module")
def demo_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    return make_bop_dataset(root, load_object_set("demo"), n_images=3, per_image=6, seed=3)


def test_a_demo_dataset_s_masks_depth_and_gt_info_obey_bops_identities(demo_dataset):
    scene = SceneReader(list_scene_dirs(split_dir(demo_dataset, "train_pbr"))[0])
    W, H = image_size(demo_dataset, scene)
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


def test_a_demo_dataset_s_depth_is_the_camera_z_within_half_a_depth_step(demo_dataset):
    from sogt.render.raycast import RayCaster
    from sogt.gt import first_hit

    objset = load_object_set("demo")
    caster = RayCaster(objset.objects)
    scene = SceneReader(list_scene_dirs(split_dir(demo_dataset, "train_pbr"))[0])
    frame = scene.frame(0)
    hits = caster.cast_frame(frame.K, [(i.R, i.t) for i in frame.instances], [i.obj_id for i in frame.instances], 640, 480)
    ids, z = first_hit(hits.inst, hits.u, hits.v, hits.z, 640, 480)
    depth = scene.depth(0)
    assert np.abs(depth[ids >= 0] - z[ids >= 0]).max() <= frame.depth_scale / 2 + 1e-9
    assert (depth[ids < 0] == 0).all()
