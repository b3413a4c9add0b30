"""train.zoom: the crop grid's pixel centres, its nearest source pixels, and crop_image
against a slow per-pixel reference of the affine crop (bilinear, low-passed when shrinking)."""

import numpy as np
import pytest

pytest.importorskip("torch")

from sogt.gt.dzi import zoom_box  # noqa: E402
from sogt.train.zoom import crop_image, grid, nearest_pixels  # noqa: E402


def affine_crop_reference(image, x0, y0, side, res):
    """(C, res, res) float: crop pixel j at image x = x0 - 0.5 + (j + 0.5) side / res, a
    triangle filter as wide as max(1, side / res) source pixels, renormalised where it leaves
    the box (Pillow's BILINEAR); the box is image[y0:y0+side, x0:x0+side], zeros outside."""
    box = np.zeros((side, side, image.shape[2]))
    h, w = image.shape[:2]
    u0, v0, u1, v1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if u0 < u1 and v0 < v1:
        box[v0 - y0:v1 - y0, u0 - x0:u1 - x0] = image[v0:v1, u0:u1]
    ratio = side / res
    support = max(1.0, ratio)
    weights = np.zeros((res, side))
    for j in range(res):
        centre = (j + 0.5) * ratio  # in the box's continuous coordinates (pixel k spans [k, k+1))
        for k in range(side):
            weights[j, k] = max(0.0, 1.0 - abs(k + 0.5 - centre) / support)
        weights[j] /= weights[j].sum()
    return np.stack([weights @ box[..., c] @ weights.T for c in range(box.shape[2])])


def test_crop_follows_bop_pixel_centres():
    img = np.zeros((60, 80, 3), np.uint8)
    img[..., 0] = np.arange(80)[None, :]
    img[..., 1] = np.arange(60)[:, None]
    # scale == res: crop pixel j sits exactly on image pixel cx - res/2 + j + 0.5.
    crop = crop_image(img, np.array([40.5, 30.5]), 16.0, 16)
    assert np.array_equal(crop[0, 0, :], np.arange(33, 49))
    assert np.array_equal(crop[1, :, 0], np.arange(23, 39))
    # Twice the resolution: crop pixel j samples x0 - 0.5 + (j + 0.5) / 2, bilinear.
    up = crop_image(img, np.array([40.5, 30.5]), 16.0, 32)
    x = 33 - 0.5 + (np.arange(32) + 0.5) / 2  # a linear ramp interpolates to itself
    assert np.abs(up[0, 5].astype(float) - x).max() <= 0.5
    # Off the image is black; a box off whole pixels is refused.
    assert crop_image(img, np.array([2.5, 2.5]), 8.0, 8)[:, :2, :2].max() == 0
    with pytest.raises(ValueError):
        crop_image(img, np.array([40.0, 30.5]), 16.0, 16)


def test_grid_and_nearest_pixels_by_hand():
    """A 4 px crop of side 8 around (10, 20): its pixels are 2 px apart, centred at 7, 9, 11,
    13 (x) and 17, 19, 21, 23 (y); they round to themselves."""
    xs, ys = grid(np.array([10.0, 20.0]), 8.0, 4)
    np.testing.assert_array_equal(xs, [7.0, 9.0, 11.0, 13.0])
    np.testing.assert_array_equal(ys, [17.0, 19.0, 21.0, 23.0])
    u, v = nearest_pixels(np.array([10.0, 20.0]), 8.0, 4)
    assert u.shape == v.shape == (4, 4) and u.dtype == v.dtype == np.int64
    np.testing.assert_array_equal(u[2], [7, 9, 11, 13])  # columns vary along a row
    np.testing.assert_array_equal(v[:, 1], [17, 19, 21, 23])  # rows down a column
    # A 3 px crop of side 5 around (0, 0): centres at -5/3, 0, 5/3, to the nearest pixel, off the image too.
    u, _ = nearest_pixels(np.array([0.0, 0.0]), 5.0, 3)
    np.testing.assert_array_equal(u[0], [-2, 0, 2])


@pytest.mark.parametrize("side, res", [(16, 16), (32, 16), (40, 16), (37, 16), (16, 32), (10, 24)])
def test_crop_image_is_the_affine_crop(side, res):
    """Shrinking (side > res), copying and enlarging, inside the image and across its corner."""
    rng = np.random.default_rng(side * 100 + res)
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    for x0, y0 in ((20, 10), (-5, 50)):
        center = np.array([x0 + (side - 1) / 2, y0 + (side - 1) / 2])
        crop = crop_image(img, center, float(side), res)
        assert crop.shape == (3, res, res) and crop.dtype == np.uint8
        want = affine_crop_reference(img, x0, y0, side, res)
        assert np.abs(crop.astype(float) - want).max() <= 1.0  # uint8 rounding


def test_every_zoom_box_is_a_whole_pixel_crop():
    img = np.zeros((48, 64, 3), np.uint8)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, y = rng.uniform(-10, 60), rng.uniform(-10, 40)
        center, scale = zoom_box([x, y, rng.uniform(1, 30), rng.uniform(1, 30)], rng, (64, 48))
        assert crop_image(img, center, scale, 8).shape == (3, 8, 8)
