"""train.site: SITE encodes a translation as the crop-relative centre offset and the zoomed
depth, decodes it back, and asks the same numbers of a crop zoomed with its object."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sogt.train.site import SITE_RES, site_decode, site_encode  # noqa: E402

LM_K = torch.tensor([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def translations(n, seed):
    rng = np.random.default_rng(seed)
    t = np.c_[rng.uniform(-300, 300, n), rng.uniform(-200, 200, n), rng.uniform(400, 1500, n)]
    return torch.as_tensor(t, dtype=torch.float64)


def test_site_round_trip_and_meaning():
    t = translations(32, 3)
    K = LM_K.expand(32, 3, 3)
    uvw = (K @ t[:, :, None])[:, :, 0]
    uv = uvw[:, :2] / uvw[:, 2:]
    center = uv + torch.randn(32, 2, dtype=torch.float64) * 10
    scale = torch.rand(32, dtype=torch.float64) * 200 + 50
    site = site_encode(t, K, center, scale)
    assert torch.allclose(site[:, :2], (uv - center) / scale[:, None])
    assert torch.allclose(site[:, 2], t[:, 2] * scale / 64)
    assert torch.allclose(site_decode(site, K, center, scale), t, atol=1e-9)


def test_one_case_by_hand():
    """t = (100, -50, 1000) mm under f = 500, c = (320, 240): it projects at (370, 215); a crop
    of 128 px centred at (362, 223) gives (8/128, -8/128) and dz = 1000 * 128 / 64."""
    K = torch.tensor([[[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    t = torch.tensor([[100.0, -50.0, 1000.0]], dtype=torch.float64)
    center, scale = torch.tensor([[362.0, 223.0]], dtype=torch.float64), torch.tensor([128.0], dtype=torch.float64)
    site = site_encode(t, K, center, scale)
    np.testing.assert_allclose(site.numpy(), [[0.0625, -0.0625, 2000.0]], rtol=1e-12)
    assert SITE_RES == 64  # the default, whatever the output map's size
    np.testing.assert_allclose(site_decode(site, K, center, scale).numpy(), t.numpy(), rtol=1e-12)
    # SO-Pose's r = out_res / crop at cpu-mini's out_res 24: dz = 1000 * 128 / 24, the same offsets.
    at_24 = site_encode(t, K, center, scale, 24)
    np.testing.assert_allclose(at_24.numpy(), [[0.0625, -0.0625, 1000.0 * 128 / 24]], rtol=1e-12)
    np.testing.assert_allclose(site_decode(at_24, K, center, scale, 24).numpy(), t.numpy(), rtol=1e-12)


def test_the_same_crop_nearer_or_farther_asks_the_same_numbers():
    """Move an object k times farther along its ray and shrink the crop about its projection
    by k (as DZI does): SITE stays the same."""
    t = translations(16, 5)
    K = LM_K.expand(16, 3, 3)
    uvw = (K @ t[:, :, None])[:, :, 0]
    uv = uvw[:, :2] / uvw[:, 2:]
    center = uv + torch.randn(16, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 20
    scale = torch.full((16,), 150.0, dtype=torch.float64)
    near = site_encode(t, K, center, scale)
    for k in (0.5, 2.0, 3.0):
        far = site_encode(k * t, K, uv + (center - uv) / k, scale / k)
        torch.testing.assert_close(far, near, rtol=1e-12, atol=1e-12)


def test_each_sample_keeps_its_own_camera():
    """A batch of two cameras: each row decodes with its own K."""
    K = torch.stack([LM_K, torch.tensor([[1066.8, 0.0, 313.0], [0.0, 1067.5, 241.3], [0.0, 0.0, 1.0]],
                                         dtype=torch.float64)])
    t = translations(2, 8)
    center = torch.tensor([[300.0, 250.0], [330.0, 220.0]], dtype=torch.float64)
    scale = torch.tensor([90.0, 200.0], dtype=torch.float64)
    site = site_encode(t, K, center, scale)
    torch.testing.assert_close(site_decode(site, K, center, scale), t, rtol=1e-12, atol=1e-9)
    swapped = site_decode(site, K.flip(0), center, scale)
    assert not torch.allclose(swapped, t)
