"""The RGB pass's samples: how many go where, one Mitsuba kernel per wave, and denoising.

A view is path traced with `spp` samples in every pixel and at least `crop_spp` in its crop
region (the objects' DZI training crops or the visible objects, known from the GT pass
before the RGB pass), then optionally denoised by Intel Open Image Denoise, as Blender (and so
BlenderProc) do, guided by albedo and normals from a first-hit pass of `guide_spp` samples
(clean guides keep the texture a denoiser would blur). Each pixel's samples are consecutive
lanes of a wave and are summed by numpy in a fixed order, so the image is the same bytes
whatever drjit's thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Lanes per kernel launch: a bound on the pass's memory (about 40 bytes a lane) at any spp.
WAVE_LANES = 1 << 21
# Pixels around the visible objects that share their samples (crop_region "objects"): their
# anti-aliased edges and the rim the denoiser reads them with.
OBJECT_MARGIN = 4


@dataclass(frozen=True)
class Sampling:
    """How a view is sampled: spp samples per pixel everywhere, at least crop_spp in the
    training windows, and Open Image Denoise (at `quality`: high, balanced or fast) on the
    result when denoise. The denoiser's guides (albedo, shading normals) come from the
    colour's own samples, or with guide_spp > 0 from a first-hit pass of that many samples
    per pixel, which the denoiser then takes as clean. crop_region: where crop_spp goes, the
    objects' DZI training crops ("crops") or the visible objects themselves ("objects"). The
    recipe's [render] spp, crop_spp, crop_region, denoise, denoise_quality and guide_spp."""

    spp: int
    crop_spp: int = 0
    denoise: bool = False
    quality: str = "high"
    guide_spp: int = 0
    crop_region: str = "crops"

    @classmethod
    def of_recipe(cls, render: dict) -> "Sampling":
        """The sampling of a recipe's [render] table."""
        return cls(render["spp"], render["crop_spp"], render["denoise"], render["denoise_quality"],
                   render["guide_spp"], render["crop_region"])

    def region(self, infos: list, masks_visib: list, image_wh: tuple[int, int]) -> np.ndarray:
        """The flat pixel indices that get crop_spp in a view with these GT instances (their
        gt_info and visible masks): their DZI training crops ("crops"), or the objects
        themselves with OBJECT_MARGIN pixels around them ("objects")."""
        from ..gt.dzi import object_pixels, window_pixels

        if self.crop_region == "objects":
            return object_pixels(masks_visib, OBJECT_MARGIN)
        return window_pixels([info["bbox_visib"] for info in infos], image_wh)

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


def _integrator(scene, mode: str):
    """The scene's path tracer ("colour"); wrapped in Mitsuba's `aov` integrator, which adds
    albedo and shading normals at each sample's first hit ("colour+guides": the denoiser's
    guides from the very samples of the colour, anti-aliased alike, as Open Image Denoise
    asks); or that integrator alone, first hits only ("guides")."""
    import mitsuba as mi

    if mode == "colour":
        return scene.integrator()
    key = (id(scene), mode)
    if key not in _integrators:
        if len(_integrators) > 4:
            _integrators.clear()
        spec = {"type": "aov", "aovs": "albedo:albedo,normal:sh_normal"}
        if mode == "colour+guides":
            spec["integrator"] = scene.integrator()
        _integrators[key] = mi.load_dict(spec)
    return _integrators[key]


_integrators: dict = {}


