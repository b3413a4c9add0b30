"""`sogt targets`: exact P0/Q0 targets for any BOP scene-wise dataset with GT poses.

P0 comes from casting each object alone (GDR-Net's xyz_crop convention). The visible pixels
come from the dataset's own mask_visib files, since BOP's PBR scenes hold distractors that
have no GT; without masks, the first hit among the GT instances is used instead.

Every input is checked before the first target is written (the scenes' JSON, the models,
every mask the run will read), and a pose that contradicts the dataset's masks never passes
silently: it is an error in SPLIT/targets_report.json and on stderr, and no target is kept
for it. The report is rewritten as the run goes, so `--resume` keeps what earlier runs found.
"""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import locks, manifest
from ..bop import paths, records
from ..bop.scenewise import Frame, SceneReader, image_size, scene_dirs, mask_size, read_mask, split_dir
from ..bop.targets_out import remove_targets, write_targets
from ..bop.wds import shards_owner, write_scene_shard, write_shards_index, write_shards_info
from ..catalog.objectset import available_obj_ids, load_models_dir, models_listing
from ..errors import SogtError, check_at_least
from ..fileio import ensure_writable_dir, remove_stale_temporaries
from ..gt.frame import frame_gt
from ..gt.targets import mask_iou
from ..progress import progress
from ..schema import plain
from .pool import EarlyPool, targets_pool

# Below this IoU between the cast silhouette and the dataset's mask, poses, models or units
# are suspect (edge pixels alone cost a few percent on small objects).
SILHOUETTE_IOU_MIN = 0.9
# Wrong poses, models or units are systematic, so checking every 10th image finds them while
# sparing 90% of the full-mask PNG decodes (a fifth of the time per image).
SILHOUETTE_EVERY = 10
# How often the report is rewritten during a run (and after its first image): images done
# since the last rewrite are done again after a kill.
REPORT_EVERY_S = 30.0
ENTRY_KINDS = ("errors", "low_iou", "no_pixels")


def frame_targets(caster, frame, obj_ids, width, height, visib_masks=None, full_masks=None):
    """Targets of every selected instance of one frame, as (Instance, InstanceTargets or None)
    pairs in gt order; None where the instance casts no pixel in the image.

    caster: a RayCaster over the objects; frame: a bop.scenewise.Frame; obj_ids: the objects
    to produce targets for (None: all). visib_masks / full_masks: gt_id -> (H, W) bool from the
    dataset, or None (then visibility is the first hit among the GT instances).
    """
    known = set(caster.obj_ids)
    wanted = [k for k, ins in enumerate(frame.instances)
              if ins.obj_id in known and (obj_ids is None or ins.obj_id in obj_ids)]
    # Without masks every GT instance can occlude, so all of them are cast.
    cast = wanted if visib_masks is not None else [k for k, ins in enumerate(frame.instances) if ins.obj_id in known]
    if not wanted:
        return []
    instances = [frame.instances[k] for k in cast]
    hits = caster.cast_frame(frame.K, [(i.R, i.t) for i in instances], [i.obj_id for i in instances], width, height,
                             with_q0=True)
    slots = [cast.index(k) for k in wanted]
    chosen = [frame.instances[k] for k in wanted]
    gt = frame_gt(hits, slots, [i.gt_id for i in chosen], [i.obj_id for i in chosen], width, height, visib_masks)
    for ins, tg in zip(chosen, gt.targets):
        if tg is not None and full_masks is not None and ins.gt_id in full_masks:
            tg.iou = mask_iou(full_masks[ins.gt_id], tg)
    return list(zip(chosen, gt.targets))


# How an error that is a file's, not a pose's, begins (`file_errors`).
UNREADABLE = "unreadable: "


def file_errors(errors: list) -> list:
    """The report's error entries of images with a mask that cannot be read (the others are
    poses that contradict the masks)."""
    return [e for e in errors if e["problem"].startswith(UNREADABLE)]


def judge(instance, target, visib_mask) -> str | None:
    """Why a target must not be kept (the pose contradicts the dataset's visible mask), or None.

    target: InstanceTargets or None (no pixel cast in the image); visib_mask: the dataset's
    (H, W) mask, or None when visibility comes from the first hit.
    """
    seen = int(np.count_nonzero(visib_mask)) if visib_mask is not None else 0
    if not seen:
        return None
    if target is None:
        return f"the pose casts no pixel in the image, but mask_visib has {seen} (behind the camera or out of view?)"
    if not target.mask_visib.any():
        return f"the pose's silhouette misses all {seen} pixels of mask_visib"
    return None


