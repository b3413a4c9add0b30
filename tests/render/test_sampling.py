"""The RGB pass's samples (sogt.render.sampling): where they go (windows, waves within the
lane bound, sums per pixel), the mean per pixel on scenes with analytic radiance (tiny images,
a few spp), sRGB encoding, and Open Image Denoise on flat and noisy images."""

import numpy as np
import pytest

from sogt.render import sampling
from sogt.render.sampling import Sampling, denoise, render_linear, render_view, srgb8, waves

W, H = 32, 24
K = np.array([[40.0, 0.0, 15.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])


def test_samples_per_pixel_inside_and_outside_windows():
    s = Sampling(2, 10)
    assert (s.samples(False), s.samples(True)) == (2, 10)
    assert s.mean_spp(0.0) == 2 and s.mean_spp(1.0) == 10 and s.mean_spp(0.25) == pytest.approx(4.0)
    assert Sampling(8, 4).samples(True) == 8 and Sampling(8, 4).mean_spp(0.5) == 8  # crop_spp: a floor


def test_a_recipe_s_render_table_gives_its_sampling():
    from sogt.scene.recipe import load_recipe

    render = load_recipe("bop", {"render.spp": 3, "render.crop_spp": 9, "render.guide_spp": 2,
                                 "render.crop_region": "crops", "render.denoise": False})["render"]
    assert Sampling.of_recipe(render) == Sampling(3, 9, False, render["denoise_quality"], 2, "crops")


def test_the_crop_region_is_the_windows_or_the_dilated_objects():
    from sogt.gt.dzi import object_pixels, window_pixels

    mask = np.zeros((H, W), bool)
    mask[10:12, 5:8] = True
    infos = [{"bbox_visib": [5, 10, 2, 1]}, {"bbox_visib": [-1, -1, -1, -1]}]
    masks = [mask, np.zeros((H, W), bool)]
    objects = Sampling(1, 4, crop_region="objects").region(infos, masks, (W, H))
    np.testing.assert_array_equal(objects, object_pixels(masks, sampling.OBJECT_MARGIN))
    assert len(objects) == (2 + 2 * 4) * (3 + 2 * 4)  # the 2 x 3 mask and 4 pixels around it
    np.testing.assert_array_equal(Sampling(1, 4).region(infos, masks, (W, H)), window_pixels([[5, 10, 2, 1]], (W, H)))


@pytest.mark.parametrize("seed", range(4))
def test_waves_hold_every_sample_once_within_the_lane_bound(monkeypatch, seed):
    rng = np.random.default_rng(seed)
    lanes = int(rng.integers(5, 60))
    monkeypatch.setattr(sampling, "WAVE_LANES", lanes)
    n = int(rng.integers(1, 80))
    window = np.sort(rng.choice(n, int(rng.integers(0, n + 1)), replace=False)).astype(np.uint32)
    s = Sampling(int(rng.integers(1, 5)), int(rng.integers(0, 12)))
    extra = s.samples(True) - s.spp
    got = list(waves(n, window, s))
    segments = [seg for wave in got for seg in wave]
    # In order: every pixel at spp, then the window's pixels at their extra samples.
    order = np.concatenate([p for p, _ in segments])
    want = np.concatenate([np.arange(n), window if extra > 0 else []]).astype(np.uint32)
    np.testing.assert_array_equal(order, want)
    assert all(p.dtype == np.uint32 and spp in (s.spp, extra) and len(p) for p, spp in segments)
    counts = np.zeros(n)
    for p, spp in segments:
        np.add.at(counts, p, spp)
    np.testing.assert_array_equal(counts, s.spp + extra * np.isin(np.arange(n), window))
    sizes = [sum(len(p) * spp for p, spp in wave) for wave in got]
    assert sum(sizes) == counts.sum()
    for wave, size in zip(got, sizes):
        assert size <= lanes or (len(wave) == 1 and len(wave[0][0]) == 1)  # one pixel over the bound
    # Full waves: each but the last ended because its next pixel's samples did not fit.
    firsts = [wave[0][1] for wave in got[1:]]
    assert all(size + nxt > lanes for size, nxt in zip(sizes, firsts))


def test_no_window_or_no_extra_samples_add_nothing():
    assert [[(len(p), spp) for p, spp in w] for w in waves(10, None, Sampling(3, 8))] == [[(10, 3)]]
    assert [[(len(p), spp) for p, spp in w] for w in waves(10, np.arange(4), Sampling(3, 2))] == [[(10, 3)]]


def tiny_scene(shapes):
    from sogt.render.rgb import sensor_dict
    from sogt.render.variant import set_variant

    set_variant(None)
    import mitsuba as mi

    return mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 2},
                         "sensor": sensor_dict(np.eye(3), np.zeros(3), K, W, H, 1), **shapes})


