"""sogt.camera: pixel rays with pixel centres at integer coordinates, projection, rigid
motions, and the checks of intrinsics and poses."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import LM_K
from sogt.camera import (Camera, camera_center_in_model, check_intrinsics, check_pose, check_poses, compose,
                         pixel_rays, project, transform)
from sogt.errors import SogtError


def test_pixel_rays_are_k_inverse_of_integer_pixel_centres():
    """The module's convention: pixel (u, v)'s centre is at (u, v), so its ray is K⁻¹ [u, v, 1]
    (not [u + 0.5, v + 0.5, 1]); the principal point's ray is the optical axis."""
    u = np.array([0, 639, 320, 7])
    v = np.array([0, 479, 240, 300])
    rays = pixel_rays(LM_K, u, v)
    for k in range(len(u)):
        np.testing.assert_allclose(rays[k], np.linalg.solve(LM_K, [u[k], v[k], 1.0]), rtol=1e-14, atol=1e-15)
    assert rays.shape == (4, 3) and np.all(rays[:, 2] == 1.0)
    cx, cy = LM_K[0, 2], LM_K[1, 2]
    np.testing.assert_allclose(pixel_rays(LM_K, [cx], [cy]), [[0.0, 0.0, 1.0]], atol=1e-15)
    # One pixel right moves the ray by 1/fx in x.
    step = pixel_rays(LM_K, [11.0], [5.0]) - pixel_rays(LM_K, [10.0], [5.0])
    np.testing.assert_allclose(step, [[1 / LM_K[0, 0], 0, 0]], rtol=1e-9, atol=1e-15)


def test_project_undoes_pixel_rays_at_any_depth():
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-50, 700, 20), rng.uniform(-50, 500, 20)
    points = pixel_rays(LM_K, u, v) * rng.uniform(100, 2000, (20, 1))
    np.testing.assert_allclose(project(LM_K, points), np.c_[u, v], rtol=1e-12, atol=1e-9)
    # By hand: (x, y, z) = (100, -50, 1000) lands at (fx/10 + cx, -fy/20 + cy).
    fx, fy, cx, cy = LM_K[0, 0], LM_K[1, 1], LM_K[0, 2], LM_K[1, 2]
    np.testing.assert_allclose(project(LM_K, np.array([[100.0, -50.0, 1000.0]])), [[fx / 10 + cx, -fy / 20 + cy]])


def test_rigid_motions_compose_and_the_camera_centre_maps_to_the_origin():
    rng = np.random.default_rng(1)
    Ra, Rb = Rotation.random(2, random_state=2).as_matrix()
    ta, tb = rng.normal(size=3) * 100, rng.normal(size=3) * 100
    pts = rng.normal(size=(6, 3)) * 50
    R, t = compose(Ra, ta, Rb, tb)
    np.testing.assert_allclose(transform(R, t, pts), transform(Ra, ta, transform(Rb, tb, pts)), atol=1e-10)
    np.testing.assert_allclose(transform(Ra, ta, pts), pts @ Ra.T + ta, atol=1e-12)
    centre = camera_center_in_model(Ra, ta)
    np.testing.assert_allclose(transform(Ra, ta, centre[None]), [[0.0, 0.0, 0.0]], atol=1e-12)
    many = camera_center_in_model(np.stack([Ra, Rb]), np.stack([ta, tb]))  # batched
    np.testing.assert_allclose(many, [centre, -Rb.T @ tb], atol=1e-12)


def test_check_intrinsics_takes_a_flat_k_and_refuses_unusable_ones():
    np.testing.assert_array_equal(check_intrinsics(LM_K.ravel().tolist()), LM_K)
    assert check_intrinsics(LM_K).dtype == np.float64
    bad = {"not 3x3": np.eye(2), "nan": np.where(np.eye(3) > 0, np.nan, 0), "fx <= 0": np.diag([-500.0, 500.0, 1.0]),
           "last row": np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 2]]), "singular": np.zeros((3, 3))}
    for why, K in bad.items():
        with pytest.raises(SogtError, match=r"^camera K (must be 3x3|is singular)") as err:
            check_intrinsics(K)
        assert "\n" not in str(err.value), why


def test_check_pose_takes_rotations_and_refuses_others():
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    R2, t2 = check_pose(R.ravel().tolist(), [1, 2, 3])  # BOP's row-major lists
    np.testing.assert_array_equal(R2, R)
    np.testing.assert_array_equal(t2, [1.0, 2.0, 3.0])
    with pytest.raises(SogtError, match="not a rotation matrix"):
        check_pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))  # a mirror: orthonormal, det -1
    with pytest.raises(SogtError, match="not a rotation matrix"):
        check_pose(1.01 * R, np.zeros(3))
    with pytest.raises(SogtError, match="NaN or infinite"):
        check_pose(R, [0, np.inf, 0])
    check_pose(R.round(6), np.zeros(3))  # BOP files give 6 decimals: within the tolerance


def test_check_poses_reports_the_first_bad_pose():
    good = np.eye(3)
    Rs = np.stack([good, 2 * good, good * np.nan])
    with pytest.raises(SogtError, match=r"rotation matrix: \[\[2\.0, 0\.0, 0\.0\]"):
        check_poses(Rs, np.zeros((3, 3)))
    Rs_ok, ts_ok = check_poses(np.stack([good, good]), np.ones((2, 3)))
    assert Rs_ok.shape == (2, 3, 3) and ts_ok.shape == (2, 3)
    assert check_poses(np.zeros((0, 3, 3)), np.zeros((0, 3)))[0].shape == (0, 3, 3)


def test_camera_is_frozen():
    cam = Camera(LM_K, 640, 480)
    assert cam.K is LM_K and (cam.width, cam.height) == (640, 480)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.width = 320


def test_cameras_compare_and_hash_by_value():
    K = np.array(LM_K, float)
    a, b = Camera(K, 640, 480), Camera(K.copy(), 640, 480)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    other_K = K.copy()
    other_K[0, 0] += 1.0
    assert a != Camera(other_K, 640, 480) and a != Camera(K, 640, 481) and a != "camera"