@dataclass
class TargetsReport:
    """What a run (with what earlier runs of --resume found) produced and found.

    errors, low_iou, no_pixels: entries {"scene_id", "im_id", "gt_id", "obj_id", ...}; errors
    carry "problem", low_iou "iou". `settings` decide the targets' bytes.
    """

    settings: dict = field(default_factory=dict)
    images: int = 0
    skipped: int = 0
    instances: int = 0
    seconds: float = 0.0
    first_image_s: float = 0.0  # start-up: processes, Mitsuba, models, the first frame
    visibility: str = ""
    silhouettes_checked: int = 0
    errors: list = field(default_factory=list)
    low_iou: list = field(default_factory=list)
    no_pixels: list = field(default_factory=list)
    done: set = field(default_factory=set)  # (scene_id, im_id) whose outcome the report holds
    # This run's shards, not kept in the report's file (shards are copies of the folders).
    shards_written: int = 0
    shards_removed: int = 0  # of scenes whose targets the run redid, written again by --format wds
    shard_errors: list = field(default_factory=list)

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds if self.seconds > 0 else 0.0

    @property
    def steady_images_per_s(self) -> float:
        """Rate after the first image, i.e. without the start-up."""
        rest = self.seconds - self.first_image_s
        return (self.images - 1) / rest if self.images > 1 and rest > 0 else self.images_per_s

    def as_dict(self) -> dict:
        return {
            "settings": self.settings, "images": self.images, "skipped_done": self.skipped,
            "instances": self.instances, "seconds": round(self.seconds, 3),
            "images_per_s": round(self.images_per_s, 3), "first_image_s": round(self.first_image_s, 3),
            "steady_images_per_s": round(self.steady_images_per_s, 3),
            "visibility": self.visibility, "silhouette_iou_min": SILHOUETTE_IOU_MIN,
            "silhouettes_checked": self.silhouettes_checked,
            **{kind: sorted(getattr(self, kind), key=_entry_order) for kind in ENTRY_KINDS},
            "done": {str(s): sorted(i for t, i in self.done if t == s) for s in sorted({t for t, _ in self.done})},
        }


def _entry_order(e: dict) -> tuple:
    return e["scene_id"], e["im_id"], e["gt_id"]


@dataclass(frozen=True)
class TargetTask:
    """One image's work for a worker: the frame itself (camera and GT instances, read and
    checked by the parent), so that no worker reads a scene's JSON again."""

    split_path: Path
    scene_dir: Path
    frame: Frame
    obj_ids: frozenset | None  # the objects to make targets for (None: all)
    layout: str
    image_wh: tuple[int, int]
    dtype: str
    mask_kinds: tuple[str, ...]  # the dataset's masks to read: () (first hit), mask_visib, and mask to check silhouettes


@dataclass
class TargetResult:
    """What a worker made of one image: targets written, silhouettes checked, and entries
    for the report (ENTRY_KINDS)."""

    scene_id: int
    im_id: int
    written: int = 0
    checked: int = 0
    errors: list = field(default_factory=list)
    low_iou: list = field(default_factory=list)
    no_pixels: list = field(default_factory=list)


# Worker state: one caster per process, built once.
_worker: dict = {}


def _init_worker(objects: dict, variant: str | None) -> None:
    from ..render.raycast import RayCaster

    _worker["caster"] = RayCaster(objects, variant)


