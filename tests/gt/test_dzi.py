"""Dynamic zoom-in windows (sogt.gt.dzi): the centred box of a bbox by hand, the jitter's
ranges (GDR-Net's uniform DZI), the snap to whole pixels, and the pixels of windows and of
dilated masks against per-pixel loops."""

import numpy as np
import pytest

from sogt.gt.dzi import DZI_PAD_SCALE, object_pixels, window_pixels, zoom_box

IMAGE = (640, 480)


class NoJitter:
    """A generator whose draws put the jitter at the middle of its range: no shift, no scaling."""

    def random(self, size=None):
        return 0.5 if size is None else np.full(size, 0.5)


def test_a_centred_box_is_the_bbox_centre_and_1_5_times_its_larger_side():
    center, scale = zoom_box([100, 50, 40, 20], None, IMAGE)
    assert scale == 60.0 and scale == DZI_PAD_SCALE * 40
    # Centred at (120, 60), the first pixel would be (90.5, 30.5): snapped half a pixel up.
    np.testing.assert_array_equal(center, [120.5, 60.5])
    center, scale = zoom_box([100.5, 50.5, 40, 20], None, IMAGE, pad_scale=1.0)  # first pixel 101: no snap
    np.testing.assert_array_equal(center, [120.5, 60.5])
    assert scale == 40.0
    # A side of odd length has its centre on a pixel; of even length, between two.
    center, scale = zoom_box([10, 10, 31, 30], None, IMAGE, pad_scale=1.0)
    assert scale == 31.0 and (center - (scale - 1) / 2 == np.floor(center - (scale - 1) / 2)).all()


def test_zero_jitter_maps_a_box_to_its_centred_window():
    rng = np.random.default_rng(0)
    for _ in range(50):
        box = [*rng.uniform(0, 400, 2), *rng.uniform(1, 200, 2)]
        centred = zoom_box(box, None, IMAGE)
        for jittered in (zoom_box(box, np.random.default_rng(1), IMAGE, scale_ratio=0.0, shift_ratio=0.0),
                         zoom_box(box, NoJitter(), IMAGE)):
            np.testing.assert_array_equal(jittered[0], centred[0])
            assert jittered[1] == centred[1]


@pytest.mark.parametrize("box", [[100.0, 80.0, 60.0, 30.0], [37.3, 12.9, 21.4, 55.2]])
def test_jitter_stays_in_its_ranges_and_fills_them(box):
    x, y, w, h = box
    rng = np.random.default_rng(2)
    draws = [zoom_box(box, rng, IMAGE, scale_ratio=0.25, shift_ratio=0.25) for _ in range(3000)]
    centers = np.array([c for c, _ in draws])
    scales = np.array([s for _, s in draws])
    side = 1.5 * max(w, h)
    # The side scaled by 1 ± 0.25 then rounded; the centre shifted by ± 0.25 (w, h) then
    # snapped by at most half a pixel.
    assert scales.min() >= round(0.75 * side) and scales.max() <= round(1.25 * side)
    assert scales.min() <= round(0.75 * side) + 1 and scales.max() >= round(1.25 * side) - 1
    shift = centers - [x + w / 2, y + h / 2]
    assert (np.abs(shift) <= 0.25 * np.array([w, h]) + 0.5).all()
    assert (shift.min(axis=0) < -0.23 * np.array([w, h])).all() and (shift.max(axis=0) > 0.23 * np.array([w, h])).all()
    # Every window starts on a whole pixel and has a whole side.
    first = centers - (scales[:, None] - 1) / 2
    np.testing.assert_array_equal(first, np.round(first))
    np.testing.assert_array_equal(scales, np.round(scales))


def test_the_side_is_at_most_the_image_s_larger_side_and_at_least_a_pixel():
    assert zoom_box([0, 0, 600, 470], None, IMAGE)[1] == 640.0
    assert zoom_box([5, 5, 0, 0], None, IMAGE)[1] == 2.0  # a point: max(w, h, 1) x 1.5, rounded
    assert zoom_box([5, 5, 0, 0], None, IMAGE, pad_scale=0.1)[1] == 1.0


def test_window_pixels_by_hand():
    # A 10 x 4 box: a centred window of side 15 whose first pixel is (3, 0) - 7 = (-4, -7) -> clipped.
    got = window_pixels([[-2, -2, 10, 4]], (20, 10))
    inside = np.zeros((10, 20), bool)
    inside[0:8, 0:11] = True
    np.testing.assert_array_equal(got, np.flatnonzero(inside))
    assert got.dtype == np.uint32
    assert window_pixels([], (20, 10)).size == 0 and window_pixels([[-1, -1, -1, -1]], (20, 10)).size == 0
    # Overlapping windows: each pixel once, ascending.
    two = window_pixels([[4, 4, 4, 4], [6, 4, 4, 4]], (20, 10))
    assert (np.diff(two.astype(np.int64)) > 0).all() and len(two) == 6 * 8


def test_object_pixels_are_the_masks_dilated_by_a_square():
    rng = np.random.default_rng(3)
    masks = [rng.random((20, 30)) < 0.02, np.zeros((20, 30), bool)]
    masks[1][19, 0] = True
    for margin in (0, 1, 3):
        got = object_pixels(masks, margin)
        want = np.zeros((20, 30), bool)
        for v, u in zip(*np.nonzero(masks[0] | masks[1])):  # every pixel within margin (Chebyshev)
            want[max(v - margin, 0):v + margin + 1, max(u - margin, 0):u + margin + 1] = True
        np.testing.assert_array_equal(got, np.flatnonzero(want))
        assert got.dtype == np.uint32
    assert object_pixels([], 4).dtype == np.uint32 and object_pixels([], 4).size == 0
