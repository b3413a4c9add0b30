"""train.rotation: rotation parameterisations, round trips and the defining properties."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy.spatial.transform import Rotation  # noqa: E402

from sogt.train.rotation import allo_to_ego, ego_to_allo, matrix_to_rot6d, rot6d_to_matrix, view_rotation  # noqa: E402


def rotations(n, seed=0):
    return torch.as_tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float64)


def translations(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.c_[rng.uniform(-300, 300, n), rng.uniform(-200, 200, n), rng.uniform(400, 1500, n)]
    return torch.as_tensor(t, dtype=torch.float64)


def test_rot6d_round_trip_and_orthonormal():
    R = rotations(64)
    assert torch.allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-12)
    # Any 6-vector gives a proper rotation.
    M = rot6d_to_matrix(torch.randn(64, 6, dtype=torch.float64))
    assert torch.allclose(M @ M.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(64, dtype=torch.float64), atol=1e-12)


def test_view_rotation_maps_optical_axis_onto_the_ray():
    t = translations(64)
    V = view_rotation(t)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(V @ z, t / t.norm(dim=1, keepdim=True), atol=1e-12)
    assert torch.allclose(torch.linalg.det(V), torch.ones(64, dtype=torch.float64), atol=1e-12)
    # On the optical axis allocentric and egocentric coincide.
    R = rotations(4)
    on_axis = torch.tensor([[0.0, 0.0, 800.0]] * 4, dtype=torch.float64)
    assert torch.allclose(allo_to_ego(R, on_axis), R, atol=1e-12)


def test_allocentric_egocentric_round_trip():
    R, t = rotations(64, 1), translations(64, 1)
    assert torch.allclose(allo_to_ego(ego_to_allo(R, t), t), R, atol=1e-12)
    assert torch.allclose(ego_to_allo(allo_to_ego(R, t), t), R, atol=1e-12)


def test_allocentric_rotation_is_what_the_crop_sees():
    """Moving an object sideways while turning it with the viewing ray keeps its allocentric
    rotation: the appearance in a zoomed-in crop is unchanged."""
    R = rotations(1, 2)
    t1 = torch.tensor([[0.0, 0.0, 1000.0]], dtype=torch.float64)
    t2 = torch.tensor([[300.0, -150.0, 900.0]], dtype=torch.float64)
    R2 = view_rotation(t2) @ R  # the same object re-seen along the new ray
    assert torch.allclose(ego_to_allo(R2, t2), ego_to_allo(R, t1), atol=1e-12)
