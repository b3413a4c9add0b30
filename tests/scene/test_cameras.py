"""scene.cameras: look_at's OpenCV frame, and sampled views that look at their point of
interest from the recipe's shell, clear of obstacles and seeing a target."""

import numpy as np
import pytest

from conftest import LM_K, analytic_set
from sogt.camera import Camera
from sogt.scene.cameras import look_at, sample_cameras
from sogt.scene.layout import Placement, SceneLayout
from sogt.scene.recipe import load_recipe

CAMERA = Camera(LM_K, 640, 480)
RADII = (400.0, 900.0)


def layout(centres, room_half=2000.0, room_height=2500.0) -> SceneLayout:
    """Targets of the analytic set (obj 1, the 100 mm cube) resting at `centres`, no distractors."""
    placements = [Placement(1, np.eye(3), np.asarray(c, float), 0.5, 0.5, True) for c in centres]
    return SceneLayout(placements, {}, room_half, room_height, [], np.ones(3), np.array([0.0, 0.0, 2000.0]),
                       np.ones(3))


def roll(R_c2w, position, target):
    """The in-plane angle (radians) of R_c2w about its optical axis, against look_at's unrolled frame."""
    base = look_at(position, target, 0.0)
    x = R_c2w[:, 0]
    return np.arctan2(x @ base[:, 1], x @ base[:, 0])


def test_look_at_is_a_rotation_with_z_on_the_target_and_y_down():
    position, target = np.array([300.0, -400.0, 500.0]), np.array([10.0, 20.0, 30.0])
    R = look_at(position, target, 0.0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], (target - position) / np.linalg.norm(target - position), atol=1e-12)
    assert abs(R[2, 0]) < 1e-12  # x stays horizontal without a roll
    assert R[2, 1] < 0  # image y points down the world's z


def test_look_at_rolls_about_the_optical_axis():
    """A roll of a radians is R(0) @ Rz(a): x and y turn about z, z stays on the target."""
    position, target = np.array([-700.0, 200.0, 300.0]), np.zeros(3)
    a = 0.3
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(look_at(position, target, a), look_at(position, target, 0.0) @ Rz, atol=1e-12)


def test_look_at_straight_down_is_still_a_proper_rotation():
    R = look_at(np.array([0.0, 0.0, 1000.0]), np.zeros(3), 0.0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0])


def test_sampled_views_look_at_a_target_from_the_recipe_shell():
    """With poi_objects = 1 each view's optical axis passes through one target's centre, at a
    distance and elevation in the recipe's ranges, rolled within its in-plane range, no
    closer to any object than min_obstacle_distance, and that target projects into the image."""
    recipe = load_recipe("bop", {"cameras.poi_objects": 1, "cameras.elevation": [20.0, 60.0],
                                 "cameras.inplane": [-30.0, 30.0]})
    objset = analytic_set()
    centres = np.array([[0.0, 0.0, 50.0], [250.0, -100.0, 50.0], [-150.0, 200.0, 50.0]])
    scene = layout(centres)
    poses = sample_cameras(scene, objset, recipe, RADII, CAMERA, 12, np.random.default_rng(4))
    assert len(poses) == 12
    radius = objset[1].diameter / 2
    for R_w2c, t_w2c in poses:
        np.testing.assert_allclose(R_w2c @ R_w2c.T, np.eye(3), atol=1e-12)
        position = -R_w2c.T @ t_w2c
        axis = R_w2c[2]
        # Distance of each centre from the optical axis: one is on it.
        rel = centres - position
        off_axis = np.linalg.norm(rel - (rel @ axis)[:, None] * axis, axis=1)
        k = int(np.argmin(off_axis))
        assert off_axis[k] < 1e-6
        r = np.linalg.norm(rel[k])
        assert RADII[0] <= r <= RADII[1]
        elevation = np.degrees(np.arcsin(-rel[k, 2] / r))
        assert 20.0 <= elevation <= 60.0
        assert abs(np.degrees(roll(R_w2c.T, position, centres[k]))) <= 30.0 + 1e-9
        assert (np.linalg.norm(rel, axis=1) - radius >= recipe["cameras"]["min_obstacle_distance"]).all()
        # The point of interest lands at the principal point.
        cam = R_w2c @ centres[k] + t_w2c
        np.testing.assert_allclose((LM_K @ cam)[:2] / cam[2], LM_K[:2, 2], atol=1e-6)


def test_views_look_at_the_target_nearest_the_mean_as_blenderproc():
    """poi_objects = 3 with three targets: BlenderProc's point of interest is the centre of the
    target nearest their mean, so the optical axis passes through a target, not empty floor."""
    recipe = load_recipe("bop", {"cameras.poi_objects": 3})
    centres = np.array([[-300.0, 0.0, 50.0], [300.0, 0.0, 50.0], [40.0, 250.0, 50.0]])
    nearest = centres[np.argmin(np.linalg.norm(centres - centres.mean(axis=0), axis=1))]
    for R_w2c, t_w2c in sample_cameras(layout(centres), analytic_set(), recipe, RADII, CAMERA, 3,
                                       np.random.default_rng(0)):
        cam = R_w2c @ nearest + t_w2c
        np.testing.assert_allclose(cam[:2], 0.0, atol=1e-6)


def test_poi_mean_looks_at_the_mean_of_the_drawn_targets():
    recipe = load_recipe("bop", {"cameras.poi_objects": 3, "cameras.poi": "mean"})
    centres = np.array([[-300.0, 0.0, 50.0], [300.0, 0.0, 50.0], [40.0, 250.0, 50.0]])
    for R_w2c, t_w2c in sample_cameras(layout(centres), analytic_set(), recipe, RADII, CAMERA, 3,
                                       np.random.default_rng(0)):
        cam = R_w2c @ centres.mean(axis=0) + t_w2c
        np.testing.assert_allclose(cam[:2], 0.0, atol=1e-6)


def test_same_generator_same_views_and_inside_the_room():
    recipe = load_recipe("bop")
    scene = layout([[0.0, 0.0, 50.0], [120.0, 80.0, 50.0]], room_half=1200.0, room_height=1500.0)
    a = sample_cameras(scene, analytic_set(), recipe, RADII, CAMERA, 6, np.random.default_rng([3, 1]))
    b = sample_cameras(scene, analytic_set(), recipe, RADII, CAMERA, 6, np.random.default_rng([3, 1]))
    for (Ra, ta), (Rb, tb) in zip(a, b):
        assert np.array_equal(Ra, Rb) and np.array_equal(ta, tb)
    for R_w2c, t_w2c in a:
        position = -R_w2c.T @ t_w2c
        assert np.abs(position[:2]).max() <= 1200.0 - 100 and 50 < position[2] < 1500.0 - 100


def test_a_layout_no_view_fits_still_gives_n_poses():
    """A room too small for the shell: no draw is accepted, and the n poses are the
    documented fallback rather than an error."""
    scene = layout([[0.0, 0.0, 50.0]], room_half=150.0, room_height=300.0)
    poses = sample_cameras(scene, analytic_set(), load_recipe("bop"), RADII, CAMERA, 3, np.random.default_rng(0),
                           max_tries=50)
    assert len(poses) == 3
    for R, t in poses:
        np.testing.assert_array_equal(R, np.eye(3))
        np.testing.assert_array_equal(t, [0.0, 0.0, 1000.0])
