"""gt_info as bop_toolkit's calc_gt_info computes it, and crop windows."""

import numpy as np

from sogt.gt import bbox_xywh, crop_xyxy, gt_info


def test_bbox_has_no_plus_one_and_crop_is_inclusive():
    u, v = np.array([10, 12, 15]), np.array([5, 9, 7])
    assert bbox_xywh(u, v) == [10, 5, 5, 4]
    assert crop_xyxy(u, v) == [10, 5, 15, 9]
    assert bbox_xywh(np.array([]), np.array([])) == [-1, -1, -1, -1]


def test_gt_info_counts_the_truncated_part():
    # A 20x10 block, half of it left of the image.
    vv, uu = np.mgrid[100:110, -10:10]
    full_u, full_v = uu.ravel(), vv.ravel()
    vis = full_u >= 5
    info = gt_info(full_u, full_v, full_u[vis], full_v[vis], 640, 480)
    assert info["px_count_all"] == 200
    assert info["px_count_valid"] == 100
    assert info["px_count_visib"] == 50
    assert info["visib_fract"] == 0.25
    assert info["bbox_obj"] == [-10, 100, 19, 9]
    assert info["bbox_visib"] == [5, 100, 4, 9]


def test_invisible_instance_gets_minus_one_boxes():
    info = gt_info(np.array([1, 2]), np.array([1, 1]), np.array([]), np.array([]), 640, 480)
    assert info["bbox_obj"] == [-1, -1, -1, -1] and info["bbox_visib"] == [-1, -1, -1, -1]
    assert info["visib_fract"] == 0.0


def test_px_count_valid_follows_the_depth_image():
    vv, uu = np.mgrid[0:4, 0:4]
    depth_valid = np.zeros((480, 640), bool)
    depth_valid[0:2, :] = True
    info = gt_info(uu.ravel(), vv.ravel(), uu.ravel(), vv.ravel(), 640, 480, depth_valid)
    assert info["px_count_valid"] == 8