def test_a_constant_sky_is_its_radiance_in_every_pixel_at_any_spp():
    scene = tiny_scene({"sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.25, 2.0]}}})
    window = np.array([0, 5, 6, 100, W * H - 1], np.uint32)
    for s, win in ((Sampling(1), None), (Sampling(3, 7), window)):
        img = render_linear(scene, 0, s, seed=1, window=win)
        assert img.shape == (H, W, 3) and img.dtype == np.float32
        np.testing.assert_array_equal(img.reshape(-1, 3), np.tile([0.5, 0.25, 2.0], (W * H, 1)))
    np.testing.assert_array_equal(render_view(scene, 0, Sampling(2), 1), srgb8(render_linear(scene, 0, Sampling(2), 1)))


def test_crop_samples_only_change_the_window_and_bring_it_nearer_the_truth():
    # An emitting wall at 1 m over x <= 0.0105 m: its edge at u = 15.5 + 40 x 0.0105 = 15.92;
    # BOP's pixel u spans [u - 0.5, u + 0.5], so column 15 is 92% lit and column 16 42%.
    import mitsuba as mi

    edge = 0.0105
    T = mi.ScalarTransform4f().translate([(edge - 2.0) / 2, 0.0, 1.0]) @ mi.ScalarTransform4f().scale(
        [(edge + 2.0) / 2, 2.0, 1.0]) @ mi.ScalarTransform4f().rotate([1, 0, 0], 180)
    scene = tiny_scene({"wall": {"type": "rectangle", "to_world": T,
                                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}})
    truth = np.clip(K[0, 2] + K[0, 0] * edge - (np.arange(W) - 0.5), 0.0, 1.0)
    truth = np.tile(truth, (H, 1))
    window = np.flatnonzero(np.tile((np.arange(W) >= 15) & (np.arange(W) <= 16), (H, 1))).astype(np.uint32)
    base = render_linear(scene, 0, Sampling(2), 5)[..., 0]
    more = render_linear(scene, 0, Sampling(2, 64), 5, window)[..., 0]
    outside = np.ones(W * H, bool)
    outside[window] = False
    np.testing.assert_array_equal(base.ravel()[outside], more.ravel()[outside])  # the same draws
    np.testing.assert_array_equal(base.ravel()[outside], truth.ravel()[outside])  # whole pixels: exact
    err = lambda img: np.abs(img.ravel()[window] - truth.ravel()[window]).mean()  # noqa: E731
    assert err(more) < 0.1 < err(base)
    assert np.abs(more[:, 15:17].mean(axis=0) - truth[0, 15:17]).max() < 0.03


def test_srgb8_encodes_with_the_srgb_curve_dithered_and_clips():
    def encode(c):
        return 255 * (12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055)

    values = np.linspace(-0.5, 1.5, 41)
    image = np.repeat(np.tile(values[None, :, None], (16, 1, 1)), 3, axis=2).astype(np.float32)
    got = srgb8(image)
    assert got.dtype == np.uint8 and got.shape == image.shape
    assert got.tobytes() == srgb8(image).tobytes()  # a fixed pattern, not noise
    want = np.array([encode(min(max(float(c), 0.0), 1.0)) for c in image[0, :, 0]])
    # Mitsuba's conversion dithers: each byte within one of the curve's, their mean on it.
    assert (np.abs(got[..., 0] - want) < 1.0).all()
    np.testing.assert_allclose(got[..., 0].mean(axis=0), want, atol=0.5)
    np.testing.assert_array_equal(got[:, values <= 0], 0)
    np.testing.assert_array_equal(got[:, values >= 1], 255)


def test_denoise_keeps_a_flat_image_and_removes_noise():
    flat = np.full((48, 48, 3), 0.5, np.float32)
    normal = np.zeros_like(flat)
    normal[..., 2] = 1.0
    inner = (slice(4, -4), slice(4, -4))  # OIDN's own border effects stay within a few pixels
    out = denoise(flat, flat, normal, "fast")
    assert out.shape == flat.shape and out.dtype == np.float32
    np.testing.assert_allclose(out[inner], 0.5, atol=0.01)
    noisy = flat + np.random.default_rng(0).normal(0.0, 0.1, flat.shape).astype(np.float32)
    cleaned = denoise(noisy, flat, normal, "fast", clean_guides=True)
    assert np.abs(cleaned - 0.5)[inner].mean() < 0.2 * np.abs(noisy - 0.5)[inner].mean()


def test_denoise_does_not_depend_on_drjit_s_thread_count():
    import drjit as dr

    noisy = 0.5 + np.random.default_rng(1).normal(0.0, 0.1, (32, 32, 3)).astype(np.float32)
    normal = np.zeros_like(noisy)
    normal[..., 2] = 1.0
    before = dr.thread_count()
    try:
        dr.set_thread_count(1)
        one = denoise(noisy, np.full_like(noisy, 0.5), normal, "fast")
        dr.set_thread_count(2)
        two = denoise(noisy, np.full_like(noisy, 0.5), normal, "fast")
    finally:
        dr.set_thread_count(before)
    assert one.tobytes() == two.tobytes()
