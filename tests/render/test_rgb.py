"""The RGB pass's camera and colours (sogt.render.rgb): an emitting square projected with K
covers exactly the pixels Mitsuba renders it on (tiny images, 64 spp), fx != fy as the module
docstring bounds it; the camera frame; sRGB decoding; the texture atlas by hand."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import cube_object
from sogt.render.rgb import (ATLAS_PAD, TextureAtlas, camera_to_world_mitsuba, linear_from_srgb, sensor_dict,
                             srgb_bitmap, texture_atlas)

W, H = 48, 32
SQUARE_CAM = np.array([30.0, -20.0, 800.0])  # the square's centre in the camera frame, mm
HALF = 100.0  # mm


def render_square(K, R_w2c, t_w2c, spp=64):
    """(H, W) radiance of an emitting square (radiance 1) facing the camera, its sides along
    the image axes, centred at SQUARE_CAM: each pixel's value is the share of it covered."""
    from sogt.render.variant import set_variant

    set_variant(None)
    import mitsuba as mi

    R_c2w = R_w2c.T
    T = np.eye(4)
    # A rectangle spans [-1, 1]² of its xy plane and emits along its +z: towards the camera.
    T[:3, 0], T[:3, 1], T[:3, 2] = R_c2w[:, 0] * HALF * 1e-3, -R_c2w[:, 1] * HALF * 1e-3, -R_c2w[:, 2]
    T[:3, 3] = (R_c2w @ (SQUARE_CAM - t_w2c)) * 1e-3
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 2},
        "sensor": sensor_dict(R_w2c, t_w2c, K, W, H, spp),
        "square": {"type": "rectangle", "to_world": mi.ScalarTransform4f(T.tolist()),
                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}})
    return np.asarray(mi.render(scene, spp=spp, seed=0), np.float64)[..., 0]


def covered(lo, hi, n):
    """Share of each pixel k of n, spanning [k - 0.5, k + 0.5] (BOP's centres), inside [lo, hi]."""
    k = np.arange(n)
    return np.clip(np.minimum(k + 0.5, hi) - np.maximum(k - 0.5, lo), 0.0, 1.0)


def centroid(img):
    vv, uu = np.mgrid[:img.shape[0], :img.shape[1]]
    return np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()


def random_camera(seed):
    R_w2c = Rotation.random(random_state=seed).as_matrix()
    return R_w2c, -R_w2c @ np.array([100.0, -200.0, 300.0])


def test_a_square_projected_with_k_covers_the_pixels_mitsuba_renders_it_on():
    K = np.array([[60.0, 0.0, 20.3], [0.0, 60.0, 13.7], [0.0, 0.0, 1.0]])  # principal point off centre
    img = render_square(K, *random_camera(0))
    centre = K[:2, :2] @ SQUARE_CAM[:2] / SQUARE_CAM[2] + K[:2, 2]
    half_px = K[0, 0] * HALF / SQUARE_CAM[2]
    share = np.outer(covered(centre[1] - half_px, centre[1] + half_px, H),
                     covered(centre[0] - half_px, centre[0] + half_px, W))
    # Pixels wholly outside or inside are exact; the edges are within the samples' noise.
    np.testing.assert_array_equal(img[share == 0], 0.0)
    np.testing.assert_array_equal(img[share == 1], 1.0)
    assert np.abs(img - share).max() < 0.3
    assert img.sum() == pytest.approx(share.sum(), rel=0.01)
    # Half a pixel off (OpenCV's centres against Mitsuba's) would move this by 0.5.
    np.testing.assert_allclose(centroid(img), centre, atol=0.05)


def test_unequal_focal_lengths_render_with_their_geometric_mean():
    K = np.array([[64.0, 0.0, 23.5], [0.0, 56.0, 15.5], [0.0, 0.0, 1.0]])
    img = render_square(K, *random_camera(1))
    f = np.sqrt(K[0, 0] * K[1, 1])
    exact = K[:2, :2] @ SQUARE_CAM[:2] / SQUARE_CAM[2] + K[:2, 2]
    np.testing.assert_allclose(centroid(img), K[:2, 2] + f * SQUARE_CAM[:2] / SQUARE_CAM[2], atol=0.05)
    # The docstring's bound: |fx - fy| / (2 f) x half the image size, here (W/2, H/2).
    bound = abs(K[0, 0] - K[1, 1]) / (2 * f) * np.array([W, H]) / 2
    assert (np.abs(centroid(img) - exact) <= bound + 0.05).all()


def test_the_camera_frame_flips_x_and_y_and_sits_at_the_centre_in_metres():
    R_w2c, t_w2c = random_camera(2)
    T = camera_to_world_mitsuba(R_w2c, t_w2c)
    np.testing.assert_allclose(T[:3, :3], R_w2c.T @ np.diag([-1.0, -1.0, 1.0]), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.3], atol=1e-15)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)  # a rotation: Mitsuba refuses mirrors