def trace_wave(scene, sensor, wave: list, seed: int, mode: str = "colour") -> list:
    """Trace one wave of segments (pixels (P,) flat indices of sensor's film, samples each)
    in one kernel (`_integrator`'s modes); per segment the float64 sums: (P, 3) of linear
    colour, (P, 9) with albedo and shading normal after it, or (P, 6) of the guides alone.
    Non-finite samples (rare numerical failures) count as black."""
    import drjit as dr
    import mitsuba as mi

    from .variant import device_array

    width, height = (int(x) for x in sensor.film().crop_size())
    lane_pixels = np.concatenate([np.repeat(np.asarray(p, np.uint32), spp) for p, spp in wave])
    n = len(lane_pixels)
    if n == 1:  # one-element arrays are literals compiled into the kernel: two at least
        lane_pixels = np.repeat(lane_pixels, 2)
    sampler = mi.load_dict({"type": "independent"})
    opaque_seed = mi.UInt32(seed)
    dr.make_opaque(opaque_seed)
    sampler.seed(opaque_seed, len(lane_pixels))
    pixel = device_array(mi.UInt32, lane_pixels)
    position = mi.Vector2f(mi.Float(pixel % width), mi.Float(pixel // width)) + sampler.next_2d()
    ray, weight = sensor.sample_ray(0.0, 0.0, position / mi.ScalarVector2f(width, height), mi.Point2f(0.5))
    colour, _, aovs = _integrator(scene, mode).sample(scene, sampler, ray, None, True)
    colour = weight * colour
    channels = ([colour[0], colour[1], colour[2]] if mode != "guides" else []) + (
        list(aovs[:6]) if mode != "colour" else [])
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

    window: flat pixel indices (ascending) of the crop region (`Sampling.region`), which get
    sampling.crop_spp; None: none. seed: the view's; each wave draws from a stream
    of its own.
    """
    sensor = scene.sensors()[index]
    width, height = (int(x) for x in sensor.film().crop_size())
    own_guides = sampling.denoise and not sampling.guide_spp
    colour = _mean(scene, sensor, waves(width * height, window, sampling), [int(seed)],
                   "colour+guides" if own_guides else "colour", width, height)
    if not sampling.denoise:
        return colour[..., :3]
    if own_guides:
        return denoise(colour[..., :3], colour[..., 3:6], colour[..., 6:], sampling.quality)
    guides = _mean(scene, sensor, waves(width * height, None, Sampling(sampling.guide_spp)), [int(seed), 1],
                   "guides", width, height)
    return denoise(colour, guides[..., :3], guides[..., 3:], sampling.quality, clean_guides=True)


def _mean(scene, sensor, wave_list, seed: list, mode: str, width: int, height: int) -> np.ndarray:
    """(H, W, C) float32 mean per pixel of `trace_wave` over the waves, wave k seeded by
    seed + [k]."""
    total = count = None
    for k, wave in enumerate(wave_list):
        wave_seed = int(np.random.default_rng(seed + [k]).integers(2**32))
        for (pixels, spp), sums in zip(wave, trace_wave(scene, sensor, wave, wave_seed, mode)):
            if total is None:
                total, count = np.zeros((width * height, sums.shape[1])), np.zeros(width * height)
            total[pixels] += sums
            count[pixels] += spp
    return (total / count[:, None]).reshape(height, width, -1).astype(np.float32)


def srgb8(linear: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 sRGB of linear colour (Mitsuba's own conversion, clipped to [0, 1])."""
    import mitsuba as mi

    bitmap = mi.Bitmap(np.ascontiguousarray(linear, np.float32)).convert(
        mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return np.array(bitmap, copy=True)


def render_view(scene, index: int, sampling: Sampling, seed: int, window: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image of sensor `index`: `render_linear`, encoded."""
    return srgb8(render_linear(scene, index, sampling, seed, window))


def denoise(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, quality: str = "high",
            clean_guides: bool = False) -> np.ndarray:
    """(H, W, 3) float32 linear colour, denoised by Intel Open Image Denoise on the CPU (what
    Blender, and so BlenderProc, use), from (H, W, 3) colour, albedo and shading normals;
    clean_guides: the guides are noise-free (OIDN's cleanAux), which keeps more detail.

    OIDN runs on as many threads as drjit (one in each of several worker processes, whose
    pools would otherwise fight over the cores); its output does not depend on them."""
    pyoidn = _pyoidn()

    height, width = color.shape[:2]
    key = (quality, bool(clean_guides), height, width, _thread_count())
    if key not in _denoisers:
        _denoisers.clear()  # one configuration at a time: each holds the model's weights
        device = pyoidn.Device()
        device.set_int("numThreads", key[-1])
        device.commit()
        images = {name: np.zeros((height, width, 3), np.float32) for name in ("color", "albedo", "normal", "output")}
        flt = pyoidn.Filter(device, pyoidn.OIDN_FILTER_TYPE_RT)
        for name, image in images.items():
            flt.set_image(name, image, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_bool("hdr", True)
        flt.set_bool("cleanAux", bool(clean_guides))
        flt.set_quality(getattr(pyoidn, f"OIDN_QUALITY_{quality.upper()}"))
        flt.commit()
        _denoisers[key] = (device, flt, images)
    device, flt, images = _denoisers[key]
    images["color"][...] = color
    images["albedo"][...] = np.clip(albedo, 0.0, 1.0)
    images["normal"][...] = np.clip(normal, -1.0, 1.0)
    flt.execute()
    error = device.get_error()
    if error:
        raise RuntimeError(f"Open Image Denoise failed: {error}")
    return images["output"].copy()


_denoisers: dict = {}


def _pyoidn():
    """pyoidn, imported without the torch that it loads for tensor inputs sogt never passes
    (1.7 s and 300 MB in every render worker)."""
    import sys

    if "torch" in sys.modules:
        import pyoidn
        return pyoidn
    sys.modules["torch"] = None  # `import torch` raises ImportError meanwhile
    try:
        import pyoidn
    finally:
        del sys.modules["torch"]
    return pyoidn


def _thread_count() -> int:
    try:
        import drjit as dr

        return int(dr.thread_count())
    except Exception:
        return 0  # OIDN's own choice: every core
