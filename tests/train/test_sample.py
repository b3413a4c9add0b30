"""train.sample: one crop's targets against a per-pixel reference on a synthetic instance
(nearest-pixel sampling, masks, regions, Q0 on the camera ray through P0), the stored-Q0
source, and the region helpers against brute force."""

import numpy as np
import pytest

pytest.importorskip("torch")

from scipy.spatial.transform import Rotation  # noqa: E402

from conftest import LM_K  # noqa: E402
from sogt.camera import camera_center_in_model  # noqa: E402
from sogt.gt.dzi import zoom_box  # noqa: E402
from sogt.gt.selfocc import q0_channels, q0_from_p0  # noqa: E402
from sogt.gt.targets import InstanceTargets  # noqa: E402
from sogt.train.augment import IDENTITY  # noqa: E402
from sogt.train.sample import (SampleConfig, SampleObject, make_sample, nearest_region, normalise,  # noqa: E402
                               region_centers)
from sogt.train.zoom import crop_image, nearest_pixels  # noqa: E402

W, H = 160, 120
BOX_MIN, BOX_MAX = np.array([-50.0, -40.0, -30.0]), np.array([50.0, 40.0, 30.0])
XYXY = [60, 40, 89, 69]  # the instance's 30 x 30 target window


def instance(with_q=False):
    """A synthetic instance: a disc of full mask in the window, its left half visible, P0
    drawn inside the cuboid (any point will do for sampling), and the pose it is seen from."""
    rng = np.random.default_rng(0)
    h = w = 30
    yy, xx = np.mgrid[0:h, 0:w]
    full = (yy - 14.5) ** 2 + (xx - 14.5) ** 2 < 14 ** 2
    visib = full & (xx < 18)
    p0 = np.where(full[..., None], rng.uniform(BOX_MIN, BOX_MAX, (h, w, 3)), 0.0).astype(np.float32)
    R = Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix()
    t = np.array([30.0, -20.0, 700.0])
    q6 = valid = None
    if with_q:
        q0, ok = q0_from_p0(p0.reshape(-1, 3).astype(np.float64), camera_center_in_model(R, t), BOX_MIN, BOX_MAX)
        q6 = q0_channels(q0).reshape(h, w, 6).astype(np.float32)
        valid = ok.reshape(h, w, 3)
    target = InstanceTargets(0, 1, XYXY, p0, full, visib, q6=q6, valid=valid)
    regions = rng.uniform(BOX_MIN, BOX_MAX, (8, 3))
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return rgb, (R, t), target, SampleObject(BOX_MIN, BOX_MAX, regions)