def _process(task: TargetTask) -> TargetResult:
    frame, im_id = task.frame, task.frame.im_id
    known = set(_worker["caster"].obj_ids)
    sel = [i for i in frame.instances if i.obj_id in known and (task.obj_ids is None or i.obj_id in task.obj_ids)]
    result = TargetResult(frame.scene_id, im_id)
    masks = {kind: {} for kind in task.mask_kinds}
    for kind, ins in ((kind, ins) for kind in task.mask_kinds for ins in sel):
        path = paths.mask_path(task.scene_dir, im_id, ins.gt_id, kind)
        try:
            masks[kind][ins.gt_id] = read_mask(path, task.image_wh)
        except SogtError as exc:
            # A mask whose header read well but whose data is broken: no instance of the image
            # gets a target (their earlier ones stay), the run goes on, --resume redoes it.
            result.errors = [{"scene_id": frame.scene_id, "im_id": im_id, "gt_id": i.gt_id, "obj_id": i.obj_id,
                              "problem": UNREADABLE + (str(exc) if i is ins else f"another mask of its image, {path.name}")}
                             for i in sel]
            return result
    visib, full = masks.get(paths.MASK_VISIB), masks.get(paths.MASK_FULL)
    keep = []
    for ins, tg in frame_targets(_worker["caster"], frame, task.obj_ids, *task.image_wh, visib, full):
        ids = {"scene_id": frame.scene_id, "im_id": im_id, "gt_id": ins.gt_id, "obj_id": ins.obj_id}
        problem = judge(ins, tg, visib[ins.gt_id] if visib is not None else None)
        if tg is not None and tg.iou is not None:
            result.checked += 1
            if tg.iou < SILHOUETTE_IOU_MIN:
                result.low_iou.append({**ids, "iou": round(float(tg.iou), 4)})
        if problem:
            result.errors.append({**ids, "problem": problem})
        elif tg is None:
            result.no_pixels.append(ids)
        else:
            keep.append(tg)
            continue
        # No target for it: an earlier run's file would be stale.
        remove_targets(task.split_path, frame.scene_id, im_id, ins.gt_id, task.layout)
    write_targets(task.split_path, frame.scene_id, im_id, keep, task.layout, task.image_wh, task.dtype)
    result.written = len(keep)
    return result


def _check_masks(tasks: list[TargetTask], image_wh, workers: int, show_progress: bool) -> None:
    """Every mask the tasks will read exists and has the images' size (headers only)."""
    import os

    needed = []
    listing: dict = {}
    for task in tasks:
        for kind in task.mask_kinds:
            folder = os.path.join(task.scene_dir, kind)
            if folder not in listing:
                listing[folder] = set(os.listdir(folder)) if os.path.isdir(folder) else set()
            names = listing[folder]
            for ins in task.frame.instances:
                if task.obj_ids is None or ins.obj_id in task.obj_ids:
                    name = paths.mask_name(task.frame.im_id, ins.gt_id)
                    if name not in names:
                        raise SogtError(f"missing mask {os.path.join(folder, name)}")
                    needed.append(os.path.join(folder, name))
    if not needed:
        return
    bar = progress(len(needed), "checking masks", show_progress and len(needed) > 20000, unit="mask")
    # Threads pay off where the headers come from disk (large splits); a few thousand in the
    # page cache read faster in this thread, without the GIL's hand-overs.
    many = len(needed) > 20000
    with ThreadPoolExecutor(max(4, 2 * workers)) if many else contextlib.nullcontext() as pool:
        sizes = pool.map(mask_size, needed, chunksize=256) if many else map(mask_size, needed)
        try:
            for path, size in zip(needed, sizes):
                if size != tuple(image_wh):
                    raise SogtError(f"mask {path} is {size[0]}x{size[1]}, "
                                    f"the images are {image_wh[0]}x{image_wh[1]}")
                bar.update(1)
        finally:
            bar.close()


def _previous_report(path: Path, settings: dict) -> tuple[dict, set]:
    """The entries of an earlier run's report, keyed by (scene_id, im_id), and the images it
    holds the outcome of, if its settings are this run's; SogtError if they are not."""
    recorded = records.TARGETS_REPORT.read(path)
    if "layout" not in recorded.settings:  # reports before 2026-12-24 did not record it
        settings = {k: v for k, v in settings.items() if k != "layout"}
    found = manifest.differences(recorded.settings, settings)
    if found:
        raise SogtError(f"{path.parent} holds targets made with other settings: {manifest.summary(found)}; "
                        f"run without --resume to redo them all")
    entries: dict = {}
    for kind in ENTRY_KINDS:
        for e in getattr(recorded, kind):
            e = {k: v for k, v in plain(e).items() if v is not None}
            entries.setdefault((e["scene_id"], e["im_id"]), {k: [] for k in ENTRY_KINDS})[kind].append(e)
    return entries, {(s, i) for s, ims in recorded.done.items() for i in ims}


