"""`sogt targets`: exact P0/Q0 targets for any BOP scene-wise dataset with GT poses.

P0 comes from casting each object alone (GDR-Net's xyz_crop convention). The visible pixels
come from the dataset's own mask_visib files, since BOP's PBR scenes hold distractors that
have no GT; without masks, the first hit among the GT instances is used instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path


from ..bop.scenewise import SceneReader, image_size, list_scene_dirs, split_dir
from ..bop.targets_out import LAYOUTS, target_paths, write_targets
from ..catalog.objectset import available_obj_ids, load_models_dir
from ..errors import SogtError, check_at_least
from ..fileio import ensure_writable_dir, remove_stale_temporaries, write_json
from ..gt import first_hit
from ..gt.targets import instance_targets, mask_iou
from ..progress import progress
from .pool import ordered_map

# Below this IoU between the cast silhouette and the dataset's mask, poses, models or units
# are suspect (edge pixels alone cost a few percent on small objects).
SILHOUETTE_IOU_MIN = 0.9
# Wrong poses, models or units are systematic, so checking every 10th image finds them while
# sparing 90% of the full-mask PNG decodes (a fifth of the time per image).
SILHOUETTE_EVERY = 10


def frame_targets(caster, frame, obj_ids, width, height, visib_masks=None, full_masks=None):
    """Targets of every selected instance of one frame.

    caster: a RayCaster over the objects; frame: a bop.scenewise.Frame; obj_ids: the objects
    to produce targets for (None: all). visib_masks / full_masks: gt_id -> (H, W) bool from the
    dataset, or None (then visibility is the first hit among the GT instances).
    Returns a list of InstanceTargets (instances with no pixel in the image are skipped).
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
    ids = None
    if visib_masks is None:
        ids, _ = first_hit(hits.inst, hits.u, hits.v, hits.z, width, height)
    out = []
    for slot, k in enumerate(cast):
        if k not in wanted:
            continue
        ins = frame.instances[k]
        sl = hits.of(slot)
        visible = visib_masks[ins.gt_id] if visib_masks is not None else ids == slot
        tg = instance_targets(ins.gt_id, ins.obj_id, hits.u[sl], hits.v[sl], hits.p0[sl], hits.q6[sl],
                              hits.valid[sl], visible, width, height)
        if tg is None:
            continue
        if full_masks is not None and ins.gt_id in full_masks:
            tg.iou = mask_iou(full_masks[ins.gt_id], tg)
        out.append(tg)
    return out


def expected_outputs(split_path, scene_dir, frame, layout, obj_ids):
    paths = []
    for ins in frame.instances:
        if obj_ids is None or ins.obj_id in obj_ids:
            paths += target_paths(split_path, scene_dir, frame.scene_id, frame.im_id, ins.gt_id, layout)
    return paths


def output_dirs(split_path: Path, scene: SceneReader, layout: str) -> list[Path]:
    dirs = []
    if layout in ("sogt", "both"):
        dirs.append(scene.path / "targets")
    if layout in ("sopose", "both"):
        dirs += [split_path / "xyz_crop" / f"{scene.scene_id:06d}", split_path / "Q0" / f"{scene.scene_id:06d}"]
    return dirs


@dataclass
class TargetsReport:
    images: int = 0
    skipped: int = 0
    instances: int = 0
    seconds: float = 0.0
    first_image_s: float = 0.0  # start-up: processes, Mitsuba, models, the first frame
    visibility: str = ""
    silhouettes_checked: int = 0
    low_iou: list = field(default_factory=list)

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
            "images": self.images, "skipped_done": self.skipped, "instances": self.instances,
            "seconds": round(self.seconds, 3), "images_per_s": round(self.images_per_s, 3),
            "first_image_s": round(self.first_image_s, 3),
            "steady_images_per_s": round(self.steady_images_per_s, 3),
            "visibility": self.visibility, "silhouette_iou_min": SILHOUETTE_IOU_MIN,
            "silhouettes_checked": self.silhouettes_checked,
            "low_iou": self.low_iou,
        }


# Worker state: one caster per process, built once.
_worker: dict = {}


def _init_worker(models_dir, model_ids, scale, variant, threads=None, objects=None):
    from ..render.raycast import RayCaster

    if objects is None:
        objects = load_models_dir(models_dir, model_ids, scale).objects
    _worker["caster"] = RayCaster(objects, variant)
    if threads is not None and not _worker["caster"].variant.startswith("scalar"):
        import drjit as dr

        # One process per core: drjit's own pool would only oversubscribe.
        dr.set_thread_count(threads)


def _process(task):
    split_path, scene_dir, im_id, obj_ids, layout, image_wh, dtype, use_masks, check_silhouettes = task
    scene = _scene(scene_dir)
    frame = scene.frame(im_id)
    width, height = image_wh
    visib = full = None
    known = set(_worker["caster"].obj_ids)
    sel = [i for i in frame.instances if i.obj_id in known and (obj_ids is None or i.obj_id in obj_ids)]
    if use_masks:
        visib = {i.gt_id: scene.mask(im_id, i.gt_id, "mask_visib") for i in sel}
        if check_silhouettes and scene.has_masks("mask"):
            full = {i.gt_id: scene.mask(im_id, i.gt_id, "mask") for i in sel}
    targets = frame_targets(_worker["caster"], frame, obj_ids, width, height, visib, full)
    write_targets(Path(split_path), Path(scene_dir), frame.scene_id, im_id, targets, layout, image_wh, dtype)
    return (
        frame.scene_id, im_id, len(targets), sum(t.iou is not None for t in targets),
        [(t.gt_id, t.obj_id, t.iou) for t in targets if t.iou is not None and t.iou < SILHOUETTE_IOU_MIN],
    )


