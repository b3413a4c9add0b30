"""Q0 from P0: the identities of DESIGN.md and SO-Pose's own per-pixel formula (Eq. 5)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reference import sopose_q0_per_pixel
from sogt.camera import camera_center_in_model, project, transform
from sogt.gt import Q_CHANNELS, q0_channels, q0_from_p0

LO, HI = np.array([-40.0, -50.0, -30.0]), np.array([40.0, 50.0, 30.0])
DIAM = float(np.linalg.norm(HI - LO))


def random_case(seed, n=2000):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.uniform(-100, 100), rng.uniform(-80, 80), rng.uniform(400, 1200)])
    # Points on the cuboid's faces, as a visible surface would give.
    p0 = rng.uniform(LO, HI, size=(n, 3))
    axis = rng.integers(0, 3, n)
    p0[np.arange(n), axis] = np.where(rng.random(n) < 0.5, LO[axis], HI[axis])
    return R, t, p0


@pytest.mark.parametrize("seed", range(5))
def test_q0_lies_on_plane_and_on_ray_through_p0(seed):
    R, t, p0 = random_case(seed)
    o0 = camera_center_in_model(R, t)
    q0, valid = q0_from_p0(p0, o0, LO, HI)
    assert valid.any()
    for a in range(3):
        q = q0[valid[:, a], a]
        assert np.all(q[:, a] == 0.0)
        d_p = p0[valid[:, a]] - o0
        d_q = q - o0
        # Distance of Q from the line o0 -> P0.
        off = np.linalg.norm(np.cross(d_p, d_q), axis=1) / np.linalg.norm(d_p, axis=1)
        assert off.max() < 1e-6 * DIAM
        assert np.all((q > LO) & (q < HI))


@pytest.mark.parametrize("seed", range(5))
def test_eq7_and_same_pixel(seed):
    R, t, p0 = random_case(seed)
    q0, valid = q0_from_p0(p0, camera_center_in_model(R, t), LO, HI)
    P = transform(R, t, p0)
    for a in range(3):
        sel = valid[:, a]
        Q = transform(R, t, q0[sel, a])
        rn = R[:, a]
        # Eq. 7: (R n)ᵀ t · P = (R n)ᵀ P · Q in the camera frame.
        lhs = (rn @ t) * P[sel]
        rhs = (P[sel] @ rn)[:, None] * Q
        assert np.abs(lhs - rhs).max() < 1e-9 * np.abs(lhs).max()
        K = np.array([[572.0, 0, 320.0], [0, 573.0, 240.0], [0, 0, 1]])
        assert np.abs(project(K, Q) - project(K, P[sel])).max() < 1e-7


@pytest.mark.parametrize("seed", range(3))
def test_matches_sopose_per_pixel_eq5(seed):
    """sogt's vectorised Q0 against SO-Pose's per-pixel loop, on points on pixel rays."""
    R, t, _ = random_case(seed)
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    centre = project(K, t[None])[0]
    pixels = centre + rng.uniform(-40, 40, size=(500, 2))
    # P on each pixel ray, at the depth of the object's centre +- its size.
    rays = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(K).T
    P = rays * (t[2] + rng.uniform(-30, 30, len(pixels)))[:, None]
    p0 = (P - t) @ R
    ref, ref_ok = sopose_q0_per_pixel(K, R, t, pixels, LO, HI)
    q0, ok = q0_from_p0(p0, camera_center_in_model(R, t), LO, HI)
    # The strict-inside test may flip on rounding only for points on Ω's walls.
    assert (ok != ref_ok).sum() <= 2
    both = ok & ref_ok
    assert both.sum() > 50
    err = np.abs(q0[both] - ref[both]).max(axis=1)
    assert err.max() <= 1e-6 * DIAM


def test_parallel_and_behind_rays_are_invalid_not_nan():
    o0 = np.array([0.0, 0.0, 1000.0])
    p0 = np.array([
        [10.0, 20.0, 1000.0],   # d0 parallel to z = 0, lies in z = const
        [10.0, 0.0, 0.0],       # the same point as its own plane hit
        [0.0, 0.0, 0.0],        # through the origin: every plane at once
        [5.0, 5.0, 1010.0],     # moving away from z = 0: s < 0, behind the camera
    ])
    q0, valid = q0_from_p0(p0, o0, LO * 100, HI * 100)
    assert np.isfinite(q0).all()
    assert not valid[0, 2] and not valid[3, 2]
    assert np.all(q0[~valid] == 0)


def test_channel_order():
    q0 = np.arange(9.0).reshape(1, 3, 3)
    q6 = q0_channels(q0)
    # [Qx.y, Qx.z, Qy.x, Qy.z, Qz.x, Qz.y]
    assert Q_CHANNELS == ("Qx.y", "Qx.z", "Qy.x", "Qy.z", "Qz.x", "Qz.y")
    assert q6.tolist() == [[q0[0, 0, 1], q0[0, 0, 2], q0[0, 1, 0], q0[0, 1, 2], q0[0, 2, 0], q0[0, 2, 1]]]
