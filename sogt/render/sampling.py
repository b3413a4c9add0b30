"""The RGB pass's samples: how many go where, one Mitsuba kernel per wave, and denoising.

A view is path traced with `spp` samples in every pixel and at least `crop_spp` inside the
objects' training windows (the DZI crops a trainer sees, known from the GT pass before the
RGB pass), then optionally denoised by Intel Open Image Denoise, as Blender (and so
BlenderProc) do. Each pixel's samples are consecutive lanes of a wave and are summed by
numpy in a fixed order, so the image is the same bytes whatever drjit's thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Lanes per kernel launch: a bound on the pass's memory (about 40 bytes a lane) at any spp.
WAVE_LANES = 1 << 21


@dataclass(frozen=True)
class Sampling:
    """How a view is sampled: spp samples per pixel everywhere, at least crop_spp in the
    training windows, and Open Image Denoise (at `quality`: high, balanced or fast) on the
    result when denoise. The recipe's [render] spp, crop_spp, denoise and denoise_quality."""

    spp: int
    crop_spp: int = 0
    denoise: bool = False
    quality: str = "high"

    @classmethod
    def of_recipe(cls, render: dict) -> "Sampling":
        """The sampling of a recipe's [render] table."""
        return cls(int(render["spp"]), int(render.get("crop_spp", 0)), bool(render.get("denoise", False)),
                   str(render.get("denoise_quality", "high")))

    def samples(self, in_window: bool) -> int:
        return max(self.spp, self.crop_spp) if in_window else self.spp

    def mean_spp(self, window_fraction: float) -> float:
        """Samples per pixel over the image when `window_fraction` of it is in windows."""
        return self.spp + (self.samples(True) - self.spp) * window_fraction