@dataclass(frozen=True)
class TargetsSettings:
    """What a `sogt targets` run makes. layout: 'sogt' (EXR per instance in SCENE/targets/),
    'sopose' (xyz_crop/ and Q0/ pickles) or 'both'; resume: skip images whose outputs all
    exist (or that an earlier run found to have none), keeping the earlier report's entries
    for them; models_dir: default DATASET/models; silhouette_every: compare the cast
    silhouettes with the dataset's `mask` files on every N-th image of each scene (1: every
    image, 0: never); fmt: BOP folders alone ('bop'), or with DATASET/wds/'s webdataset shards
    of the split made from them ('wds', 'both'), as `sogt render --format` writes."""

    obj_ids: list[int] | None = None
    layout: str = paths.LAYOUT_SOGT
    resume: bool = False
    models_dir: str | Path | None = None
    scale: float = 1.0
    variant: str | None = None
    dtype: str = "float32"
    max_images: int | None = None
    silhouette_every: int = SILHOUETTE_EVERY
    fmt: str = paths.FORMAT_BOP


def run_targets(dataset_dir: str | Path, split: str = paths.DEFAULT_SPLIT, workers: int = 1, show_progress: bool = True,
                pool: EarlyPool | None = None, **settings) -> TargetsReport:
    """Compute and write P0/Q0 targets for a split; returns a TargetsReport. settings:
    `TargetsSettings` fields. pool: `jobs.pool.targets_pool(workers, variant)` started
    earlier (the CLI starts it before it imports this module), else one is started here.
    """
    from ..render.variant import choose_variant
    from ..bop.targets_exr import FLOAT_TYPES

    cfg = TargetsSettings(**settings)
    if cfg.silhouette_every < 0:
        raise SogtError(f"--silhouette-every must be at least 0, not {cfg.silhouette_every}")
    check_at_least(workers=(workers, 1), max_images=(cfg.max_images, 1))
    if cfg.layout not in paths.LAYOUTS:
        raise SogtError(f"unknown layout '{cfg.layout}' (choose from {', '.join(paths.LAYOUTS)})")
    if cfg.fmt not in paths.OUTPUT_FORMATS:
        raise SogtError(f"unknown format '{cfg.fmt}' (choose from {', '.join(paths.OUTPUT_FORMATS)})")
    if cfg.dtype not in FLOAT_TYPES:
        raise SogtError(f"unknown --dtype '{cfg.dtype}' (choose from {', '.join(FLOAT_TYPES)})")
    choose_variant(cfg.variant)
    # The workers start now (or started with the CLI) and boot while the split is read and
    # checked here; they get the models as soon as those are checked.
    with pool or targets_pool(workers, cfg.variant) as pool:
        plan = _plan(Path(dataset_dir), split, cfg, workers, show_progress,
                     lambda objects: pool.start(_init_worker, (objects, cfg.variant)))
        return _run(plan, split, show_progress, pool)


@dataclass
class TargetsPlan:
    """A checked `sogt targets` run, not yet started."""

    split_path: Path
    scenes: dict
    objects: dict
    layout: str
    tasks: list
    report: TargetsReport
    wds: Path | None = None  # DATASET/wds/ when it holds (or is to hold) this split's shards
    write_shards: bool = False  # --format wds
    max_images: int | None = None