def _scene(scene_dir) -> SceneReader:
    cache = _worker.setdefault("scenes", {})
    if scene_dir not in cache:
        cache.clear()
        cache[scene_dir] = SceneReader(scene_dir)
    return cache[scene_dir]


def run_targets(
    dataset_dir: str | Path,
    split: str = "train_pbr",
    obj_ids: list[int] | None = None,
    layout: str = "sogt",
    workers: int = 1,
    resume: bool = False,
    models_dir: str | Path | None = None,
    scale: float = 1.0,
    variant: str | None = None,
    dtype: str = "float32",
    show_progress: bool = True,
    max_images: int | None = None,
    silhouette_every: int = SILHOUETTE_EVERY,
) -> TargetsReport:
    """Compute and write P0/Q0 targets for a split; returns a TargetsReport.

    layout: 'sogt' (EXR per instance in SCENE/targets/), 'sopose' (xyz_crop/ and Q0/
    pickles) or 'both'. resume: skip images whose outputs all exist. silhouette_every: compare
    the cast silhouettes with the dataset's `mask` files on every N-th image of each scene
    (1: every image, 0: never).
    """
    if silhouette_every < 0:
        raise SogtError(f"silhouette_every must be >= 0, not {silhouette_every}")
    check_at_least(workers=(workers, 1), max_images=(max_images, 1))
    if layout not in LAYOUTS:
        raise SogtError(f"unknown layout '{layout}' (choose from {', '.join(LAYOUTS)})")
    dataset_dir = Path(dataset_dir)
    split_path = split_dir(dataset_dir, split)
    scene_dirs = list_scene_dirs(split_path)
    if not scene_dirs:
        raise SogtError(f"split {split_path} holds no scene folders with scene_gt.json")
    models_dir = Path(models_dir) if models_dir else dataset_dir / "models"
    wanted = None if obj_ids is None else {int(i) for i in obj_ids}

    # Read and check every scene's JSON up front: bad input fails before anything is written.
    scenes = [SceneReader(p) for p in scene_dirs]
    used = set()
    for scene in scenes:
        for im_id in scene.im_ids:
            frame = scene.frame(im_id)
            used.update(i.obj_id for i in frame.instances)
    available = set(available_obj_ids(models_dir))
    if wanted is not None:
        unknown = sorted(wanted - available)
        if unknown:
            raise SogtError(f"unknown obj_id {', '.join(map(str, unknown))} (models in {models_dir}: "
                            f"{', '.join(map(str, sorted(available)))})")
    missing = sorted((used if wanted is None else used & wanted) - available)
    if missing:
        raise SogtError(f"scene_gt references obj_id {', '.join(map(str, missing))} with no model in {models_dir}")
    use_masks = all(s.has_masks("mask_visib") for s in scenes)
    # Without masks all GT objects occlude, so all their models are needed.
    model_ids = sorted(used & available) if not use_masks or wanted is None else sorted(used & wanted)
    if not model_ids:
        raise SogtError("no instance of the selected objects in this split")
    # Checking the models here (units, corrupt files) keeps errors out of the workers.
    objects = load_models_dir(models_dir, model_ids, scale).objects
    image_wh = image_size(dataset_dir, scenes[0])

    for scene in scenes:
        for out_dir in output_dirs(split_path, scene, layout):
            ensure_writable_dir(out_dir)
            remove_stale_temporaries(out_dir)

    report = TargetsReport(visibility="mask_visib files" if use_masks else
                           "first hit among the GT instances (the split has no mask_visib)")
    tasks = []
    for scene in scenes:
        for index, im_id in enumerate(scene.im_ids):
            if max_images is not None and len(tasks) + report.skipped >= max_images:
                break
            if resume:
                frame = scene.frame(im_id)
                outs = expected_outputs(split_path, scene.path, frame, layout, wanted)
                if outs and all(p.exists() for p in outs):
                    report.skipped += 1
                    continue
            check = silhouette_every > 0 and index % silhouette_every == 0
            tasks.append((str(split_path), str(scene.path), im_id, wanted, layout, image_wh, dtype, use_masks, check))

    start = time.perf_counter()
    bar = progress(len(tasks), f"targets {split}", show_progress)
    # One process per core: drjit's own thread pool in each worker would oversubscribe.
    threads = 1 if workers > 1 else None
    try:
        for res in ordered_map(_process, tasks, workers, _init_worker,
                               (str(models_dir), model_ids, scale, variant, threads), (objects,), chunksize=8):
            _collect(report, res, start)
            bar.update(1)
    finally:
        bar.close()
    report.seconds = time.perf_counter() - start
    write_json(split_path / "targets_report.json", report.as_dict())
    return report


def _collect(report: TargetsReport, res, start: float) -> None:
    scene_id, im_id, n, checked, low = res
    if report.images == 0:
        report.first_image_s = time.perf_counter() - start
    report.images += 1
    report.instances += n
    report.silhouettes_checked += checked
    for gt_id, obj_id, iou in low:
        report.low_iou.append({"scene_id": scene_id, "im_id": im_id, "gt_id": gt_id, "obj_id": obj_id,
                               "iou": round(float(iou), 4)})
