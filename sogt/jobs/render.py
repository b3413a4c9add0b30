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

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__, locks, manifest
from ..bop import paths, records
from ..bop.wds import write_key_to_shard, write_scene_shard, write_shards_info
from ..bop.writer import IMAGES_PER_SCENE, clear_killed_writes, merge_scene, missing_drops, retire_fragments, scene_complete, write_models
from ..catalog.lookup import load_object_set
from ..catalog.presets import PRESETS
from ..errors import SogtError, SogtWarning, check_at_least
from ..fileio import create_json, ensure_writable_dir, remove_stale_temporaries
from ..progress import follow, progress
from .drop import STAGES, DropConfig, DropResult, ObjectSource, current_rss_mb, init_worker, render_drop
from .plan import RenderPlan
from .pool import SharedCount, ordered_map, ray_map

# Each drop renders in a fresh process, as BlenderProc starts a fresh Blender per scene:
# a long-lived one kept 1-2 MB a drop, and now and then 30-50 MB more, that no flush or trim
# returned. Start-up costs about 0.4 s a drop (25 images).
DROPS_PER_PROCESS = 1


@dataclass
class RenderReport:
    images: int = 0
    skipped_drops: int = 0
    seconds: float = 0.0
    stage_seconds: dict = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    rss_mb: list = field(default_factory=list)  # (images so far, resident MB after the drop)
    peak_rss_mb: list = field(default_factory=list)  # (images so far, peak MB of the drop's process)
    # (images so far, resident MB of this process, which lives through the whole run)
    parent_rss_mb: list = field(default_factory=list)

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds if self.seconds else 0.0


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
    drop: DropConfig  # what each drop worker is given
    manifest: dict

    @property
    def split_path(self) -> Path:
        return self.out / self.split

    @property
    def scenes(self) -> range:
        """This shard's scene folders."""
        k, n = self.shard
        return range(k, self.plan.n_scenes, n)


@dataclass(frozen=True)
class RenderSettings:
    """A render's settings, as `sogt render` takes them. objects: demo, lm, lmo, ycbv or a
    models folder; n images from `seed`; recipe: a preset of scenes/ or a .toml file, with
    `recipe_overrides` ({"render.spp": 16, ...}); fmt: bop, wds or both; layout of the targets:
    sogt, sopose or both; shard (k, N): the scene folders f with f % N == k; distractor_gt:
    give the distractors GT too (the recipe's `objects.distractor_gt`); denoise: Open Image
    Denoise on the colour (None: the recipe's); textures: the room's material folder or
    "procedural" (None: the recipe's `room.textures`)."""

    objects: str = "demo"
    n: int = 25
    seed: int = 0
    recipe: str = "bop"
    spp: int | None = None
    fmt: str = paths.FORMAT_BOP
    layout: str = paths.LAYOUT_SOGT
    shard: tuple[int, int] = (0, 1)
    bop_root: str | None = None
    obj_ids: list[int] | None = None
    scale: float = 1.0
    variant: str | None = None
    rgb_format: str = "jpg"
    split: str = paths.DEFAULT_SPLIT
    recipe_overrides: dict | None = None
    images_per_scene: int = IMAGES_PER_SCENE
    distractor_gt: bool = False
    denoise: bool | None = None
    textures: str | None = None


