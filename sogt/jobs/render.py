"""`sogt render`: physically-based BOP training scenes with exact GT, written as BOP data.

The unit of work is a drop: one composed scene, settled by physics, seen by the recipe's
cameras (25). Drop g is seeded by (seed, g) alone and lands in scene folder g // (1000 / 25),
so the bytes never depend on the worker count, the shard split or the machine. Shard k/N
renders the scene folders f with f % N == k; every shard writes the same models/, camera.json
and key_to_shard.json, so shards copied together equal one run.
"""

from __future__ import annotations

import gc
import math
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bop.targets_out import LAYOUTS, write_targets
from ..bop.wds import image_key, shard_name, write_key_to_shard, write_scene_shard
from ..bop.writer import (IMAGES_PER_SCENE, coco_entries, depth_scale_for, fragment_path, merge_scene,
                          write_fragment, write_frame, write_models)
from ..catalog.objectset import load_object_set
from ..catalog.presets import PRESETS
from ..errors import SogtError, check_at_least
from ..fileio import ensure_writable_dir, remove_stale_temporaries, write_json
from ..progress import progress
from .pool import ordered_map, ray_map

FORMATS = ("bop", "wds", "both")
# Each drop renders in a fresh process, as BlenderProc starts a fresh Blender per scene:
# a long-lived one kept 1-2 MB a drop, and now and then 30-50 MB more, that no flush or trim
# returned. Start-up costs about 0.4 s a drop (25 images).
DROPS_PER_PROCESS = 1


