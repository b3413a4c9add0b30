"""`sogt render`: physically-based BOP training scenes with exact GT, written as BOP data.

The unit of work is a drop: one composed scene, settled by physics, seen by the recipe's
cameras (25). Drop g is seeded by (seed, g) alone and lands in scene folder g // (1000 / 25),
so the bytes never depend on the worker count, the shard split or the machine. Shard k/N
renders the scene folders f with f % N == k; every shard writes the same models/, camera.json,
key_to_shard.json and sogt_render.json, so shards copied together equal one run.

OUT/sogt_render.json records every setting that decides the bytes; a run into an OUT that
holds another render's settings stops before it writes. A lock per shard keeps a second run
of the same shard out while the first one lives (docs/reliability.md).
"""

from __future__ import annotations

import gc
import math
import resource
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__, locks, manifest
from ..bop import paths, records
from ..bop.targets_out import write_targets
from ..bop.wds import write_key_to_shard, write_scene_shard
from ..bop.writer import (IMAGES_PER_SCENE, clear_killed_writes, coco_entries, depth_scale_for, merge_scene,
                          missing_drops, retire_fragments, scene_complete, write_fragment, write_gt_images, write_models,
                          write_rgb)
from ..catalog.lookup import load_object_set
from ..catalog.presets import PRESETS
from ..errors import SogtError, SogtWarning, check_at_least
from ..fileio import create_json, ensure_writable_dir, remove_stale_temporaries
from ..progress import follow, progress
from .pool import SharedCount, ordered_map, ray_map

FORMATS = ("bop", "wds", "both")
# BOP names scene folders and images with six digits.
MAX_SCENES = 1_000_000
MAX_IMAGES_PER_SCENE = 1_000_000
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
        return [paths.image_key(scene, self.im_id(g, c)) for g in self.drops(scene) for c in range(self.views(g))]

    def check(self) -> None:
        """Refuse plans whose scene or image ids do not fit BOP's six digits."""
        if self.images_per_scene > MAX_IMAGES_PER_SCENE:
            raise SogtError(f"--images-per-scene {self.images_per_scene}: at most {MAX_IMAGES_PER_SCENE:,} "
                            f"(BOP's six-digit image ids)")
        if self.n_scenes > MAX_SCENES:
            raise SogtError(f"--n {self.n:,} needs {self.n_scenes:,} scene folders of {self.images_per_scene} images; "
                            f"BOP's six-digit names allow {MAX_SCENES:,} (raise --images-per-scene or lower --n)")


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