def _plan(dataset_dir: Path, split: str, cfg: TargetsSettings, workers: int, show_progress: bool,
          models_checked) -> TargetsPlan:
    """Read and check everything the run will use (scenes' JSON, models, masks, an earlier
    report): bad input fails here, before anything is written. models_checked(objects) runs
    as soon as the models are (the workers can build their casters meanwhile)."""
    split_path = split_dir(dataset_dir, split)
    listed = scene_dirs(split_path)
    if not listed:
        raise SogtError(f"split {split_path} holds no scene folders with {paths.SCENE_GT}")
    models_dir = Path(cfg.models_dir) if cfg.models_dir else dataset_dir / paths.MODELS
    wanted = None if cfg.obj_ids is None else frozenset(int(i) for i in cfg.obj_ids)
    layout, scale, dtype, max_images, silhouette_every = cfg.layout, cfg.scale, cfg.dtype, cfg.max_images, cfg.silhouette_every
    scenes = {str(p): SceneReader(p) for p in listed}
    used = set().union(*(s.obj_ids for s in scenes.values()))
    available = set(available_obj_ids(models_dir))
    if wanted is not None:
        unknown = sorted(wanted - available)
        if unknown:
            raise SogtError(f"unknown obj_id {', '.join(map(str, unknown))} (models in {models_dir}: "
                            f"{', '.join(map(str, sorted(available)))})")
    missing = sorted((used if wanted is None else used & wanted) - available)
    if missing:
        raise SogtError(f"scene_gt references obj_id {', '.join(map(str, missing))}, which "
                        f"{models_listing(models_dir)} does not list")
    with_masks = [s for s in scenes.values() if s.has_masks(paths.MASK_VISIB)]
    if with_masks and len(with_masks) < len(scenes):
        lacking = next(s for s in scenes.values() if not s.has_masks(paths.MASK_VISIB))
        raise SogtError(f"scene {lacking.path} has no {paths.MASK_VISIB}/ but {len(with_masks)} other scenes have one "
                        f"(an unfinished download or extraction?): visibility would come from the masks in some "
                        f"scenes and from the first hit among the GT instances in others; complete it, or move it out")
    use_masks = bool(with_masks)
    # Without masks all GT objects occlude, so all their models are needed.
    model_ids = sorted(used & available) if not use_masks or wanted is None else sorted(used & wanted)
    if not model_ids:
        raise SogtError("no instance of the selected objects in this split")
    # Checking the models here (units, corrupt files) keeps errors out of the workers.
    objects = load_models_dir(models_dir, model_ids, scale).objects
    models_checked(objects)
    image_wh = image_size(dataset_dir, next(iter(scenes.values())))
    visibility = "mask_visib files" if use_masks else "first hit among the GT instances (the split has no mask_visib)"
    settings = manifest.normalised({
        "layout": layout, "scale": float(scale), "visibility": paths.MASK_VISIB if use_masks else "first_hit",
        "models": {str(i): objects[i].digest() for i in model_ids},
        **({"exr_dtype": dtype} if paths.has_exr(layout) else {}),
    })
    report_path = split_path / paths.TARGETS_REPORT
    earlier, earlier_done = ({}, set())
    if cfg.resume and report_path.exists():
        earlier, earlier_done = _previous_report(report_path, settings)

    report = TargetsReport(settings=settings, visibility=visibility)
    tasks, processed = [], set()
    for scene in scenes.values():
        for index, im_id in enumerate(scene.im_ids):
            if max_images is not None and len(tasks) + report.skipped >= max_images:
                break
            key = (scene.scene_id, im_id)
            # Done only if the report holds its outcome too: a kill between an image's files
            # and the next rewrite of the report has it done again.
            if key in earlier_done and _done(split_path, scene, im_id, layout, wanted, earlier.get(key)):
                report.skipped += 1
                continue
            check = silhouette_every > 0 and index % silhouette_every == 0 and scene.has_masks(paths.MASK_FULL)
            kinds = ((paths.MASK_VISIB, paths.MASK_FULL) if check else (paths.MASK_VISIB,)) if use_masks else ()
            tasks.append(TargetTask(split_path, scene.path, scene.frame(im_id), wanted, layout, image_wh, dtype, kinds))
            processed.add(key)
    # What earlier runs found for every image this run does not redo stays in the report.
    for key, kinds in earlier.items():
        if key not in processed:
            for kind, entries in kinds.items():
                getattr(report, kind).extend(entries)
    report.done = earlier_done - processed
    _check_masks(tasks, image_wh, workers, show_progress)
    wds = dataset_dir / paths.WDS_DIR
    owner = _shards_of_split(dataset_dir, split, list(scenes.values()), paths.has_shards(cfg.fmt))
    if paths.has_shards(cfg.fmt):
        _check_shard_sources(list(scenes.values()))
        ensure_writable_dir(wds)
    ensure_writable_dir(split_path)
    return TargetsPlan(split_path, scenes, objects, layout, tasks, report, wds if owner else None,
                       paths.has_shards(cfg.fmt), max_images)


