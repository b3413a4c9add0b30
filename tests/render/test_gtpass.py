"""The GT pass (sogt.render.gtpass): the room's depth against analytic planes (floor and
wall, straight on and tilted), and a frame's GT of cubes on the floor seen from above:
depth, masks, poses, and which placements get GT."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.render.gtpass import frame_gt, room_depth, room_exit_rates
from sogt.scene.layout import Placement, SceneLayout

W, H = 64, 48
K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
HALF, HEIGHT = 2000.0, 2500.0


def camera(R_c2w, position):
    """(R_w2c, t_w2c) of a camera at `position` (mm) with camera-to-world rotation R_c2w."""
    R_w2c = R_c2w.T
    return R_w2c, -R_w2c @ np.asarray(position, float)


DOWN = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # optical axis -z, image x along +x


def test_a_camera_looking_straight_down_sees_the_floor_at_its_height():
    # Every ray meets the floor within 300 mm of the foot of the camera, long before a wall.
    depth = room_depth(K, *camera(DOWN, [100.0, -300.0, 900.0]), HALF, HEIGHT, W, H)
    assert depth.shape == (H, W) and depth.dtype == np.float64
    np.testing.assert_allclose(depth, 900.0, rtol=1e-13)


def test_a_camera_facing_a_wall_sees_it_at_its_distance():
    # Optical axis +x, image y down (-z): the wall x = HALF, parallel to the image plane.
    R_c2w = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    depth = room_depth(K, *camera(R_c2w, [500.0, 200.0, 1200.0]), HALF, HEIGHT, W, H)
    np.testing.assert_allclose(depth, HALF - 500.0, rtol=1e-13)


def test_a_tilted_view_of_the_floor_equals_the_ray_plane_intersection():
    tilt = Rotation.from_euler("x", 200, degrees=True).as_matrix()  # 20 degrees off straight down
    height = 800.0
    R_w2c, t_w2c = camera(tilt, [0.0, 0.0, height])
    depth = room_depth(K, R_w2c, t_w2c, HALF, HEIGHT, W, H)
    Kinv = np.linalg.inv(K)
    for v in range(0, H, 7):
        for u in range(0, W, 9):
            ray = tilt @ (Kinv @ [u, v, 1.0])  # camera z = 1 along it
            assert depth[v, u] == pytest.approx(height / -ray[2], rel=1e-12)
    # The nearest rows (image bottom, tilted towards the feet) are nearer than the top ones.
    assert depth[-1].max() < depth[0].min()


def test_exit_rates_are_inverse_distances_ahead_and_negative_behind():
    R_w2c, t_w2c = camera(DOWN, [0.0, 0.0, 900.0])
    rates = room_exit_rates(K, R_w2c, t_w2c, HALF, HEIGHT)
    assert rates.shape == (6, 3)
    # Walls x = ±half, y = ±half, then the ceiling and the floor. The centre ray (cx, cy) goes
    # straight down: 0 to the four walls it runs parallel to, -1/1600 to the ceiling behind
    # it, 1/900 to the floor.
    inverse = rates @ [K[0, 2], K[1, 2], 1.0]
    np.testing.assert_allclose(inverse, [0, 0, 0, 0, -1 / 1600.0, 1 / 900.0], atol=1e-15)


def scene_layout(placements, distractor_gt=False):
    return SceneLayout(placements, {}, HALF, HEIGHT, [], np.zeros(3), np.zeros(3), np.zeros(3),
                       distractor_gt=distractor_gt)


@pytest.fixture(scope="module")
def caster(analytic_objects):
    from sogt.render.raycast import RayCaster

    return RayCaster(analytic_objects.objects)


def test_a_cube_on_the_floor_seen_from_above(caster):
    # Cube 1 (100 mm) on the floor under the camera: its top at 800 mm, the floor at 900 mm;
    # box 3 (60 x 120 x 40 mm) on the floor beside it, a non-target: it occludes, without GT.
    R_w2c, t_w2c = camera(DOWN, [0.0, 0.0, 900.0])
    cube = Placement(1, np.eye(3), np.array([0.0, 0.0, 50.0]), 0.5, 0.5, True)
    box = Placement(3, np.eye(3), np.array([-250.0, 0.0, 20.0]), 0.5, 0.5, False)
    gt = frame_gt(caster, scene_layout([cube, box]), R_w2c, t_w2c, K, W, H)
    assert len(gt.targets) == len(gt.masks_visib) == len(gt.poses) == 1 and gt.obj_ids == [1]
    R, t = gt.poses[0]
    np.testing.assert_allclose(R, DOWN.T, atol=1e-15)
    np.testing.assert_allclose(t, [0.0, 0.0, 850.0], atol=1e-12)
    # The top face spans 50/800 f = 6.25 px either side of the principal point.
    lo = [math.ceil(K[a, 2] - 6.25) for a in (0, 1)]
    hi = [math.floor(K[a, 2] + 6.25) for a in (0, 1)]
    top = np.zeros((H, W), bool)
    top[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] = True
    np.testing.assert_array_equal(gt.masks_visib[0], top)
    np.testing.assert_array_equal(gt.masks_full[0], top)
    assert gt.depth is gt.zmap
    np.testing.assert_allclose(gt.depth[top], 800.0, rtol=1e-6)
    assert gt.infos[0]["visib_fract"] == 1.0 and gt.infos[0]["px_count_all"] == top.sum()
    # Distractor GT, when asked: every placement, in placement order.
    both = frame_gt(caster, scene_layout([cube, box], distractor_gt=True), R_w2c, t_w2c, K, W, H)
    assert both.obj_ids == [1, 3] and [g.gt_id for g in both.targets] == [0, 1]
    np.testing.assert_array_equal(both.depth, gt.depth)
    # The box's top, at 860 mm, 250 mm to the left: 100 * 250 / 860 = 29 px left of centre;
    # its side facing the centre shows too. The floor is everywhere else.
    box_top = np.isclose(gt.depth, 860.0, rtol=1e-6)
    boxed = both.masks_visib[1]
    assert box_top.any() and not (box_top & ~boxed).any()
    assert abs(np.nonzero(box_top)[1].mean() - (K[0, 2] - 100 * 250 / 860)) < 1.0
    assert ((gt.depth[boxed] > 860.0 - 1e-6) & (gt.depth[boxed] < 900.0)).all()
    np.testing.assert_allclose(gt.depth[~top & ~boxed], 900.0, rtol=1e-12)


def test_a_hidden_target_gets_gt_with_nothing_visible(caster):
    # A small box right under the cube: hidden from above, still a GT instance.
    R_w2c, t_w2c = camera(DOWN, [0.0, 0.0, 900.0])
    cube = Placement(1, np.eye(3), np.array([0.0, 0.0, 300.0]), 0.5, 0.5, True)
    box = Placement(3, np.eye(3), np.array([0.0, 0.0, 20.0]), 0.5, 0.5, True)
    gt = frame_gt(caster, scene_layout([cube, box]), R_w2c, t_w2c, K, W, H)
    assert gt.obj_ids == [1, 3] and gt.infos[1]["visib_fract"] == 0.0 and gt.infos[1]["px_count_all"] > 0
    assert not gt.masks_visib[1].any() and gt.masks_full[1].any() and gt.targets[1] is not None