def _init_worker(config: dict, threads=None, ticks: SharedCount | None = None, objset=None):
    from ..render.variant import set_variant

    _heap_returns_large_blocks()
    set_variant(config["variant"])
    if threads is not None and not config["variant_name"].startswith("scalar"):
        import drjit as dr

        dr.set_thread_count(threads)
    _worker["config"] = config
    _worker["ticks"] = ticks
    if objset is None:  # a started interpreter (spawn, Ray) loads its own, with the run's camera
        objset = load_object_set(config["objects"], config["bop_root"], config["obj_ids"], config["scale"])
        objset.K, objset.width, objset.height = np.array(config["K"]), config["width"], config["height"]
    _worker["objset"] = objset
    from ..render.rgb import texture_atlas

    _worker["atlas"] = texture_atlas(list(objset.objects.values()))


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
    """Compose, settle, render and write drop g; its fragment is written last.

    Two passes: the GT of every view first (its boxes say where the training crops are,
    which get more samples), then, with the GT scene gone, the RGB. Mitsuba traces every
    shape and BSDF it holds into each RGB kernel, so the caster's meshes would make a kernel
    of each drop's own instead of one that every drop shares."""
    from ..render.gtpass import frame_gt
    from ..render.raycast import RayCaster
    from ..render.rgb import build_scene
    from ..render.sampling import Sampling, render_view
    from ..scene.cameras import sample_cameras
    from ..scene.layout import compose_scene

    cfg, objset = _worker["config"], _worker["objset"]
    plan = RenderPlan(cfg["n"], cfg["per_drop"], cfg["images_per_scene"])
    scene_id, drop_in_scene = plan.scene_of(g)
    split_path = Path(cfg["split_path"])
    scene_dir = paths.scene_dir(split_path, scene_id)
    K, W, H = objset.K, objset.width, objset.height
    stages = {"physics": 0.0, "rgb": 0.0, "gt": 0.0, "write": 0.0}
    rng = np.random.default_rng([cfg["seed"], g])
    start = time.perf_counter()
    layout = compose_scene(cfg["recipe"], objset, rng, cfg["pool"], cfg["library"])
    cameras = sample_cameras(layout, objset, cfg["recipe"], cfg["radius"], K, W, H, plan.views(g), rng)
    stages["physics"] = time.perf_counter() - start
    frag = {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}, "coco_images": [], "coco_annotations": []}
    sampling = Sampling.of_recipe(cfg["recipe"]["render"])
    windows = []
    caster = RayCaster({**objset.objects, **layout.distractors}, cfg["variant"])
    for view, (R_w2c, t_w2c) in enumerate(cameras):
        im_id = plan.im_id(g, view)
        t0 = time.perf_counter()
        gt = frame_gt(caster, layout, R_w2c, t_w2c, K, W, H)
        _release_device_memory()
        t1 = time.perf_counter()
        windows.append(sampling.region(gt.infos, gt.masks_visib, (W, H)))
        depth_scale = depth_scale_for(float(gt.depth.max()))
        write_gt_images(scene_dir, im_id, gt.depth, depth_scale, gt.masks_full, gt.masks_visib)
        write_targets(split_path, scene_id, im_id, gt.targets, cfg["layout"], (W, H))
        key = str(im_id)
        frag["scene_gt"][key] = [{"cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist(), "obj_id": int(o)}
                                 for (R, t), o in zip(gt.poses, gt.obj_ids)]
        frag["scene_camera"][key] = {"cam_K": K.ravel().tolist(), "depth_scale": depth_scale,
                                     "cam_R_w2c": R_w2c.ravel().tolist(), "cam_t_w2c": t_w2c.tolist()}
        frag["scene_gt_info"][key] = gt.infos
        rgb_name = paths.rgb_path(scene_dir, im_id, cfg["rgb_format"]).relative_to(scene_dir).as_posix()
        image, anns = coco_entries(im_id, gt.obj_ids, gt.masks_visib, gt.infos, W, H, rgb_name, im_id * 1000)
        frag["coco_images"].append(image)
        frag["coco_annotations"] += anns
        stages["gt"] += t1 - t0
        stages["write"] += time.perf_counter() - t1
    del caster, gt
    gc.collect()
    scene = build_scene(layout, objset, cameras, K, W, H, cfg["recipe"], cfg["variant"], _worker.get("atlas"))
    for view, window in enumerate(windows):
        t0 = time.perf_counter()
        rgb = render_view(scene, view, sampling, int(np.random.default_rng([cfg["seed"], g, view]).integers(2**31)),
                          window)
        t1 = time.perf_counter()
        write_rgb(scene_dir, plan.im_id(g, view), rgb, cfg["rgb_format"])
        stages["rgb"] += t1 - t0
        stages["write"] += time.perf_counter() - t1
        if _worker.get("ticks") is not None:
            _worker["ticks"].add(1)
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



@dataclass
class RenderJob:
    """A checked render, not yet started: everything `run_render` needs, with the manifest
    of the settings that decide its bytes."""

    out: Path
    split: str
    plan: RenderPlan
    shard: tuple[int, int]
    fmt: str
    layout: str
    objset: object
    models: dict
    config: dict
    manifest: dict

    @property
    def split_path(self) -> Path:
        return self.out / self.split

    @property
    def scenes(self) -> range:
        """This shard's scene folders."""
        k, n = self.shard
        return range(k, self.plan.n_scenes, n)


def prepare_render(
    out: str | Path,
    objects: str = "demo",
    n: int = 25,
    seed: int = 0,
    recipe: str = "bop",
    spp: int | None = None,
    fmt: str = "bop",
    layout: str = "sogt",
    shard: tuple[int, int] = (0, 1),
    bop_root: str | None = None,
    obj_ids: list[int] | None = None,
    scale: float = 1.0,
    variant: str | None = None,
    rgb_format: str = "jpg",
    split: str = "train_pbr",
    recipe_overrides: dict | None = None,
    images_per_scene: int = IMAGES_PER_SCENE,
    distractor_gt: bool = False,
    denoise: bool | None = None,
    textures: str | None = None,
) -> RenderJob:
    """Check every setting and input of a render and resolve it into a RenderJob; writes
    nothing. objects: demo, lm, lmo, ycbv or a models folder; n images from `seed`; recipe: a
    preset of scenes/ or a .toml file, with `recipe_overrides` ({"render.spp": 16, ...});
    fmt: bop, wds or both; layout of the targets: sogt, sopose or both; shard (k, N): the scene
    folders f with f % N == k; distractor_gt: give the distractors GT too (the recipe's
    `objects.distractor_gt`); denoise: Open Image Denoise on the colour (None: the recipe's);
    textures: the room's material folder or "procedural" (None: the recipe's `room.textures`)."""
    from ..render.variant import choose_variant
    from ..scene.distractors import distractor_pool
    from ..scene.layout import distractors_have_gt, run_distractors
    from ..scene.recipe import load_recipe, recipe_path
    from ..scene.material_folder import material_library

    check_at_least(n=(n, 1), spp=(spp, 1), seed=(seed, 0), images_per_scene=(images_per_scene, 1))
    if fmt not in FORMATS:
        raise SogtError(f"unknown format '{fmt}' (choose from {', '.join(FORMATS)})")
    if layout not in paths.LAYOUTS:
        raise SogtError(f"unknown layout '{layout}' (choose from {', '.join(paths.LAYOUTS)})")
    if rgb_format not in paths.RGB_FORMATS:
        raise SogtError(f"--image-format is {' or '.join(paths.RGB_FORMATS)}, not '{rgb_format}'")
    if not paths.is_split_name(split):
        raise SogtError(f"--split '{split}' must be a plain folder name (train_pbr, test, ...), not a path")
    variant_name = choose_variant(variant)
    overrides = dict(recipe_overrides or {})
    if spp is not None:
        overrides["render.spp"] = int(spp)
    if distractor_gt:
        overrides["objects.distractor_gt"] = True
    if denoise is not None:
        overrides["render.denoise"] = bool(denoise)
    if textures is not None:
        overrides["room.textures"] = str(textures)
    rec = load_recipe(recipe, overrides)
    if rec["room"]["textures"] != "procedural":
        # A recipe's folder is relative to the recipe file, --textures to the working folder.
        base = Path.cwd() if "room.textures" in overrides else recipe_path(recipe).parent
        rec["room"]["textures"] = str((base / rec["room"]["textures"]).resolve())
    plan = RenderPlan(int(n), int(rec["cameras"]["per_scene"]), int(images_per_scene))
    plan.check()
    if plan.images_per_scene % plan.per_drop:
        warnings.warn(f"--images-per-scene {plan.images_per_scene} is not a multiple of the {plan.per_drop} views of a "
                      f"drop (cameras.per_scene): scene folders will hold {plan.drops_per_scene * plan.per_drop} images",
                      SogtWarning, stacklevel=2)
    library = None if rec["room"]["textures"] == "procedural" else material_library(rec["room"]["textures"])
    objset = load_object_set(objects, bop_root, obj_ids, scale)
    if objset.K is None:
        lm = PRESETS["lm"]
        objset.K, objset.width, objset.height = lm.K_array, lm.width, lm.height
    radius = rec["cameras"]["radius"]
    if radius == "preset":
        preset = PRESETS.get(objects)
        radius = preset.camera_radius_mm if preset else PRESETS["lm"].camera_radius_mm
    pool = distractor_pool() if rec["objects"]["distractors"][1] > 0 else None
    models = dict(objset.objects)
    if distractors_have_gt(rec):
        # Every drop of the run, not only this shard's, so all shards write the same models/.
        models.update(run_distractors(rec, objset, int(seed), range(plan.n_drops), pool))
    out = Path(out)
    config = {
        "n": plan.n, "per_drop": plan.per_drop, "images_per_scene": plan.images_per_scene, "seed": int(seed),
        "recipe": rec, "radius": tuple(radius), "split_path": str(out / split), "layout": layout,
        "rgb_format": rgb_format, "variant": variant, "variant_name": variant_name, "objects": objects,
        "bop_root": bop_root, "obj_ids": obj_ids, "scale": scale, "pool": pool, "library": library,
        "K": objset.K.tolist(), "width": objset.width, "height": objset.height,
    }
    settings = {
        "sogt_version": __version__, "n": plan.n, "seed": int(seed), "images_per_scene": plan.images_per_scene,
        "split": split, "format": fmt, "layout": layout, "image_format": rgb_format, "variant": variant_name,
        "objects": {"set": objects, "obj_ids": objset.obj_ids, "scale": float(scale),
                    "digest": {str(i): m.digest() for i, m in sorted(models.items())}},
        "camera": {"K": objset.K.ravel().tolist(), "width": objset.width, "height": objset.height,
                   "radius_mm": [float(r) for r in radius]},
        "distractor_pool": pool.digest if pool is not None else None,
        # The folder's content, not its path: shards on machines that mount it elsewhere agree.
        "textures": library.digest if library is not None else None,
        "recipe": {**rec, "room": {**rec["room"], "textures": "procedural" if library is None else "folder"}},
    }
    return RenderJob(out, split, plan, tuple(shard), fmt, layout, objset, models, config,
                     manifest.normalised(settings))


def run_render(out: str | Path, workers: int = 1, resume: bool = False, show_progress: bool = True,
               executor: str = "local", address: str | None = None, **settings) -> RenderReport:
    """Render into out/: `settings` are those of `prepare_render` (objects, n, seed, recipe,
    spp, fmt, layout, shard, ...), all checked before the first byte is written. workers:
    local processes; resume: continue a killed run with the same settings; executor 'local'
    or 'ray' (at `address`)."""
    check_at_least(workers=(workers, 1))
    if executor not in ("local", "ray"):
        raise SogtError(f"unknown executor '{executor}' (local or ray)")
    job = prepare_render(out, **settings)
    out = ensure_writable_dir(job.out)
    k, n_shards = job.shard
    with locks.hold(out / paths.render_lock(k, n_shards),
                    f"another `sogt render` (pid {{pid}}) is writing shard {k}/{n_shards} of {out}; "
                    f"wait for it to end, or stop it"):
        _refuse_overlapping_shards(out, job.shard)
        with locks.hold(out / paths.SHARED_LOCK, wait=True):
            _claim(job, resume)
            _write_shared(job)
        return _render(job, workers, executor, address, show_progress)


def _refuse_overlapping_shards(out: Path, shard: tuple[int, int]) -> None:
    """A live run of a shard k2/N2 that shares scene folders with k/N (k ≡ k2 mod gcd(N, N2))
    would write the same files."""
    k, n = shard
    for lock in out.glob(paths.render_lock_glob()):
        other = paths.parse_render_lock(lock.name)
        if other is None or other == (k, n) or (k - other[0]) % math.gcd(n, other[1]):
            continue
        pid = locks.holder(lock)
        if pid is not None:
            raise SogtError(f"shard {other[0]}/{other[1]} of another `sogt render` (pid {pid}) is writing {out}, "
                            f"and its scene folders overlap those of shard {k}/{n}")


def _claim(job: RenderJob, resume: bool) -> None:
    """Record the run's settings in OUT, or check them against those recorded there."""
    path = job.out / paths.RENDER_MANIFEST
    split_path = job.split_path
    if not path.exists() and split_path.is_dir() and any(paths.is_scene_name(p.name) for p in split_path.iterdir()):
        raise SogtError(f"{split_path} holds scene folders but {job.out} has no {paths.RENDER_MANIFEST} "
                        f"(an older sogt's render, or another tool's): render into a new --out")
    if not path.exists():
        others = sorted(p.name for p in job.out.iterdir() if not p.name.startswith(".sogt-"))
        if others:
            raise SogtError(f"{job.out} is not empty ({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}) "
                            f"and holds no sogt render: render into a new or empty --out")
    if create_json(path, job.manifest):
        return
    found = manifest.differences(records.RENDER_MANIFEST.read(path), job.manifest)
    if found:
        raise SogtError(f"{job.out} holds a render with other settings: {manifest.summary(found)}; "
                        f"use the same settings to continue it, or a new --out")
    if not resume:
        existing = [paths.scene_dir(split_path, s) for s in job.scenes if paths.scene_dir(split_path, s).exists()]
        if existing and len(existing) == len(job.scenes) and all(scene_complete(d) for d in existing):
            raise SogtError(f"{job.out} holds this render, complete: nothing to do (another render needs a new --out)")
        if existing:
            raise SogtError(f"{existing[0]} exists: pass --resume to continue that run, or a new --out")


def _write_shared(job: RenderJob) -> None:
    """The files every shard writes alike: models/, camera.json, wds/key_to_shard.json. Held
    under the shared lock, so that clearing their killed writes cannot touch a live one's."""
    out, plan = job.out, job.plan
    for folder in (out, out / paths.MODELS):
        if folder.is_dir():
            remove_stale_temporaries(folder)
    write_models(out / paths.MODELS, job.models)
    K = job.objset.K
    records.CAMERA.write(out / paths.CAMERA, {"cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1],
                                    "width": job.objset.width, "height": job.objset.height, "depth_scale": 0.1})
    if job.fmt in ("wds", "both"):
        wds = out / paths.WDS_DIR
        if wds.is_dir():
            remove_stale_temporaries(wds, paths.KEY_TO_SHARD)
        write_key_to_shard(wds / paths.KEY_TO_SHARD, range(plan.n_scenes), plan.keys)


def _render(job: RenderJob, workers: int, executor: str, address: str | None, show_progress: bool) -> RenderReport:
    plan = job.plan
    pool = job.config["pool"]
    library = job.config["library"]
    for source in (pool, library):  # after the checks, so that an error stays one line
        if source is not None and source.warning():
            warnings.warn(source.warning(), SogtWarning, stacklevel=3)
    report = RenderReport()
    names = {i: m.name for i, m in job.models.items()}
    finish = lambda s: _finish_scene(job, s, names)  # noqa: E731
    # One pass to count the work (and to finish the scenes whose drops are all in), then one
    # that hands the drops out lazily: a plan of millions of images never sits in memory.
    total, pending = 0, 0
    for s, drops in _unfinished(job, clear=True):
        pending += len(drops)
        total += sum(plan.views(g) for g in drops)
        if not drops:
            finish(s)
    # complete scene folders are not yielded at all, so count from the whole shard
    report.skipped_drops = sum(len(plan.drops(s)) for s in job.scenes) - pending
    last_of_scene: dict = {}

    def tasks():
        for s, drops in _unfinished(job):
            if drops:
                last_of_scene[drops[-1]] = s
                yield from drops

    bar = progress(total, "render", show_progress)
    ticks = SharedCount() if executor == "local" else None
    start = time.perf_counter()
    threads = 1 if workers > 1 else None
    try:
        if not total:
            results = []
        elif executor == "ray":
            results = ray_map(render_drop, tasks(), _init_worker, (job.config, 1), address, DROPS_PER_PROCESS)
        else:
            results = ordered_map(render_drop, tasks(), workers, _init_worker, (job.config, threads, ticks),
                                  (job.objset,), tasks_per_process=DROPS_PER_PROCESS)
        with follow(bar, ticks):
            for res in results:
                report.images += res["images"]
                for key, value in res["stages"].items():
                    report.stage_seconds[key] += value
                report.rss_mb.append((report.images, res["rss_mb"]))
                report.peak_rss_mb.append((report.images, res["peak_rss_mb"]))
                report.parent_rss_mb.append((report.images, current_rss_mb()))
                if ticks is None:
                    bar.update(res["images"])
                if res["drop"] in last_of_scene:
                    finish(last_of_scene.pop(res["drop"]))
    finally:
        bar.close()
    report.seconds = time.perf_counter() - start
    return report


def _unfinished(job: RenderJob, clear: bool = False):
    """(scene, [drops still to render]) of each incomplete scene folder of the shard, in
    order; clear: first remove what a killed run left in the folders."""
    for s in job.scenes:
        sdir = paths.scene_dir(job.split_path, s)
        drops = job.plan.drops(s)
        if clear:  # this shard's own files: its lock keeps every other writer out
            shard = job.out / paths.WDS_DIR / paths.shard_name(s)
            if shard.parent.is_dir():
                remove_stale_temporaries(shard.parent, shard.name)
        if sdir.is_dir():
            if clear:
                clear_killed_writes(sdir)
            if scene_complete(sdir):
                continue
            drops = [drops[0] + d for d in missing_drops(sdir, len(drops))]
        yield s, drops


def _finish_scene(job: RenderJob, scene: int, names: dict) -> None:
    """Merge a scene folder whose drops are all in, write its webdataset shard, and only then
    mark it complete; any kill before that leaves it to be finished again by --resume."""
    sdir = paths.scene_dir(job.split_path, scene)
    merge_scene(sdir, len(job.plan.drops(scene)), names)
    if job.fmt in ("wds", "both"):
        write_scene_shard(job.split_path, sdir, job.out / paths.WDS_DIR / paths.shard_name(scene), job.layout)
    retire_fragments(sdir)
