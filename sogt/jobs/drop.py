"""One drop of `sogt render`, in a worker process: compose and settle the scene, trace the GT
of every view, then path-trace its RGB, and write it all; and the care of the process's
memory around it.

The job hands each worker one `DropConfig` (through the pool's initializer) and then drop
numbers; each drop answers with a `DropResult`.
"""

from __future__ import annotations

import gc
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bop import paths, records
from ..bop.targets_out import write_targets
from ..bop.writer import coco_entries, depth_scale_for, write_fragment, write_gt_images, write_rgb
from ..camera import Camera
from ..catalog.lookup import load_object_set
from .plan import RenderPlan
from .pool import SharedCount

STAGES = ("physics", "rgb", "gt", "write")  # where a drop's seconds go


@dataclass(frozen=True)
class ObjectSource:
    """Where the objects come from (`catalog.lookup.load_object_set`'s arguments), for a
    worker that starts its own interpreter (spawn, Ray) and loads them itself."""

    objects: str
    bop_root: str | None
    obj_ids: list[int] | None
    scale: float


@dataclass(frozen=True)
class DropConfig:
    """Everything a drop worker needs besides the drop's number; the same for every drop of
    a run. recipe: the loaded recipe dict; radius: the cameras' (min, max) mm; variant: the
    Mitsuba variant asked for (None: the best one), variant_name: the one chosen; pool, library:
    the distractor pool and the room's material folder (None: none, procedural)."""

    plan: RenderPlan
    seed: int
    recipe: dict
    radius: tuple[float, float]
    split_path: str
    layout: str
    rgb_format: str
    variant: str | None
    variant_name: str
    source: ObjectSource
    camera: Camera
    pool: object = None
    library: object = None


@dataclass
class DropResult:
    """What a drop reports: its number, its images, seconds per stage (STAGES), and the
    worker's resident and peak memory (MB) after it."""

    drop: int
    images: int
    stages: dict = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    rss_mb: float = 0.0
    peak_rss_mb: float = 0.0


@dataclass
class DropWorker:
    """A worker process's state, made once by `init_worker`."""

    config: DropConfig
    objset: object
    atlas: object
    ticks: SharedCount | None = None


_worker: DropWorker | None = None  # the pool's initializer has nowhere else to put it


def init_worker(config: DropConfig, threads: int | None = None, ticks: SharedCount | None = None,
                objset=None) -> None:
    """The pool initializer: the Mitsuba variant, drjit's threads, the object set (objset, or
    loaded from config.source) and its texture atlas. ticks: counts finished images."""
    global _worker
    from ..render.rgb import texture_atlas
    from ..render.variant import set_variant

    _heap_returns_large_blocks()
    set_variant(config.variant)
    if threads is not None and not config.variant_name.startswith("scalar"):
        import drjit as dr

        dr.set_thread_count(threads)
    if objset is None:  # a started interpreter (spawn, Ray) loads its own, with the run's camera
        src = config.source
        objset = load_object_set(src.objects, src.bop_root, src.obj_ids, src.scale)
        objset.K, objset.width, objset.height = config.camera.K, config.camera.width, config.camera.height
    _worker = DropWorker(config, objset, texture_atlas(list(objset.objects.values())), ticks)


def render_drop(g: int) -> DropResult:
    """Render drop g (`_render_drop`), then give its memory back before measuring what the
    process still holds."""
    result = _render_drop(g)
    gc.collect()
    # Each scene compiles its own kernels: drop them too (they reload from drjit's disk cache),
    # for a process that renders more drops and for a figure of what the drop leaves behind.
    _release_device_memory(kernels=True)
    _trim_heap()
    result.rss_mb, result.peak_rss_mb = current_rss_mb(), peak_rss_mb()
    return result