def test_the_sample_is_the_targets_at_the_nearest_source_pixels():
    rgb, pose, target, obj = instance()
    cfg = SampleConfig(in_res=32, out_res=12, augment=0.0, erosion="output")  # no erosion at strength 0
    bbox = [62, 41, 26, 28]
    s = make_sample(rgb, LM_K, pose, bbox, target, obj, None, cfg)
    center, scale = zoom_box(bbox, None, (W, H), 0.0, 0.0)
    np.testing.assert_array_equal(s["rgb"], crop_image(rgb, center, scale, 32))
    assert s["scale"] == scale and np.array_equal(s["center"], center.astype(np.float32))
    u, v = nearest_pixels(center, scale, 12)
    np.testing.assert_array_equal(s["uv"][0], u)
    np.testing.assert_array_equal(s["uv"][1], v)
    x1, y1, x2, y2 = XYXY
    size = BOX_MAX - BOX_MIN
    o0 = camera_center_in_model(*pose)
    seen_any = 0
    for i in range(12):
        for j in range(12):
            uu, vv = u[i, j], v[i, j]
            inside = x1 <= uu <= x2 and y1 <= vv <= y2
            full = inside and target.mask_full[vv - y1, uu - x1]
            visib = inside and target.mask_visib[vv - y1, uu - x1]
            assert s["mask_full"][i, j] == full and s["mask_visib"][i, j] == visib
            assert s["loss_mask"][i, j] == full  # the default loss mask is the full one, not eroded here
            if not full:
                assert not s["xyz"][:, i, j].any() and s["region"][i, j] == 0 and not s["q"][:, i, j].any()
                continue
            p0 = target.p0[vv - y1, uu - x1].astype(np.float64)
            np.testing.assert_allclose(s["xyz"][:, i, j], (p0 - BOX_MIN) / size, rtol=1e-6)
            assert s["region"][i, j] == 1 + np.argmin(np.linalg.norm(obj.regions - p0, axis=1))
            if not visib:
                assert not s["q"][:, i, j].any() and not s["q_valid"][:, i, j].any()
                continue
            for a in range(3):  # each valid plane's Q0 lies on the ray from the camera centre through P0
                if not s["q_valid"][2 * a, i, j]:
                    continue
                q = np.zeros(3)
                axes = [b for b in range(3) if b != a]
                q[axes] = s["q"][2 * a:2 * a + 2, i, j] * size[axes] + BOX_MIN[axes]
                d_p, d_q = p0 - o0, q - o0
                assert np.linalg.norm(np.cross(d_p, d_q)) / np.linalg.norm(d_p) < 1e-3  # mm off the ray
                seen_any += 1
    assert seen_any > 10 and s["mask_visib"].sum() < s["mask_full"].sum()
    R, t = pose
    np.testing.assert_allclose(s["t"], t / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(s["R"], R.astype(np.float32))
    # No augmentation at strength 0: the identity colour, no erosion, background or dropout.
    np.testing.assert_array_equal(s["color"], IDENTITY)
    assert s["erode"] == 0 and s["background"][0] == -1 and not s["dropout"].any()


def test_the_crop_mask_is_the_visible_mask_on_the_input_grid():
    rgb, pose, target, obj = instance()
    cfg = SampleConfig(in_res=20, out_res=8, augment=0.0)
    bbox = [55, 35, 40, 40]
    s = make_sample(rgb, LM_K, pose, bbox, target, obj, None, cfg)
    u, v = nearest_pixels(*zoom_box(bbox, None, (W, H), 0.0, 0.0), 20)
    x1, y1, x2, y2 = XYXY
    want = np.zeros((20, 20), bool)
    for i in range(20):
        for j in range(20):
            if x1 <= u[i, j] <= x2 and y1 <= v[i, j] <= y2:
                want[i, j] = target.mask_visib[v[i, j] - y1, u[i, j] - x1]
    np.testing.assert_array_equal(s["crop_mask"], want)


def test_the_visible_loss_mask_labels_regions_only_where_seen():
    rgb, pose, target, obj = instance()
    bbox = [62, 41, 26, 28]
    s = make_sample(rgb, LM_K, pose, bbox, target, obj, None,
                    SampleConfig(in_res=16, out_res=12, augment=0.0, loss_mask="visible", erosion="output"))
    np.testing.assert_array_equal(s["loss_mask"], s["mask_visib"])
    np.testing.assert_array_equal(s["region"] > 0, s["mask_visib"] > 0)


def test_stored_q0_is_the_recomputed_one_for_the_same_pose():
    rgb, pose, target, obj = instance(with_q=True)
    bbox = [62, 41, 26, 28]
    recomputed = make_sample(rgb, LM_K, pose, bbox, target, obj, None, SampleConfig(16, 12, 0.0))
    cfg = SampleConfig(16, 12, 0.0, q_source="precomputed")
    assert cfg.stored_q and not SampleConfig().stored_q
    stored = make_sample(rgb, LM_K, pose, bbox, target, obj, None, cfg)
    np.testing.assert_array_equal(stored["q_valid"], recomputed["q_valid"])
    np.testing.assert_allclose(stored["q"], recomputed["q"], atol=1e-5)
    assert recomputed["q_valid"].sum() > 10


def test_the_same_seed_gives_the_same_augmented_sample():
    rgb, pose, target, obj = instance()
    cfg = SampleConfig(in_res=16, out_res=8, augment=1.0)
    a = make_sample(rgb, LM_K, pose, [62, 41, 26, 28], target, obj, np.random.default_rng(3), cfg)
    b = make_sample(rgb, LM_K, pose, [62, 41, 26, 28], target, obj, np.random.default_rng(3), cfg)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_region_centres_are_farthest_point_samples():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(200, 3)) * [30.0, 20.0, 10.0]
    centres = region_centers(pts, 6)
    # Brute force: start nearest the centroid, then each time the point farthest from those taken.
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))]
    while len(chosen) < 6:
        d = np.min([np.linalg.norm(pts - pts[c], axis=1) for c in chosen], axis=0)
        chosen.append(int(np.argmax(d)))
    np.testing.assert_array_equal(centres, pts[chosen])
    assert len(region_centers(pts[:3], 10)) == 3  # never more centres than points