def waves(n_pixels: int, window: np.ndarray | None, sampling: Sampling):
    """The view's samples as waves of at most WAVE_LANES lanes (a pixel's samples never split
    between waves): each wave a list of segments (pixels (P,) uint32 flat indices, samples
    each). Every pixel gets sampling.spp, then the window's pixels (flat indices, ascending)
    the extra samples they have; a view at a few spp is one wave, so one kernel launch."""
    extra = sampling.samples(True) - sampling.spp
    groups = [(np.arange(n_pixels, dtype=np.uint32), sampling.spp)]
    if extra > 0 and window is not None and len(window):
        groups.append((np.asarray(window, np.uint32), extra))
    wave, room = [], WAVE_LANES
    for pixels, spp in groups:
        first = 0
        while first < len(pixels):
            take = min(len(pixels) - first, max(room, 0) // spp)
            if take == 0 and wave:
                yield wave
                wave, room = [], WAVE_LANES
                continue
            take = max(take, 1)
            wave.append((pixels[first:first + take], spp))
            room -= take * spp
            first += take
    if wave:
        yield wave


def _aov_integrator(scene):
    """The scene's path tracer wrapped in Mitsuba's `aov` integrator, which adds albedo and
    shading normals at each sample's first hit: the denoiser's guides from the very samples
    of the colour, so that they are anti-aliased alike (Open Image Denoise asks for that)."""
    import mitsuba as mi

    key = id(scene)
    if _aov_cache.get("key") != key:
        _aov_cache.update(key=key, integrator=mi.load_dict(
            {"type": "aov", "aovs": "albedo:albedo,normal:sh_normal", "integrator": scene.integrator()}))
    return _aov_cache["integrator"]


_aov_cache: dict = {}


def trace_wave(scene, sensor, wave: list, seed: int, aux: bool) -> list:
    """Path trace one wave of segments (pixels (P,) flat indices of sensor's film, samples
    each) in one kernel; per segment (P, 3) float64 sums of linear colour, and with aux
    (P, 9) with albedo and shading normal after it. Non-finite samples (rare numerical
    failures) count as black."""
    import drjit as dr
    import mitsuba as mi

    width, height = (int(x) for x in sensor.film().crop_size())
    lane_pixels = np.concatenate([np.repeat(np.asarray(p, np.uint32), spp) for p, spp in wave])
    n = len(lane_pixels)
    if n == 1:  # one-element arrays are literals compiled into the kernel: two at least
        lane_pixels = np.repeat(lane_pixels, 2)
    sampler = mi.load_dict({"type": "independent"})
    opaque_seed = mi.UInt32(seed)
    dr.make_opaque(opaque_seed)
    sampler.seed(opaque_seed, len(lane_pixels))
    pixel = mi.UInt32(lane_pixels)
    position = mi.Vector2f(mi.Float(pixel % width), mi.Float(pixel // width)) + sampler.next_2d()
    ray, weight = sensor.sample_ray(0.0, 0.0, position / mi.ScalarVector2f(width, height), mi.Point2f(0.5))
    integrator = _aov_integrator(scene) if aux else scene.integrator()
    colour, _, aovs = integrator.sample(scene, sampler, ray, None, True)
    colour = weight * colour
    channels = [colour[0], colour[1], colour[2]] + (list(aovs[:6]) if aux else [])
    finite = dr.isfinite(channels[0]) & dr.isfinite(channels[1]) & dr.isfinite(channels[2])
    channels = [dr.select(finite, c, 0.0) for c in channels]
    dr.eval(channels)
    lanes = [c.numpy()[:n] for c in channels]
    sums, first = [], 0
    for p, spp in wave:
        # Per channel, a pixel's samples are a contiguous row: a fast, fixed-order sum.
        stop = first + len(p) * spp
        sums.append(np.stack([c[first:stop].reshape(len(p), spp).sum(axis=1, dtype=np.float64) for c in lanes], axis=1))
        first = stop
    return sums


def render_linear(scene, index: int, sampling: Sampling, seed: int, window: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) float32 linear colour of sensor `index` (the scene's sensors sorted by name),
    denoised when sampling.denoise.

    window: flat pixel indices (ascending) of the training windows (`gt.dzi.window_pixels`),
    which get sampling.crop_spp; None: none. seed: the view's; each wave draws from a stream
    of its own.
    """
    sensor = scene.sensors()[index]
    width, height = (int(x) for x in sensor.film().crop_size())
    colour = np.zeros((width * height, 3))
    aux = np.zeros((width * height, 6)) if sampling.denoise else None
    count = np.zeros(width * height)
    for k, wave in enumerate(waves(width * height, window, sampling)):
        wave_seed = int(np.random.default_rng([int(seed), k]).integers(2**32))
        for (pixels, spp), sums in zip(wave, trace_wave(scene, sensor, wave, wave_seed, sampling.denoise)):
            colour[pixels] += sums[:, :3]
            count[pixels] += spp
            if aux is not None:
                aux[pixels] += sums[:, 3:]
    colour = (colour / count[:, None]).reshape(height, width, 3).astype(np.float32)
    if aux is None:
        return colour
    aux = (aux / count[:, None]).reshape(height, width, 6).astype(np.float32)
    return denoise(colour, aux[..., :3], aux[..., 3:], sampling.quality)


def srgb8(linear: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 sRGB of linear colour (Mitsuba's own conversion, clipped to [0, 1])."""
    import mitsuba as mi

    bitmap = mi.Bitmap(np.ascontiguousarray(linear, np.float32)).convert(
        mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return np.array(bitmap, copy=True)


def render_view(scene, index: int, sampling: Sampling, seed: int, window: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image of sensor `index`: `render_linear`, encoded."""
    return srgb8(render_linear(scene, index, sampling, seed, window))


def denoise(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, quality: str = "high") -> np.ndarray:
    """(H, W, 3) float32 linear colour, denoised by Intel Open Image Denoise on the CPU (what
    Blender, and so BlenderProc, use), from (H, W, 3) colour, albedo and shading normals."""
    import pyoidn

    color, albedo, normal = (np.ascontiguousarray(a, np.float32) for a in (color, albedo, normal))
    return pyoidn.denoise(color, np.clip(albedo, 0.0, 1.0), np.clip(normal, -1.0, 1.0), hdr=True, quality=quality)
