"""Batch-side augmentation (sogt.train.augment) against independent per-sample references."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy import ndimage  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from sogt.train.augment import (  # noqa: E402
    IDENTITY, LUMA, augment_batch, color_augment, draw_color, draw_erosion, erode_masks,
)


def reference_color(rgb: np.ndarray, b, c, s, h) -> np.ndarray:
    """(3, H, W) float: saturation, hue rotation about grey, contrast, brightness, one step at a time."""
    x = rgb.astype(np.float64).reshape(3, -1)
    luma = np.asarray(LUMA) @ x
    x = s * x + (1 - s) * luma  # saturation
    x = Rotation.from_rotvec(2 * np.pi * h * np.ones(3) / np.sqrt(3)).as_matrix() @ x
    x = c * x + (1 - c) * luma.mean()  # contrast about the mean luma of the original crop
    return np.clip(b * x, 0, 255).reshape(rgb.shape)


def batch_of(rgbs, params, seeds=None):
    params = torch.as_tensor(np.array(params, np.float32))
    seeds = torch.as_tensor(np.array(seeds if seeds is not None else [0] * len(rgbs), np.int64))
    return color_augment(torch.as_tensor(np.stack(rgbs)), params, seeds).numpy()


def test_identity_parameters_leave_the_crop_as_it_is():
    rgb = np.random.default_rng(0).integers(0, 256, (2, 3, 20, 24), dtype=np.uint8)
    out = batch_of(list(rgb), [IDENTITY, IDENTITY])
    assert np.array_equal(out, rgb.astype(np.float32) / 255)


def test_colour_matrix_matches_a_step_by_step_reference():
    rng = np.random.default_rng(1)
    rgbs = list(rng.integers(0, 256, (3, 3, 16, 16), dtype=np.uint8))
    params = [[1.2, 0.8, 0.6, 0.03, 0, 0], [0.7, 1.3, 1.4, -0.04, 0, 0], [1.0, 1.0, 0.0, 0.0, 0, 0]]
    out = batch_of(rgbs, params)
    for rgb, p, o in zip(rgbs, params, out):
        assert np.abs(o * 255 - reference_color(rgb, *p[:4])).max() < 1e-3
    # saturation 0 gives grey: all three channels equal
    assert np.abs(out[2] - out[2][:1]).max() < 1e-6


def test_blur_keeps_flat_images_and_spreads_an_impulse_like_a_gaussian():
    flat = np.full((3, 15, 15), 100, np.uint8)
    impulse = np.zeros((3, 15, 15), np.uint8)
    impulse[:, 7, 7] = 255
    sigma = 0.8
    out = batch_of([flat, impulse], [[1, 1, 1, 0, sigma, 0]] * 2)
    assert np.allclose(out[0], 100 / 255, atol=1e-6)
    x = np.arange(-3, 4)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    assert np.allclose(out[1][0, 4:11, 4:11], np.outer(g, g), atol=1e-6)
    assert np.isclose(out[1][0].sum(), 1.0, atol=1e-5)


def test_noise_is_bounded_and_depends_only_on_the_sample_seed():
    rgb = np.full((3, 12, 12), 128, np.uint8)
    other = np.zeros((3, 12, 12), np.uint8)
    p = [1, 1, 1, 0, 0, 4]
    a = batch_of([rgb, other], [p, IDENTITY], [11, 0])[0]
    b = batch_of([other, rgb], [IDENTITY, p], [0, 11])[1]  # another batch position
    c = batch_of([rgb], [p], [12])[0]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    d = np.rint(a * 255) - 128
    assert np.abs(d).max() == 4 and len(np.unique(d)) > 5


def test_draws_are_deterministic_and_within_ranges():
    draws = [draw_color(np.random.default_rng(k)) for k in range(300)]
    again = [draw_color(np.random.default_rng(k)) for k in range(300)]
    assert all(np.array_equal(a[0], b[0]) and a[1] == b[1] for a, b in zip(draws, again))
    p = np.stack([d[0] for d in draws])
    jittered = ~np.all(p == IDENTITY, axis=1)
    assert 0.7 < jittered.mean() < 0.9  # COLOR_PROB = 0.8
    assert np.all((p[jittered, 0] >= 0.6) & (p[jittered, 0] <= 1.4))
    assert np.all((p[:, 4] == 0) | ((p[:, 4] >= 0.3) & (p[:, 4] <= 1.0)))
    assert set(np.unique(p[:, 5])) <= {0.0} | set(range(2, 9))
    assert {int(draw_erosion(np.random.default_rng(k))) for k in range(50)} == {0, 1}


def test_erosion_equals_scipy_for_each_sample_count():
    rng = np.random.default_rng(2)
    masks = rng.random((4, 20, 22)) > 0.3
    masks[:, 5:15, 5:15] = True
    pixels = [0, 1, 2, 1]
    out = erode_masks(torch.as_tensor(masks.astype(np.float32)), torch.tensor(pixels)).numpy() > 0.5
    for m, k, o in zip(masks, pixels, out):
        expect = m if k == 0 else ndimage.binary_erosion(m, iterations=k)
        assert np.array_equal(o, expect)


def test_augment_batch_touches_only_rgb_and_loss_mask():
    rgb = np.random.default_rng(3).integers(0, 256, (2, 3, 8, 8), dtype=np.uint8)
    batch = {
        "rgb": torch.as_tensor(rgb), "color": torch.as_tensor(np.stack([IDENTITY, IDENTITY])),
        "noise_seed": torch.zeros(2, dtype=torch.int64), "erode": torch.tensor([0, 1]),
        "loss_mask": torch.ones(2, 8, 8), "mask_visib": torch.ones(2, 8, 8),
    }
    out = augment_batch(dict(batch))
    assert torch.equal(out["mask_visib"], batch["mask_visib"])
    assert torch.equal(out["loss_mask"][0], torch.ones(8, 8))
    assert out["loss_mask"][1].sum() == 36  # the 8x8 square loses its border
    assert np.array_equal(out["rgb"].numpy(), rgb / np.float32(255))