@dataclass(frozen=True)
class RenderPlan:
    """Where each of n images goes: drops of `per_drop` views, `drops_per_scene` per folder."""

    n: int
    per_drop: int
    images_per_scene: int = IMAGES_PER_SCENE

    @property
    def drops_per_scene(self) -> int:
        return max(1, self.images_per_scene // self.per_drop)

    @property
    def n_drops(self) -> int:
        return math.ceil(self.n / self.per_drop)

    @property
    def n_scenes(self) -> int:
        return math.ceil(self.n_drops / self.drops_per_scene)

    def views(self, g: int) -> int:
        return min(self.per_drop, self.n - g * self.per_drop)

    def scene_of(self, g: int) -> tuple[int, int]:
        """(scene folder, drop index inside it) of drop g."""
        return g // self.drops_per_scene, g % self.drops_per_scene

    def drops(self, scene: int) -> list[int]:
        first = scene * self.drops_per_scene
        return list(range(first, min(first + self.drops_per_scene, self.n_drops)))

    def im_id(self, g: int, view: int) -> int:
        return self.scene_of(g)[1] * self.per_drop + view

    def keys(self, scene: int) -> list[str]:
        return [image_key(scene, self.im_id(g, c)) for g in self.drops(scene) for c in range(self.views(g))]


@dataclass
class RenderReport:
    images: int = 0
    skipped_drops: int = 0
    seconds: float = 0.0
    stage_seconds: dict = field(default_factory=lambda: {"physics": 0.0, "rgb": 0.0, "gt": 0.0, "write": 0.0})
    rss_mb: list = field(default_factory=list)  # (images so far, resident MB after the drop)
    peak_rss_mb: list = field(default_factory=list)  # (images so far, peak MB of the drop's process)
    # (images so far, resident MB of this process, which lives through the whole run)
    parent_rss_mb: list = field(default_factory=list)

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds if self.seconds else 0.0


_worker: dict = {}


def _init_worker(config: dict, threads=None, objset=None):
    from ..render.variant import set_variant

    _heap_returns_large_blocks()
    set_variant(config["variant"])
    if threads is not None and not config["variant_name"].startswith("scalar"):
        import drjit as dr

        dr.set_thread_count(threads)
    _worker["config"] = config
    _worker["objset"] = objset if objset is not None else load_object_set(
        config["objects"], config["bop_root"], config["obj_ids"], config["scale"])


def render_drop(g: int) -> dict:
    """Render drop g (`_render_drop`), then give its memory back before measuring what the
    process still holds: {"drop", "images", "stages", "rss_mb", "peak_rss_mb"}."""
    result = _render_drop(g)
    gc.collect()
    # Each scene compiles its own kernels: drop them too (they reload from drjit's disk cache),
    # for a process that renders more drops and for a figure of what the drop leaves behind.
    _release_device_memory(kernels=True)
    _trim_heap()
    return {**result, "rss_mb": current_rss_mb(), "peak_rss_mb": peak_rss_mb()}


def _render_drop(g: int) -> dict:
    """Compose, settle, render and write drop g; its fragment is written last."""
    from ..render.gtpass import frame_gt
    from ..render.raycast import RayCaster
    from ..render.rgb import build_scene, render_view
    from ..scene.cameras import sample_cameras
    from ..scene.layout import compose_scene

    cfg, objset = _worker["config"], _worker["objset"]
    plan = RenderPlan(cfg["n"], cfg["per_drop"], cfg["images_per_scene"])
    scene_id, drop_in_scene = plan.scene_of(g)
    split_path = Path(cfg["split_path"])
    scene_dir = split_path / f"{scene_id:06d}"
    K, W, H = objset.K, objset.width, objset.height
    stages = {}
    rng = np.random.default_rng([cfg["seed"], g])
    start = time.perf_counter()
    layout = compose_scene(cfg["recipe"], objset, rng)
    cameras = sample_cameras(layout, objset, cfg["recipe"], cfg["radius"], K, W, H, plan.views(g), rng)
    stages["physics"] = time.perf_counter() - start
    caster = RayCaster({**objset.objects, **layout.distractors}, cfg["variant"])
    scene = build_scene(layout, objset, cameras, K, W, H, cfg["recipe"], cfg["variant"])
    stages["rgb"] = stages["gt"] = stages["write"] = 0.0
    frag = {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}, "coco_images": [], "coco_annotations": []}
    spp = int(cfg["recipe"]["render"]["spp"])
    for view, (R_w2c, t_w2c) in enumerate(cameras):
        im_id = plan.im_id(g, view)
        t0 = time.perf_counter()
        rgb = render_view(scene, view, spp, int(np.random.default_rng([cfg["seed"], g, view]).integers(2**31)),
                          bool(cfg["recipe"]["render"].get("denoise", False)))
        t1 = time.perf_counter()
        gt = frame_gt(caster, layout, R_w2c, t_w2c, K, W, H)
        _release_device_memory()
        t2 = time.perf_counter()
        depth_scale = depth_scale_for(float(gt.depth.max()))
        write_frame(scene_dir, im_id, rgb, cfg["rgb_format"], gt.depth, depth_scale, gt.masks_full, gt.masks_visib)
        write_targets(split_path, scene_dir, scene_id, im_id, gt.targets, cfg["layout"], (W, H))
        key = str(im_id)
        frag["scene_gt"][key] = [{"cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist(), "obj_id": int(o)}
                                 for (R, t), o in zip(gt.poses, gt.obj_ids)]
        frag["scene_camera"][key] = {"cam_K": K.ravel().tolist(), "depth_scale": depth_scale,
                                     "cam_R_w2c": R_w2c.ravel().tolist(), "cam_t_w2c": t_w2c.tolist()}
        frag["scene_gt_info"][key] = gt.infos
        image, anns = coco_entries(im_id, gt.obj_ids, gt.masks_visib, gt.infos, W, H,
                                   f"rgb/{im_id:06d}.{cfg['rgb_format']}", im_id * 1000)
        frag["coco_images"].append(image)
        frag["coco_annotations"] += anns
        t3 = time.perf_counter()
        stages["rgb"] += t1 - t0
        stages["gt"] += t2 - t1
        stages["write"] += t3 - t2
    write_fragment(scene_dir, drop_in_scene, frag)
    return {"drop": g, "images": plan.views(g), "stages": stages}


def _release_device_memory(kernels: bool = False) -> None:
    """Free the buffers drjit caches for reuse (the next frame's sizes differ anyway), and
    with `kernels` its compiled kernels."""
    if not _worker["config"]["variant_name"].startswith("scalar"):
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


def parse_shard(text: str | None) -> tuple[int, int]:
    if not text:
        return 0, 1
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise SogtError(f"--shard takes k/N (for example 0/4), got '{text}'") from None
    if not (n >= 1 and 0 <= k < n):
        raise SogtError(f"--shard {text}: need 0 <= k < N")
    return k, n


def run_render(
    out: str | Path,
    objects: str = "demo",
    n: int = 25,
    seed: int = 0,
    recipe: str = "bop",
    spp: int | None = None,
    fmt: str = "bop",
    layout: str = "sogt",
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    resume: bool = False,
    bop_root: str | None = None,
    obj_ids: list[int] | None = None,
    scale: float = 1.0,
    variant: str | None = None,
    rgb_format: str = "jpg",
    split: str = "train_pbr",
    show_progress: bool = True,
    recipe_overrides: dict | None = None,
    images_per_scene: int = IMAGES_PER_SCENE,
    executor: str = "local",
    address: str | None = None,
    distractor_gt: bool = False,
    denoise: bool | None = None,
) -> RenderReport:
    """Render n images of `objects` (demo, lm, lmo, ycbv or a models folder) into out/.
    distractor_gt: give the distractors GT too (the recipe's `objects.distractor_gt`);
    denoise: Open Image Denoise on the colour (None: the recipe's `render.denoise`)."""
    from ..render.variant import choose_variant
    from ..scene.layout import distractors_have_gt, run_distractors
    from ..scene.recipe import load_recipe

    check_at_least(n=(n, 1), spp=(spp, 1), workers=(workers, 1), seed=(seed, 0),
                   images_per_scene=(images_per_scene, 1))
    if executor not in ("local", "ray"):
        raise SogtError(f"unknown executor '{executor}' (local or ray)")
    if fmt not in FORMATS:
        raise SogtError(f"unknown format '{fmt}' (choose from {', '.join(FORMATS)})")
    if layout not in LAYOUTS:
        raise SogtError(f"unknown layout '{layout}' (choose from {', '.join(LAYOUTS)})")
    if rgb_format not in ("jpg", "png"):
        raise SogtError("--image-format is jpg or png")
    overrides = dict(recipe_overrides or {})
    if spp is not None:
        overrides["render.spp"] = int(spp)
    if distractor_gt:
        overrides["objects.distractor_gt"] = True
    if denoise is not None:
        overrides["render.denoise"] = bool(denoise)
    rec = load_recipe(recipe, overrides)
    objset = load_object_set(objects, bop_root, obj_ids, scale)
    if objset.K is None:
        lm = PRESETS["lm"]
        objset.K, objset.width, objset.height = lm.K_array, lm.width, lm.height
    radius = rec["cameras"]["radius"]
    if radius == "preset":
        preset = PRESETS.get(objects)
        radius = preset.camera_radius_mm if preset else PRESETS["lm"].camera_radius_mm
    out = Path(out)
    split_path = out / split
    plan = RenderPlan(int(n), int(rec["cameras"]["per_scene"]), int(images_per_scene))
    k, n_shards = shard
    mine = [s for s in range(plan.n_scenes) if s % n_shards == k]
    ensure_writable_dir(out)
    if not resume:
        taken = [s for s in mine if (split_path / f"{s:06d}").exists()]
        if taken:
            raise SogtError(f"{split_path / f'{taken[0]:06d}'} exists: pass --resume to continue that run, or a new --out")
    models = dict(objset.objects)
    if distractors_have_gt(rec):
        # Every drop of the run, not only this shard's, so all shards write the same models/.
        models.update(run_distractors(rec, objset, int(seed), range(plan.n_drops)))
    write_models(out / "models", models)
    write_json(out / "camera.json", {"cx": objset.K[0, 2], "cy": objset.K[1, 2], "fx": objset.K[0, 0],
                                     "fy": objset.K[1, 1], "width": objset.width, "height": objset.height,
                                     "depth_scale": 0.1})
    if fmt in ("wds", "both"):
        write_key_to_shard(out / "wds" / "key_to_shard.json", {s: plan.keys(s) for s in range(plan.n_scenes)})
    tasks, report = [], RenderReport()
    for s in mine:
        scene_dir = split_path / f"{s:06d}"
        ensure_writable_dir(scene_dir)
        for sub in ("", "rgb", "depth", "mask", "mask_visib", "targets", ".parts"):
            if (scene_dir / sub).is_dir():
                remove_stale_temporaries(scene_dir / sub)
        merged = (scene_dir / "scene_gt.json").exists()
        for g in plan.drops(s):
            if merged or fragment_path(scene_dir, plan.scene_of(g)[1]).exists():
                report.skipped_drops += 1
            else:
                tasks.append(g)
    config = {
        "n": plan.n, "per_drop": plan.per_drop, "images_per_scene": plan.images_per_scene, "seed": int(seed), "recipe": rec, "radius": tuple(radius),
        "split_path": str(split_path), "layout": layout, "rgb_format": rgb_format, "variant": variant,
        "variant_name": choose_variant(variant), "objects": objects, "bop_root": bop_root, "obj_ids": obj_ids,
        "scale": scale,
    }
    names = {i: m.name for i, m in models.items()}
    pending = {s: [g for g in plan.drops(s) if g in set(tasks)] for s in mine}
    total = sum(plan.views(g) for g in tasks)
    bar = progress(total, "render", show_progress)
    start = time.perf_counter()
    threads = 1 if workers > 1 else None
    try:
        for s in [s for s in mine if not pending[s]]:
            _finish_scene(split_path, s, plan, names, fmt, layout)
        if executor == "ray":
            results = ray_map(render_drop, tasks, _init_worker, (config, 1), address, DROPS_PER_PROCESS)
        else:
            results = ordered_map(render_drop, tasks, workers, _init_worker, (config, threads), (objset,),
                                  tasks_per_process=DROPS_PER_PROCESS)
        for res in results:
            report.images += res["images"]
            for key, value in res["stages"].items():
                report.stage_seconds[key] += value
            report.rss_mb.append((report.images, res["rss_mb"]))
            report.peak_rss_mb.append((report.images, res["peak_rss_mb"]))
            report.parent_rss_mb.append((report.images, current_rss_mb()))
            bar.update(res["images"])
            s = plan.scene_of(res["drop"])[0]
            pending[s].remove(res["drop"])
            if not pending[s]:
                _finish_scene(split_path, s, plan, names, fmt, layout)
    finally:
        bar.close()
    report.seconds = time.perf_counter() - start
    return report


def _finish_scene(split_path: Path, scene: int, plan: RenderPlan, names: dict, fmt: str, layout: str) -> None:
    """Merge a completed scene folder's JSON files and write its webdataset shard."""
    scene_dir = split_path / f"{scene:06d}"
    if not (scene_dir / "scene_gt.json").exists():
        merge_scene(scene_dir, len(plan.drops(scene)), names)
    if fmt in ("wds", "both"):
        shard = split_path.parent / "wds" / shard_name(scene)
        if not shard.exists():
            write_scene_shard(split_path, scene_dir, shard, layout)