def _render_drop(g: int) -> DropResult:
    """Compose, settle, render and write drop g; its fragment is written last.

    Two passes: the GT of every view first (its boxes say where the training crops are,
    which get more samples), then, with the GT scene gone, the RGB. Mitsuba traces every
    shape and BSDF it holds into each RGB kernel, so the caster's meshes would make a kernel
    of each drop's own instead of one that every drop shares."""
    from ..render.gtpass import frame_gt
    from ..render.raycast import RayCaster
    from ..render.rgb import build_scene
    from ..render.sampling import Sampling, render_view
    from ..render.variant import active_variant, require_path_tracer
    from ..scene.cameras import sample_cameras
    from ..scene.layout import compose_scene

    require_path_tracer(active_variant())  # a worker whose llvm backend failed fell back: before any file
    cfg, objset = _worker.config, _worker.objset
    plan = cfg.plan
    scene_id, drop_in_scene = plan.scene_of(g)
    split_path = Path(cfg.split_path)
    scene_dir = paths.scene_dir(split_path, scene_id)
    K, W, H = objset.K, objset.width, objset.height
    result = DropResult(g, plan.views(g))
    stages = result.stages
    rng = np.random.default_rng([cfg.seed, g])
    start = time.perf_counter()
    layout = compose_scene(cfg.recipe, objset, rng, cfg.pool, cfg.library)
    cameras = sample_cameras(layout, objset, cfg.recipe, cfg.radius, objset.camera, plan.views(g), rng)
    stages["physics"] = time.perf_counter() - start
    frag = records.empty_fragment()
    sampling = Sampling.of_recipe(cfg.recipe["render"])
    windows = []
    caster = RayCaster({**objset.objects, **layout.distractors}, cfg.variant)
    for view, (R_w2c, t_w2c) in enumerate(cameras):
        im_id = plan.im_id(g, view)
        t0 = time.perf_counter()
        gt = frame_gt(caster, layout, R_w2c, t_w2c, K, W, H)
        _release_device_memory()
        t1 = time.perf_counter()
        windows.append(sampling.region(gt.infos, gt.masks_visib, (W, H)))
        depth_scale = depth_scale_for(float(gt.depth.max()))
        write_gt_images(scene_dir, im_id, gt.depth, depth_scale, gt.masks_full, gt.masks_visib)
        write_targets(split_path, scene_id, im_id, gt.targets, cfg.layout, (W, H))
        rgb_name = paths.rgb_path(scene_dir, im_id, cfg.rgb_format).relative_to(scene_dir).as_posix()
        image, anns = coco_entries(im_id, gt.obj_ids, gt.masks_visib, gt.infos, W, H, rgb_name, im_id * 1000)
        records.add_frame(frag, im_id, [records.gt_entry(R, t, o) for (R, t), o in zip(gt.poses, gt.obj_ids)],
                          records.camera_entry(K, depth_scale, R_w2c, t_w2c), gt.infos, image, anns)
        stages["gt"] += t1 - t0
        stages["write"] += time.perf_counter() - t1
    del caster, gt
    gc.collect()
    scene = build_scene(layout, objset, cameras, objset.camera, cfg.recipe, cfg.variant, _worker.atlas)
    for view, window in enumerate(windows):
        t0 = time.perf_counter()
        rgb = render_view(scene, view, sampling, int(np.random.default_rng([cfg.seed, g, view]).integers(2**31)),
                          window)
        t1 = time.perf_counter()
        write_rgb(scene_dir, plan.im_id(g, view), rgb, cfg.rgb_format)
        stages["rgb"] += t1 - t0
        stages["write"] += time.perf_counter() - t1
        if _worker.ticks is not None:
            _worker.ticks.add(1)
    write_fragment(scene_dir, drop_in_scene, frag)
    return result


def _release_device_memory(kernels: bool = False) -> None:
    """Free the buffers drjit caches for reuse (the next frame's sizes differ anyway), and
    with `kernels` its compiled kernels."""
    if not _worker.config.variant_name.startswith("scalar"):
        import drjit as dr

        if kernels:
            dr.flush_kernel_cache()
        dr.flush_malloc_cache()


def _heap_returns_large_blocks(threshold: int = 256 * 1024) -> None:
    """Serve allocations above `threshold` bytes by mmap, so that freeing them returns them.

    glibc otherwise raises its mmap threshold as large blocks are freed and carves later ones
    out of the heap, where a few live bytes pin whole freed regions: after a drop such a
    process held 0 or about 45 MB more, depending on the scenes it had seen.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").mallopt(-3, int(threshold))  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


def _trim_heap() -> None:
    """Give freed heap pages back to the OS (glibc keeps them, so RSS would creep up)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def peak_rss_mb() -> float:
    """High-water mark of this process's resident memory since it started (MB). /proc's
    VmHWM, since getrusage's maxrss also counts the parent's memory at fork."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except (OSError, IndexError, ValueError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def current_rss_mb() -> float:
    """Resident memory of this process now (MB); the peak where /proc is missing."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * resource.getpagesize() / 2**20
    except (OSError, IndexError, ValueError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