def test_nearest_region_and_normalise_by_hand():
    centres = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    points = np.array([[1.0, 1.0, 0.0], [9.0, -1.0, 3.0], [2.0, 7.0, 0.0], [6.0, 0.0, 0.0]])
    np.testing.assert_array_equal(nearest_region(points, centres), [0, 1, 2, 1])
    np.testing.assert_allclose(normalise(np.array([[0.0, 5.0, -5.0]]), np.array([-10.0, 0.0, -10.0]),
                                         np.array([20.0, 10.0, 20.0])), [[0.5, 0.5, 0.25]])


def test_the_jitter_has_a_strength_of_its_own():
    """jitter moves the crop as DZI does at that strength (the same draws), whatever augment;
    with jitter 0 the crop stays centred under full augmentation."""
    rgb, pose, target, obj = instance()
    bbox = [62, 41, 26, 28]
    alone = make_sample(rgb, LM_K, pose, bbox, target, obj, np.random.default_rng(5),
                        SampleConfig(in_res=32, out_res=12, augment=0.0, jitter=0.4))
    expected = zoom_box(bbox, np.random.default_rng(5), (W, H), 0.25 * 0.4, 0.25 * 0.4)
    assert alone["scale"] == expected[1] and np.array_equal(alone["center"], expected[0].astype(np.float32))
    assert not np.array_equal(expected[0], zoom_box(bbox, None, (W, H), 0.0, 0.0)[0])
    # No other augmentation came with it.
    assert np.array_equal(alone["rgb"], crop_image(rgb, *expected, 32))
    centred = make_sample(rgb, LM_K, pose, bbox, target, obj, np.random.default_rng(5),
                          SampleConfig(in_res=32, out_res=12, augment=1.0, jitter=0.0))
    center, scale = zoom_box(bbox, None, (W, H), 0.0, 0.0)
    assert centred["scale"] == scale and np.array_equal(centred["center"], center.astype(np.float32))


@pytest.mark.parametrize("loss_mask", ["full", "visible"])
def test_image_erosion_drops_the_silhouette_pixels_of_the_image(loss_mask):
    """erosion "image" (SO-Pose's): a grid point keeps its loss weight only when its source
    pixel and that pixel's four neighbours are all on the mask in the image; in every sample,
    augmented or not, with nothing left for the batch to erode, and the other draws unchanged."""
    rgb, pose, target, obj = instance()
    bbox = [62, 41, 26, 28]
    x1, y1, x2, y2 = XYXY
    image_mask = np.zeros((H, W), bool)
    image_mask[y1:y2 + 1, x1:x2 + 1] = target.mask_full if loss_mask == "full" else target.mask_visib

    def on(vv, uu):
        return 0 <= vv < H and 0 <= uu < W and image_mask[vv, uu]

    for augment in (0.0, 1.0):
        cfg = SampleConfig(in_res=32, out_res=24, augment=augment, jitter=0.0, loss_mask=loss_mask, erosion="image")
        s = make_sample(rgb, LM_K, pose, bbox, target, obj, np.random.default_rng(3), cfg)
        u, v = s["uv"].astype(int)
        want = np.array([[on(vv, uu) and on(vv - 1, uu) and on(vv + 1, uu) and on(vv, uu - 1) and on(vv, uu + 1)
                          for uu, vv in zip(ur, vr)] for ur, vr in zip(u, v)])
        np.testing.assert_array_equal(s["loss_mask"], want)
        assert 0 < want.sum() < (s["mask_full"] if loss_mask == "full" else s["mask_visib"]).sum()
        assert s["erode"] == 0
        plain = make_sample(rgb, LM_K, pose, bbox, target, obj, np.random.default_rng(3),
                            SampleConfig(in_res=32, out_res=24, augment=augment, jitter=0.0, loss_mask=loss_mask,
                                         erosion="output"))
        np.testing.assert_array_equal(s["color"], plain["color"])
        np.testing.assert_array_equal(s["dropout"], plain["dropout"])