def _shards_of_split(dataset_dir: Path, split: str, scenes: list[SceneReader], writing: bool) -> bool:
    """Whether DATASET/wds/ holds (or, `writing`, is to hold) this split's shards; SogtError
    when `writing` and it holds another split's: one wds/ holds one split's shards."""
    wds = dataset_dir / paths.WDS_DIR
    try:
        owner, _ = shards_owner(dataset_dir)
    except SogtError as exc:
        if not writing:  # leave them alone: this run writes none
            return False
        raise SogtError(f"{exc}; remove it (shards are copies of the folders: `--format wds` writes them again)") from None
    if owner is not None and owner != split:
        if writing:
            raise SogtError(f"{wds} holds the shards of split '{owner}' ({paths.SHARDS_INFO} or the render's "
                            f"manifest says so), not of '{split}'; move it away to write these")
        return False
    present = sorted(wds.glob(paths.SHARD_GLOB)) if wds.is_dir() else []
    index = wds / paths.KEY_TO_SHARD
    if owner is None and (present or index.is_file()):  # shards that name no split: judged by their names
        ours = {paths.shard_name(s.scene_id) for s in scenes}
        stray = next((p.name for p in present if p.name not in ours), None)
        keys = {paths.image_key(s.scene_id, i) for s in scenes for i in s.im_ids}
        other = next((k for k in records.KEY_TO_SHARD.read(index) if k not in keys), None) if index.is_file() else None
        if stray or other:
            if not writing:
                return False
            what = f"{stray}, of no scene of the split" if stray else f"{index.name} lists image {other}, which the split lacks"
            raise SogtError(f"{wds} holds shards that are not split '{split}''s ({what}): move it away, or the "
                            f"shards of the scenes no longer here, to write these")
    return writing or owner == split or bool(present)


def _check_shard_sources(scenes: list[SceneReader]) -> None:
    """SogtError unless every image has what its shard holds: colour, depth, gt_info and
    both masks, all of them named in their folders."""
    import os

    for scene in scenes:
        if scene.scene_gt_info is None:
            raise SogtError(f"{scene.path} has no {paths.SCENE_GT_INFO}, which its shard holds")
        if scene.gt_info_problem:
            raise SogtError(scene.gt_info_problem)
        listing = {}
        for folder in (*paths.RGB_DIRS, paths.DEPTH_DIR, *paths.MASK_KINDS):
            listing[folder] = set(os.listdir(scene.path / folder)) if (scene.path / folder).is_dir() else set()
        for folder in (paths.DEPTH_DIR, *paths.MASK_KINDS):
            if scene.im_ids and not listing[folder]:
                raise SogtError(f"{scene.path} has no {folder}/ (the shards hold every image's depth and both masks)")
        for im_id in scene.im_ids:
            names = [f"{im_id:06d}.{fmt}" for fmt in paths.RGB_FORMATS]
            if not any(n in listing[d] for d in paths.RGB_DIRS for n in names):
                raise SogtError(f"no RGB image for image {im_id} in {scene.path / paths.RGB_DIRS[0]} (its shard holds one)")
            needed = [(paths.DEPTH_DIR, paths.depth_path(scene.path, im_id).name)]
            needed += [(kind, paths.mask_name(im_id, g)) for kind in paths.MASK_KINDS for g in range(scene.n_instances(im_id))]
            for folder, name in needed:
                if name not in listing[folder]:
                    raise SogtError(f"missing {scene.path / folder / name}: the shards hold every image's depth "
                                    f"and both masks")


def _run(plan: TargetsPlan, split: str, show_progress: bool, pool: EarlyPool) -> TargetsReport:
    split_path, report = plan.split_path, plan.report
    report_path = split_path / paths.TARGETS_REPORT
    with contextlib.ExitStack() as held:
        held.enter_context(locks.hold(split_path / paths.TARGETS_LOCK, f"another `sogt targets` (pid {{pid}}) is "
                                      f"writing targets in {split_path}; wait for it to end"))
        if plan.wds is not None:  # wds/ is the dataset's, shared by its splits' runs
            plan.wds.mkdir(exist_ok=True)
            held.enter_context(locks.hold(plan.wds / paths.SHARDS_LOCK, f"another sogt run (pid {{pid}}) is writing "
                                          f"the shards in {plan.wds}; wait for it to end"))
            # Checked again now that no other run can change it.
            if _shards_of_split(split_path.parent, split, list(plan.scenes.values()), plan.write_shards):
                report.shards_removed = _remove_stale_shards(plan)
        for scene in plan.scenes.values():
            for out_dir in paths.target_dirs(split_path, scene.scene_id, plan.layout):
                ensure_writable_dir(out_dir)
                remove_stale_temporaries(out_dir)
        start = last_write = time.perf_counter()
        bar = progress(len(plan.tasks), f"targets {split}", show_progress)
        try:
            for res in pool.map(_process, plan.tasks, chunksize=8):
                _collect(report, res, start)
                bar.update(1)
                if report.images == 1 or time.perf_counter() - last_write > REPORT_EVERY_S:
                    report.seconds = time.perf_counter() - start
                    records.TARGETS_REPORT.write(report_path, report.as_dict())
                    last_write = time.perf_counter()
        finally:
            bar.close()
        report.seconds = time.perf_counter() - start
        records.TARGETS_REPORT.write(report_path, report.as_dict())
        if plan.write_shards:
            _write_shards(plan, split, show_progress, pool)
    return report


