"""Pose metrics (sogt.eval.metrics) on analytic cases with known answers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.eval import metrics as M

K = np.array([[572.4, 0.0, 320.0], [0.0, 573.6, 240.0], [0.0, 0.0, 1.0]])


def cube_points(n=500, seed=0, side=100.0):
    return np.random.default_rng(seed).uniform(-side / 2, side / 2, (n, 3))


def test_pure_translation_error_of_k_mm_gives_add_k():
    pts = cube_points()
    R = Rotation.random(random_state=1).as_matrix()
    t = np.array([10.0, -20.0, 800.0])
    for k in (0.5, 3.0, 17.0):
        d = np.array([2.0, -6.0, 3.0]) / 7.0 * k
        assert np.isclose(M.add(R, t + d, R, t, pts), k)
        assert M.adi(R, t + d, R, t, pts) <= k + 1e-9
        assert np.isclose(M.translation_error_mm(t + d, t), k)
        assert M.rotation_error_deg(R, R) < 1e-6


def test_rotation_error_and_adi_of_a_symmetric_flip():
    R = np.eye(3)
    flip = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    assert np.isclose(M.rotation_error_deg(flip, R), 180.0)
    # A box symmetric under the flip: ADD-S is 0, ADD is not.
    pts = cube_points()
    pts = np.concatenate([pts, pts @ flip.T])
    t = np.array([0.0, 0.0, 700.0])
    assert M.adi(flip, t, R, t, pts) < 1e-9 and M.add(flip, t, R, t, pts) > 10


def test_mssd_with_a_discrete_symmetry():
    pts = cube_points() * np.array([1.0, 0.6, 0.3])
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    info = {"symmetries_discrete": [flip.ravel().tolist()]}
    syms = M.symmetry_transformations(info)
    assert len(syms) == 2
    t = np.array([5.0, 5.0, 900.0])
    R_e = flip[:3, :3]
    assert M.mssd(R_e, t, np.eye(3), t, pts, syms) < 1e-9
    no_sym = M.symmetry_transformations({})
    expected = np.linalg.norm(pts @ R_e.T - pts, axis=1).max()
    assert np.isclose(M.mssd(R_e, t, np.eye(3), t, pts, no_sym), expected)
    # A translation on top adds exactly its length (every point moves by it).
    assert np.isclose(M.mssd(R_e, t + [0, 0, 4.0], np.eye(3), t, pts, syms), 4.0)


def test_mssd_with_a_continuous_symmetry_is_within_the_sampling_step():
    a = np.random.default_rng(2).uniform(0, 2 * np.pi, 400)
    pts = np.c_[30 * np.cos(a), 30 * np.sin(a), np.linspace(-40, 40, 400)]  # a cylinder about z
    syms = M.symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    R_e = Rotation.from_euler("z", 37, degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 800.0])
    err = M.mssd(R_e, t, np.eye(3), t, pts, syms)
    step = 2 * np.pi / np.ceil(np.pi / 0.01)
    assert err <= 30 * step  # at most one sampling step of arc at the radius
    assert M.mssd(R_e, t, np.eye(3), t, pts, M.symmetry_transformations({})) > 15


def test_mspd_is_in_pixels():
    xy = np.random.default_rng(3).uniform(-40, 40, (300, 2))
    pts = np.c_[xy, np.zeros(300)]  # a planar object facing the camera: every point at depth Z
    Z, dx = 1000.0, 5.0
    t = np.array([0.0, 0.0, Z])
    err = M.mspd(np.eye(3), t + [dx, 0, 0], np.eye(3), t, K, pts, [(np.eye(3), np.zeros(3))])
    assert np.isclose(err, K[0, 0] * dx / Z)


def plane_depth(z, box):
    d = np.zeros((48, 64))
    x0, y0, x1, y1 = box
    d[y0:y1, x0:x1] = z
    return d


def test_vsd_on_a_plane():
    Kc = np.array([[500.0, 0, 32.0], [0, 500.0, 24.0], [0, 0, 1.0]])
    gt = plane_depth(1000.0, (10, 10, 50, 40))
    # The estimate 12 mm behind the GT over the same pixels, diameter 100 mm: every
    # pixel's distance error is 0.12-0.121 diameters (the ray factor is at most 1.0008 here).
    est = plane_depth(1012.0, (10, 10, 50, 40))
    e = M.vsd(est, gt, gt.copy(), Kc, diameter=100.0)
    taus = M.BOP_FRACTIONS
    assert np.array_equal(e, np.where(taus <= 0.12, 1.0, 0.0))
    # Half-overlapping planes at the same depth: union 2 A - I, errors only off the overlap.
    shifted = plane_depth(1000.0, (30, 10, 70, 40))
    e2 = M.vsd(shifted, gt, gt.copy(), Kc, diameter=100.0)
    a_gt, a_est, inter = 40 * 30, 34 * 30, 20 * 30  # the estimate is clipped by the image
    assert np.allclose(e2, (a_gt + a_est - 2 * inter) / (a_gt + a_est - inter))
    assert np.array_equal(M.vsd(gt, gt, gt.copy(), Kc, 100.0), np.zeros(len(taus)))


def test_auc():
    assert np.isclose(M.auc([0.0] * 5), 1.0, atol=1e-3)
    assert np.isclose(M.auc([50.0] * 4), 0.5, atol=2e-3)
    assert M.auc([np.inf, np.inf]) == 0.0


def test_the_chance_rotation_error_is_the_median_angle_of_a_random_rotation():
    """The angle of a uniform random rotation has CDF (θ - sin θ)/π; 200,000 samples agree."""
    theta = np.radians(M.RANDOM_ROTATION_MEDIAN_DEG)
    assert (theta - np.sin(theta)) / np.pi == pytest.approx(0.5, abs=1e-5)
    angles = Rotation.random(200_000, random_state=0).magnitude()
    assert np.degrees(np.median(angles)) == pytest.approx(M.RANDOM_ROTATION_MEDIAN_DEG, abs=0.3)