def prepare_render(out: str | Path, settings: RenderSettings = RenderSettings()) -> RenderJob:
    """Check every setting and input of a render and resolve it into a RenderJob; writes
    nothing."""
    from ..render.variant import choose_variant, require_path_tracer
    from ..scene.distractors import distractor_pool
    from ..scene.layout import distractors_have_gt, run_distractors
    from ..scene.recipe import load_recipe, recipe_path
    from ..scene.material_folder import material_library

    cfg = settings
    check_at_least(n=(cfg.n, 1), spp=(cfg.spp, 1), seed=(cfg.seed, 0), images_per_scene=(cfg.images_per_scene, 1))
    if cfg.fmt not in paths.OUTPUT_FORMATS:
        raise SogtError(f"unknown format '{cfg.fmt}' (choose from {', '.join(paths.OUTPUT_FORMATS)})")
    if cfg.layout not in paths.LAYOUTS:
        raise SogtError(f"unknown layout '{cfg.layout}' (choose from {', '.join(paths.LAYOUTS)})")
    if cfg.rgb_format not in paths.RGB_FORMATS:
        raise SogtError(f"--image-format is {' or '.join(paths.RGB_FORMATS)}, not '{cfg.rgb_format}'")
    if not paths.is_split_name(cfg.split):
        raise SogtError(f"--split '{cfg.split}' must be a plain folder name (train_pbr, test, ...), not a path")
    variant_name = choose_variant(cfg.variant)
    require_path_tracer(variant_name)
    overrides = dict(cfg.recipe_overrides or {})
    if cfg.spp is not None:
        overrides["render.spp"] = int(cfg.spp)
    if cfg.distractor_gt:
        overrides["objects.distractor_gt"] = True
    if cfg.denoise is not None:
        overrides["render.denoise"] = bool(cfg.denoise)
    if cfg.textures is not None:
        overrides["room.textures"] = str(cfg.textures)
    rec = load_recipe(cfg.recipe, overrides)
    if rec["room"]["textures"] != "procedural":
        # A recipe's folder is relative to the recipe file, --textures to the working folder.
        base = Path.cwd() if "room.textures" in overrides else recipe_path(cfg.recipe).parent
        rec["room"]["textures"] = str((base / rec["room"]["textures"]).resolve())
    plan = RenderPlan(int(cfg.n), int(rec["cameras"]["per_scene"]), int(cfg.images_per_scene))
    plan.check()
    if plan.images_per_scene % plan.per_drop:
        warnings.warn(f"--images-per-scene {plan.images_per_scene} is not a multiple of the {plan.per_drop} views of a "
                      f"drop (cameras.per_scene): scene folders will hold {plan.drops_per_scene * plan.per_drop} images",
                      SogtWarning, stacklevel=2)
    library = None if rec["room"]["textures"] == "procedural" else material_library(rec["room"]["textures"])
    objset = load_object_set(cfg.objects, cfg.bop_root, cfg.obj_ids, cfg.scale)
    if objset.K is None:
        lm = PRESETS["lm"]
        objset.K, objset.width, objset.height = lm.K_array, lm.width, lm.height
    radius = rec["cameras"]["radius"]
    if radius == "preset":
        preset = PRESETS.get(cfg.objects)
        radius = preset.camera_radius_mm if preset else PRESETS["lm"].camera_radius_mm
    pool = distractor_pool() if rec["objects"]["distractors"][1] > 0 else None
    models = dict(objset.objects)
    if distractors_have_gt(rec):
        # Every drop of the run, not only this shard's, so all shards write the same models/.
        models.update(run_distractors(rec, objset, int(cfg.seed), range(plan.n_drops), pool))
    out = Path(out)
    drop = DropConfig(plan, int(cfg.seed), rec, tuple(radius), str(out / cfg.split), cfg.layout, cfg.rgb_format,
                      cfg.variant, variant_name, ObjectSource(cfg.objects, cfg.bop_root, cfg.obj_ids, cfg.scale),
                      objset.camera, pool, library)
    recorded = {
        "sogt_version": __version__, "n": plan.n, "seed": int(cfg.seed), "images_per_scene": plan.images_per_scene,
        "split": cfg.split, "format": cfg.fmt, "layout": cfg.layout, "image_format": cfg.rgb_format, "variant": variant_name,
        "objects": {"set": cfg.objects, "obj_ids": objset.obj_ids, "scale": float(cfg.scale),
                    "digest": {str(i): m.digest() for i, m in sorted(models.items())}},
        "camera": {"K": objset.K.ravel().tolist(), "width": objset.width, "height": objset.height,
                   "radius_mm": [float(r) for r in radius]},
        "distractor_pool": pool.digest if pool is not None else None,
        # The folder's content, not its path: shards on machines that mount it elsewhere agree.
        "textures": library.digest if library is not None else None,
        "recipe": {**rec, "room": {**rec["room"], "textures": "procedural" if library is None else "folder"}},
    }
    return RenderJob(out, cfg.split, plan, tuple(cfg.shard), cfg.fmt, cfg.layout, objset, models, drop,
                     manifest.normalised(recorded))


def run_render(out: str | Path, workers: int = 1, resume: bool = False, show_progress: bool = True,
               executor: str = "local", address: str | None = None, **settings) -> RenderReport:
    """Render into out/: `settings` are `RenderSettings` fields (objects, n, seed, recipe,
    spp, fmt, layout, shard, ...), all checked before the first byte is written. workers:
    local processes; resume: continue a killed run with the same settings; executor 'local'
    or 'ray' (at `address`)."""
    check_at_least(workers=(workers, 1))
    if executor not in ("local", "ray"):
        raise SogtError(f"unknown executor '{executor}' (local or ray)")
    job = prepare_render(out, RenderSettings(**settings))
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
    records.CAMERA.write(out / paths.CAMERA, records.camera_file(K, job.objset.width, job.objset.height, 0.1))
    if paths.has_shards(job.fmt):
        wds = out / paths.WDS_DIR
        if wds.is_dir():
            remove_stale_temporaries(wds, paths.KEY_TO_SHARD)
            remove_stale_temporaries(wds, paths.SHARDS_INFO)
        write_key_to_shard(wds / paths.KEY_TO_SHARD, range(plan.n_scenes), plan.keys)
        write_shards_info(wds, job.split_path.name, job.layout)


def _render(job: RenderJob, workers: int, executor: str, address: str | None, show_progress: bool) -> RenderReport:
    plan = job.plan
    for source in (job.drop.pool, job.drop.library):  # after the checks, so that an error stays one line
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
    # Workers beyond the drops would idle while the busy ones ran on one thread each.
    workers = max(1, min(workers, pending))
    threads = 1 if workers > 1 else None
    try:
        if not total:
            results = []
        elif executor == "ray":
            results = ray_map(render_drop, tasks(), init_worker, (job.drop, 1), address, DROPS_PER_PROCESS)
        else:
            results = ordered_map(render_drop, tasks(), workers, init_worker, (job.drop, threads, ticks),
                                  (job.objset,), tasks_per_process=DROPS_PER_PROCESS)
        with follow(bar, ticks):
            for res in results:
                _add(report, res)
                if ticks is None:
                    bar.update(res.images)
                if res.drop in last_of_scene:
                    finish(last_of_scene.pop(res.drop))
    finally:
        bar.close()
    report.seconds = time.perf_counter() - start
    return report


def _add(report: RenderReport, res: DropResult) -> None:
    """Count a finished drop into the run's report."""
    report.images += res.images
    for key, value in res.stages.items():
        report.stage_seconds[key] += value
    report.rss_mb.append((report.images, res.rss_mb))
    report.peak_rss_mb.append((report.images, res.peak_rss_mb))
    report.parent_rss_mb.append((report.images, current_rss_mb()))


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
    if paths.has_shards(job.fmt):
        write_scene_shard(job.split_path, sdir, job.out / paths.WDS_DIR / paths.shard_name(scene), job.layout)
    retire_fragments(sdir)