def _write_shard(task: tuple) -> str | None:
    """A scene's shard (`write_scene_shard`'s arguments); why it could not be written, or None."""
    try:
        write_scene_shard(*task)
    except SogtError as exc:
        return f"the shard of scene {task[1].name} was not written: {exc}"
    return None


def _remove_stale_shards(plan: TargetsPlan) -> int:
    """Remove the shards whose targets this run changes, before it does: those of the scenes
    it does images of, when their targets' layout shares a kind with the run's (all of the
    split's when --format wds writes another layout than theirs). A kill or a --format bop run
    then leaves them missing, never stale; `--format wds` writes missing shards. The index
    then lists the shards that remain (none left: no index, no shards.json). Returns how many
    were removed."""
    _, recorded = shards_owner(plan.split_path.parent)
    theirs = recorded or paths.BOTH
    shares = (paths.has_exr(theirs) and paths.has_exr(plan.layout)) or (paths.has_pickles(theirs) and paths.has_pickles(plan.layout))
    scenes = sorted(plan.scenes.values(), key=lambda s: s.scene_id)
    if plan.write_shards and recorded not in (None, plan.layout):
        doomed = [s.scene_id for s in scenes]
    else:
        doomed = sorted({task.frame.scene_id for task in plan.tasks}) if shares else []
    removed = 0
    for scene_id in doomed:
        shard = plan.wds / paths.shard_name(scene_id)
        if shard.is_file():
            shard.unlink()
            removed += 1
    if removed and not write_shards_index(plan.wds, scenes):
        for name in (paths.KEY_TO_SHARD, paths.SHARDS_INFO):
            with contextlib.suppress(FileNotFoundError):
                (plan.wds / name).unlink()
    return removed


def _write_shards(plan: TargetsPlan, split: str, show_progress: bool, pool: EarlyPool) -> None:
    """The missing shards of the split's scenes, from their folders as they now are (with
    --max-images, those of the scenes it did images of), then shards.json and key_to_shard.json
    for the scenes with a shard."""
    wds = plan.wds
    for name in (paths.KEY_TO_SHARD, paths.SHARDS_INFO, paths.SHARD_GLOB):
        remove_stale_temporaries(wds, name)
    write_shards_info(wds, split, plan.layout)
    touched = {task.frame.scene_id for task in plan.tasks}
    scenes = sorted(plan.scenes.values(), key=lambda s: s.scene_id)
    todo = [(plan.split_path, s.path, wds / paths.shard_name(s.scene_id), plan.layout) for s in scenes
            if not (wds / paths.shard_name(s.scene_id)).is_file() and (plan.max_images is None or s.scene_id in touched)]
    bar = progress(len(todo), f"shards {split}", show_progress and bool(todo), unit="shard")
    try:
        for problem in pool.map(_write_shard, todo, chunksize=1):
            if problem:
                plan.report.shard_errors.append(problem)
            else:
                plan.report.shards_written += 1
            bar.update(1)
    finally:
        bar.close()
    write_shards_index(wds, scenes)


def _done(split_path, scene, im_id, layout, wanted, earlier: dict | None) -> bool:
    """Whether an image needs no work: each selected instance has all its target files, or an
    earlier run found it has no pixel in the image. Images with errors are done again."""
    if (earlier or {}).get("errors"):
        return False
    settled = {e["gt_id"] for e in (earlier or {}).get("no_pixels", [])}
    for ins in scene.frame(im_id).instances:
        if (wanted is None or ins.obj_id in wanted) and ins.gt_id not in settled:
            if not all(p.exists() for p in paths.target_paths(split_path, scene.scene_id, im_id, ins.gt_id, layout)):
                return False
    return True


def _collect(report: TargetsReport, res: TargetResult, start: float) -> None:
    if report.images == 0:
        report.first_image_s = time.perf_counter() - start
    report.images += 1
    report.done.add((res.scene_id, res.im_id))
    report.instances += res.written
    report.silhouettes_checked += res.checked
    for kind in ENTRY_KINDS:
        getattr(report, kind).extend(getattr(res, kind))
