"""Batch-side augmentation (sogt.train.augment) against independent per-sample references."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy import ndimage  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from sogt.train.augment import (  # noqa: E402
    BACKGROUNDS, IDENTITY, LUMA, augment_batch, background_bank, color_augment, draw_background, draw_color,
    draw_dropout, draw_erosion, dropout_cells, erode_masks, replace_background,
)


def params_with(**entries) -> np.ndarray:
    """IDENTITY with some entries set: b, c, s, h, blur, noise, dropout, inv (3,)."""
    names = ["b", "c", "s", "h", "blur", "noise", "dropout"]
    p = IDENTITY.copy()
    for key, value in entries.items():
        if key == "inv":
            p[7:10] = value
        else:
            p[names.index(key)] = value
    return p


def reference_color(rgb: np.ndarray, b, c, s, h) -> np.ndarray:
    """(3, H, W) float: saturation, hue rotation about grey, contrast, brightness, one step at a time."""
    x = rgb.astype(np.float64).reshape(3, -1)
    luma = np.asarray(LUMA) @ x
    x = s * x + (1 - s) * luma  # saturation
    x = Rotation.from_rotvec(2 * np.pi * h * np.ones(3) / np.sqrt(3)).as_matrix() @ x
    x = c * x + (1 - c) * luma.mean()  # contrast about the mean luma of the original crop
    return np.clip(b * x, 0, 255).reshape(rgb.shape)


def batch_of(rgbs, params, seeds=None):
    """color_augment of the crops; params may give only their first entries (IDENTITY's after)."""
    params = torch.as_tensor(np.array([list(p) + list(IDENTITY[len(p):]) for p in params], np.float32))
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
    p = params_with(noise=4)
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
    assert 0.3 < p[jittered, 6].mean() < 0.7  # coarse dropout in half of the jittered crops
    inverted = p[jittered, 7:10].any(axis=1)
    assert 0.05 < inverted.mean() < 0.25  # 0.3 x (1 - 0.8^3) = 0.15 of them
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
        "background": torch.tensor([[-1, 0, 0], [-1, 0, 0]]), "crop_mask": torch.ones(2, 8, 8, dtype=torch.bool),
        "dropout": torch.zeros(2, 1, 1, dtype=torch.bool),
    }
    out = augment_batch(dict(batch))
    assert torch.equal(out["mask_visib"], batch["mask_visib"])
    assert torch.equal(out["loss_mask"][0], torch.ones(8, 8))
    assert out["loss_mask"][1].sum() == 36  # the 8x8 square loses its border
    assert np.array_equal(out["rgb"].numpy(), rgb / np.float32(255))


def test_inversion_flips_only_the_drawn_channels():
    rgb = np.random.default_rng(4).integers(0, 256, (3, 10, 10), dtype=np.uint8)
    out = batch_of([rgb], [params_with(inv=[1, 0, 1])])[0]
    assert np.allclose(out[0], (255 - rgb[0].astype(np.float32)) / 255) and np.allclose(out[1], rgb[1] / 255)
    assert np.allclose(out[2], (255 - rgb[2].astype(np.float32)) / 255)


def test_coarse_dropout_blacks_out_whole_cells():
    """The workers draw a grid of 5% of the crop's side (cells with p 0.2, only where the
    colour parameters switch dropout on); the batch blacks those cells out, whole."""
    rgb = np.full((3, 100, 100), 200, np.uint8)
    on, off = params_with(dropout=1), params_with(dropout=0)
    cells = dropout_cells(100)
    assert cells == 5 and dropout_cells(256) == 13
    fractions = []
    for k in range(40):
        grid = draw_dropout(np.random.default_rng(k), on, 100)
        assert grid.shape == (cells, cells) and grid.dtype == bool
        out = color_augment(torch.as_tensor(rgb[None]), torch.as_tensor(on[None]), torch.zeros(1, dtype=torch.int64),
                            torch.as_tensor(grid[None])).numpy()[0]
        dark = (out == 0).all(axis=0)
        assert np.array_equal(dark, np.kron(grid, np.ones((20, 20), bool)))  # whole cells, where drawn
        fractions.append(dark.mean())
    assert 0.12 < np.mean(fractions) < 0.28  # DROPOUT_FRACTION = 0.2
    assert not draw_dropout(np.random.default_rng(1), off, 100).any() and not draw_dropout(None, on, 100).any()


def test_background_replacement_keeps_the_instance_and_rolls_a_bank_texture():
    bank = background_bank(16, "cpu")
    assert bank.shape == (BACKGROUNDS, 3, 16, 16) and bank.dtype == torch.uint8
    assert torch.equal(bank, background_bank(16, "cpu")) and len({bytes(b.numpy()) for b in bank}) == BACKGROUNDS
    rgb = torch.full((2, 3, 16, 16), 7, dtype=torch.uint8)
    mask = torch.zeros(2, 16, 16, dtype=torch.bool)
    mask[:, 4:10, 3:12] = True
    drawn = torch.tensor([[5, 2, 3], [-1, 0, 0]])
    out = replace_background(rgb, mask, drawn)
    want = torch.roll(bank[5], shifts=(2, 3), dims=(1, 2))
    assert torch.equal(out[0][:, mask[0]], rgb[0][:, mask[0]])
    assert torch.equal(out[0][:, ~mask[0]], want[:, ~mask[0]])
    assert torch.equal(out[1], rgb[1]) and torch.equal(rgb, torch.full((2, 3, 16, 16), 7, dtype=torch.uint8))
    draws = np.stack([draw_background(np.random.default_rng(k), 16) for k in range(400)])
    assert 0.4 < (draws[:, 0] >= 0).mean() < 0.6 and draws[:, 0].max() < BACKGROUNDS
    assert np.array_equal(draw_background(None, 16), [-1, 0, 0])


def test_strength_scales_how_often_each_augmentation_is_drawn():
    """strength 0 draws nothing; strength s draws each change with s times its probability."""
    from sogt.train.augment import BACKGROUND_PROB, COLOR_PROB

    n = 4000
    for strength in (0.0, 0.5, 1.0):
        colours = [draw_color(np.random.default_rng([7, k]), strength)[0] for k in range(n)]
        changed = np.mean([not np.array_equal(c, IDENTITY) for c in colours])
        backgrounds = np.mean([draw_background(np.random.default_rng([8, k]), 16, strength)[0] >= 0 for k in range(n)])
        # binomial: 4 standard deviations of n = 4000 draws is at most 0.032
        assert abs(changed - COLOR_PROB * strength) < 0.032
        assert abs(backgrounds - BACKGROUND_PROB * strength) < 0.032