def test_the_sensor_s_field_of_view_and_principal_point():
    K = np.array([[500.0, 0.0, 300.0], [0.0, 500.0, 250.0], [0.0, 0.0, 1.0]])
    sensor = sensor_dict(np.eye(3), np.zeros(3), K, 640, 480, 4)
    assert sensor["fov"] == pytest.approx(np.degrees(2 * np.arctan(320 / 500)), rel=1e-14)
    assert sensor["fov_axis"] == "x" and sensor["sampler"]["sample_count"] == 4
    # Mitsuba's offsets are fractions of the image, against the image's direction, from its
    # centre to the principal point's Mitsuba pixel coordinate cx + 0.5.
    assert sensor["principal_point_offset_x"] == pytest.approx(-(300.5 - 320) / 640)
    assert sensor["principal_point_offset_y"] == pytest.approx(-(250.5 - 240) / 480)
    assert (sensor["film"]["width"], sensor["film"]["height"]) == (640, 480)


def test_srgb_bytes_decode_to_linear_by_the_srgb_curve():
    def curve(c):
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

    colours = np.array([[0.0, 10 / 255, 128 / 255], [1.0, -0.2, 1.3], [0.5, 0.2, 0.04]])
    got = linear_from_srgb(colours)
    assert got.dtype == np.float32 and got.shape == (3, 3)
    # Quantised to bytes first: 0.5 is byte 128, 0.2 byte 51, 0.04 byte 10; clipped to [0, 1].
    want = [[0.0, curve(10 / 255), curve(128 / 255)], [1.0, 0.0, 1.0],
            [curve(128 / 255), curve(51 / 255), curve(10 / 255)]]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=0)


def test_an_srgb_bitmap_keeps_its_bytes_and_is_marked_srgb():
    data = np.random.default_rng(0).integers(0, 256, (4, 5, 3), np.uint8)
    data.flags.writeable = False  # as cached models' textures are
    bitmap = srgb_bitmap(data)
    assert bitmap.srgb_gamma()
    np.testing.assert_array_equal(np.array(bitmap), data)


def textured(obj_id, texture, uv=None):
    cube = cube_object(obj_id)
    uv = np.random.default_rng(obj_id).random((len(cube.vertices), 2)) if uv is None else uv
    return replace(cube, texture=texture, uv=uv.astype(np.float32))


def test_the_atlas_stacks_padded_textures_and_maps_texel_centres_onto_them():
    rng = np.random.default_rng(4)
    a, b = rng.integers(0, 256, (3, 5, 3), np.uint8), rng.integers(0, 256, (4, 2, 3), np.uint8)
    tiled = textured(9, a, np.full((8, 2), 1.5))  # uv beyond [0, 1]: a texture that repeats
    atlas = texture_atlas([textured(7, b), cube_object(2), tiled, textured(4, a)])
    p = ATLAS_PAD
    # In obj_id order, a shelf each, as wide as the widest texture and its pads.
    assert atlas.rects == {4: (p, p, 5, 3), 7: (p, 3 + 3 * p, 2, 4)}
    assert atlas.image.shape == (3 + 4 + 4 * p, 5 + 2 * p, 3)
    np.testing.assert_array_equal(atlas.image[:3 + 2 * p, :5 + 2 * p], np.pad(a, ((p, p), (p, p), (0, 0)), "edge"))
    np.testing.assert_array_equal(atlas.image[3 + 2 * p:, :2 + 2 * p], np.pad(b, ((p, p), (p, p), (0, 0)), "edge"))
    # Each texel centre's uv (v up) lands on that texel in the atlas (v down).
    for obj_id, tex in ((4, a), (7, b)):
        h, w = tex.shape[:2]
        ii, jj = np.mgrid[:h, :w]
        uv = np.c_[(jj.ravel() + 0.5) / w, 1 - (ii.ravel() + 0.5) / h]
        xy = atlas.uv(obj_id, uv) * [atlas.image.shape[1], atlas.image.shape[0]]
        np.testing.assert_array_equal(atlas.image[np.floor(xy[:, 1]).astype(int), np.floor(xy[:, 0]).astype(int)],
                                      tex.reshape(-1, 3))
    assert texture_atlas([cube_object(1), tiled]) is None


def test_atlas_uv_clips_to_the_texture():
    atlas = TextureAtlas(np.zeros((50, 28, 3), np.uint8), {5: (4, 10, 20, 30)})
    got = atlas.uv(5, np.array([[0.0, 0.0], [1.0, 1.0], [1.5, -0.5], [0.5, 0.5]]))
    np.testing.assert_allclose(got, [[4 / 28, 40 / 50], [24 / 28, 10 / 50], [24 / 28, 40 / 50], [14 / 28, 25 / 50]],
                               rtol=1e-6)
    assert got.dtype == np.float32
