"""`sogt check`: validate a BOP scene-wise split against its own poses and models."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bop import paths, records
from ..bop.scenewise import SceneReader, image_size, read_rgb, scene_dirs, split_dir
from ..bop.sopose import read_pickle
from ..bop.targets_exr import read_target_exr
from ..bop.wds import image_members, read_shard, scene_entries, shards_owner
from ..camera import camera_center_in_model
from ..catalog.objectset import available_obj_ids, load_models_dir
from ..gt.info import NO_BOX, bbox_xywh
from ..gt.targets import InstanceTargets
from ..errors import SogtError, check_at_least
from ..progress import progress


# How far gt_info's bbox_obj may lie from the cast silhouette's box: BOP's renderer rasterises
# where sogt casts rays through pixel centres.
BOX_TOLERANCE_PX = 2


@dataclass
class CheckReport:
    images: int = 0
    instances: int = 0
    targets: int = 0
    no_pixels: int = 0  # instances without a target that cast no pixel in the image
    targets_missing: int = 0  # instances with pixels but no target file
    errors: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    iou: list = field(default_factory=list)
    shards: int = 0  # webdataset shards compared with their scene folders

    @property
    def ok(self) -> bool:
        return not self.errors

    def _without_targets(self) -> str:
        if not self.targets:
            return " (no sogt targets: `sogt targets` writes them)"
        if not (self.no_pixels or self.targets_missing):
            return ""
        why = [f"{self.no_pixels} cast no pixel in the image"] if self.no_pixels else []
        why += [f"{self.targets_missing} lack their target file"] if self.targets_missing else []
        return f"; {self.no_pixels + self.targets_missing} instances have none: {', '.join(why)}"

    def summary(self) -> str:
        lines = [f"checked {self.images} images, {self.instances} instances, {self.targets} target files"
                 + (f", {self.shards} shards" if self.shards else "") + self._without_targets()]
        if self.iou:
            iou = np.array(self.iou)
            lines.append(f"silhouette IoU (cast vs mask): min {iou.min():.4f}, median {np.median(iou):.4f}")
        lines += [f"error: {e}" for e in self.errors[:20]]
        if len(self.errors) > 20:
            lines.append(f"... and {len(self.errors) - 20} more errors")
        lines += [f"warning: {w}" for w in self.warnings[:10]]
        if len(self.warnings) > 10:
            lines.append(f"... and {len(self.warnings) - 10} more warnings")
        lines.append("OK" if self.ok else f"FAILED: {len(self.errors)} errors")
        return "\n".join(lines)


def check_target(target: InstanceTargets, R: np.ndarray, t: np.ndarray, box_min, box_max, diameter: float) -> list[str]:
    """Problems with one target (empty when sound): finite values, P0 in Ω, Q0 in Ω and on the
    camera ray through P0."""
    problems = []
    p0, q6, valid, full = target.p0.astype(np.float64), target.q6.astype(np.float64), target.valid, target.mask_full
    if not (np.isfinite(p0).all() and np.isfinite(q6).all()):
        return ["NaN or inf in P0/Q0"]
    tol = 1e-3 * diameter
    pts = p0[full]
    if len(pts) and ((pts < box_min - tol) | (pts > box_max + tol)).any():
        problems.append("P0 outside the model's cuboid")
    o0 = camera_center_in_model(R, t)
    free = ((1, 2), (0, 2), (0, 1))
    for a in range(3):
        sel = valid[..., a] & full
        if not sel.any():
            continue
        q = np.zeros((int(sel.sum()), 3))
        q[:, free[a][0]] = q6[..., 2 * a][sel]
        q[:, free[a][1]] = q6[..., 2 * a + 1][sel]
        if ((q < box_min - tol) | (q > box_max + tol)).any():
            problems.append(f"Q0 on plane {'xyz'[a]} outside the cuboid")
        d_p, d_q = p0[sel] - o0, q - o0
        sin = np.linalg.norm(np.cross(d_p, d_q), axis=1) / (np.linalg.norm(d_p, axis=1) * np.linalg.norm(d_q, axis=1))
        if (sin * np.linalg.norm(d_q, axis=1) > tol).any():
            problems.append(f"Q0 on plane {'xyz'[a]} is off the camera ray through P0")
    return problems


def run_check(
    dataset_dir: str | Path,
    split: str,
    models_dir: str | Path | None = None,
    scale: float = 1.0,
    max_images: int | None = None,
    iou_min: float = 0.9,
    show_progress: bool = True,
    variant: str | None = None,
) -> CheckReport:
    """Check fields, files, masks against poses, gt_info and any sogt targets of a split."""
    from ..render.raycast import RayCaster

    from ..render.variant import choose_variant

    check_at_least(max_images=(max_images, 1))
    if not (0.0 <= iou_min <= 1.0):  # also refuses NaN
        raise SogtError(f"--iou-min must be a number from 0 to 1, not {iou_min}")
    choose_variant(variant)
    dataset_dir = Path(dataset_dir)
    split_path = split_dir(dataset_dir, split)
    models_dir = Path(models_dir) if models_dir else dataset_dir / paths.MODELS
    report = CheckReport()
    scenes = [SceneReader(p) for p in scene_dirs(split_path)]
    if not scenes:
        raise SogtError(f"split {split_path} holds no scene folders with {paths.SCENE_GT}")
    available = set(available_obj_ids(models_dir))
    used = set().union(*(s.obj_ids for s in scenes))
    if used - available:
        report.errors.append(f"scene_gt uses obj_id {sorted(used - available)} with no model")
    if not used & available:
        report.warnings.append(f"{split_path} holds no GT instance of a model in {models_dir}: "
                               f"only its JSON files were checked")
        return report
    objset = load_models_dir(models_dir, sorted(used & available), scale)
    caster = RayCaster(objset.objects, variant)
    W, H = image_size(dataset_dir, scenes[0])
    size_from = paths.CAMERA if (dataset_dir / paths.CAMERA).exists() and records.CAMERA.read(
        dataset_dir / paths.CAMERA).width is not None else "the first image"
    total = sum(len(s.im_ids) for s in scenes)
    if max_images is not None:
        total = min(total, max_images)
    for scene in scenes:
        if scene.gt_info_problem:
            report.errors.append(scene.gt_info_problem)
    _unfinished_render(report, dataset_dir, split, scenes)
    bar = progress(total, f"check {split}", show_progress)
    checked: dict = {}
    try:
        for scene in scenes:
            for im_id in scene.im_ids:
                if report.images >= total:
                    break
                _check_image(report, scene, im_id, caster, objset, (W, H), iou_min, size_from)
                checked.setdefault(scene.scene_id, []).append(im_id)
                report.images += 1
                bar.update(1)
    finally:
        bar.close()
    _check_shards(report, dataset_dir, split, scenes, checked, show_progress)
    if report.targets and report.targets_missing:  # some targets there: the split is not whole
        report.errors.append(f"{report.targets_missing} instances with pixels lack the target file the others have")
    return report


def _unfinished_render(report: CheckReport, dataset_dir: Path, split: str, scenes: list) -> None:
    """A warning for a sogt render with images still to come: shards not run yet, or a killed
    run (its drops' fragments still in .parts/) that --resume finishes."""
    manifest_path = dataset_dir / paths.RENDER_MANIFEST
    if not manifest_path.is_file():
        return
    recorded = records.RENDER_MANIFEST.read(manifest_path)
    present = sum(len(s.im_ids) for s in scenes)
    parts = [s.path.name for s in scenes if any((s.path / paths.PARTS).glob("*.json"))]
    short = recorded.get("split") == split and isinstance(recorded.get("n"), int) and present < recorded["n"]
    if short or parts:
        report.warnings.append(f"{present} of the render's {recorded.get('n')} images are here"
                               + (f", and scenes {', '.join(parts[:3])} hold unmerged drops" if parts else "")
                               + ": shards still to run, or a killed run that `sogt render --resume` finishes")


def _check_shards(report: CheckReport, dataset_dir: Path, split: str, scenes: list, checked: dict,
                  show_progress: bool) -> None:
    """Compare DATASET/wds/'s shards of the split with the scene folders they are copies of:
    each checked image once in its scene's shard, every member equal to the folder's file
    (JSON, masks as RLE), and key_to_shard.json naming it. A target the folder has and its
    shard lacks is a warning: the shards predate it. Another split's shards are not judged."""
    wds = dataset_dir / paths.WDS_DIR
    present = {p.name for p in wds.glob(paths.SHARD_GLOB)} if wds.is_dir() else set()
    index_path = wds / paths.KEY_TO_SHARD
    try:
        owner, layout = shards_owner(dataset_dir)
    except SogtError as exc:
        report.errors.append(str(exc))
        return
    if owner not in (None, split) or not (present or index_path.is_file()):  # another split's, or none
        return
    index = None
    try:
        index = records.KEY_TO_SHARD.read(index_path) if index_path.is_file() else None
    except SogtError as exc:
        report.errors.append(str(exc))
    if not index_path.is_file():
        report.errors.append(f"{wds} holds shards but no {paths.KEY_TO_SHARD}")
    if index is not None:
        keys = {paths.image_key(s.scene_id, i) for s in scenes for i in s.im_ids}
        extra = sorted(k for k in index if k not in keys)
        if extra:
            report.errors.append(f"{index_path} lists {len(extra)} images the split lacks (first: {extra[0]})")
    for name in sorted(present - {paths.shard_name(s.scene_id) for s in scenes}):
        report.errors.append(f"{wds / name} is the shard of no scene of the split (a trainer given the folder "
                             f"reads it too)")
    scenes = [s for s in scenes if s.scene_id in checked]
    predate = 0
    bar = progress(len(scenes), f"check {paths.WDS_DIR}", show_progress, unit="shard")
    try:
        for scene in scenes:
            shard = wds / paths.shard_name(scene.scene_id)
            bar.update(1)
            if shard.name not in present:
                why = "other scenes have shards" if present else f"{paths.KEY_TO_SHARD} is there"
                report.errors.append(f"{shard} is missing ({why})")
                continue
            report.shards += 1
            try:
                predate += _check_shard(report, shard, scene, set(checked[scene.scene_id]), index, layout or paths.BOTH)
            except SogtError as exc:
                report.errors.append(str(exc))
    finally:
        bar.close()
    if predate:
        report.warnings.append(f"{predate} target files in the scene folders are not in their shards (made after "
                               f"them?): remove those shards, and `sogt targets --format {paths.FORMAT_WDS} --resume` "
                               f"writes them again")


def _check_shard(report: CheckReport, shard: Path, scene, wanted: set, index: dict | None, layout: str) -> int:
    """Errors of one shard against its folder (index: key_to_shard.json's, if readable);
    returns how many of the folder's targets of `layout` it lacks."""
    entries = scene_entries(scene.path)
    split_path, seen, lacking = scene.path.parent, set(), 0
    for key, record in read_shard(shard):
        ids = paths.parse_key(key)
        where = f"{shard.name} {key}"
        if ids[0] != scene.scene_id or ids[1] not in scene.im_ids:
            report.errors.append(f"{where}: an image that scene {scene.path.name} does not have")
            continue
        if key in seen:
            report.errors.append(f"{where}: the image is in the shard twice")
            continue
        seen.add(key)
        if ids[1] not in wanted:
            continue
        if index is not None and index.get(key) != scene.scene_id:
            report.errors.append(f"{where}: {paths.KEY_TO_SHARD} names shard {index.get(key)} for it")
        expected = dict(image_members(split_path, scene.path, ids[1], entries, layout))
        for suffix in sorted(record.keys() | expected.keys()):
            if suffix not in expected:
                report.errors.append(f"{where}: member {suffix} has no file in the scene folder")
            elif suffix not in record:
                if paths.is_target_member(suffix):
                    lacking += 1
                else:
                    report.errors.append(f"{where}: lacks the member {suffix}")
            elif record[suffix] != expected[suffix]:
                report.errors.append(f"{where}: member {suffix} differs from the scene folder's file")
    for im_id in sorted(wanted):
        if paths.image_key(scene.scene_id, im_id) not in seen:
            report.errors.append(f"{shard.name}: image {im_id} of scene {scene.path.name} is not in it")
    return lacking


def _check_image(report, scene, im_id, caster, objset, image_wh, iou_min, size_from):
    W, H = image_wh
    where = f"scene {scene.scene_id} image {im_id}"
    frame = scene.frame(im_id)
    rgb_path = paths.find_rgb(scene.path, im_id)
    if rgb_path is None:
        report.errors.append(f"{where}: no rgb/gray image")
    else:
        try:  # decoded whole: a truncated file has a sound header
            rgb = read_rgb(rgb_path)
            if rgb.shape[:2] != (H, W):
                report.errors.append(f"{where}: {rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}, but {size_from} "
                                     f"says {W}x{H}")
        except SogtError as exc:
            report.errors.append(f"{where}: {exc}")
    if (scene.path / paths.DEPTH_DIR).is_dir():
        try:
            scene.depth(im_id, size=(W, H))
        except SogtError as exc:
            report.errors.append(f"{where}: {exc}")
    # A scene whose gt_info does not match its GT has one error for it (run_check).
    info = scene.gt_info(im_id) if scene.scene_gt_info is not None and not scene.gt_info_problem else None
    known = [k for k, ins in enumerate(frame.instances) if ins.obj_id in caster.obj_ids]
    inst = [frame.instances[k] for k in known]
    hits = caster.cast_frame(frame.K, [(i.R, i.t) for i in inst], [i.obj_id for i in inst], W, H, margin=1)
    for slot, ins in enumerate(inst):
        report.instances += 1
        here = f"{where} gt {ins.gt_id} (obj {ins.obj_id})"
        sl = hits.of(slot)
        u, v = hits.u[sl], hits.v[sl]
        cast = np.zeros((H, W), bool)
        cast[v, u] = True
        visib = None
        if scene.has_masks(paths.MASK_FULL):
            try:
                mask = scene.mask(im_id, ins.gt_id, paths.MASK_FULL, (W, H))
                visib = scene.mask(im_id, ins.gt_id, paths.MASK_VISIB, (W, H)) if scene.has_masks(paths.MASK_VISIB) else None
            except SogtError as exc:  # a missing or broken mask is a finding, not a stop
                report.errors.append(f"{here}: {exc}")
                continue
            union = np.count_nonzero(mask | cast)
            iou = np.count_nonzero(mask & cast) / union if union else 1.0
            report.iou.append(iou)
            if iou < iou_min:
                report.errors.append(f"{here}: mask disagrees with the pose (IoU {iou:.3f}); wrong pose, camera K, "
                                     f"model or units?")
            if visib is not None:
                outside = np.count_nonzero(visib & ~mask)
                if outside:
                    report.errors.append(f"{here}: mask_visib has {outside} pixels outside mask")
        if info is not None:
            entry = info[ins.gt_id]
            all_, vis = entry.px_count_all, entry.px_count_visib
            fract = vis / all_ if all_ > 0 else 0.0
            if abs(entry.visib_fract - fract) > 1e-6:
                report.errors.append(f"{here}: visib_fract {entry.visib_fract} != px_count_visib/px_count_all {fract:.6f}")
            if visib is not None and abs(np.count_nonzero(visib) - vis) > max(2, 0.01 * vis):
                report.errors.append(f"{here}: px_count_visib {vis} but mask_visib has {np.count_nonzero(visib)} pixels")
            if visib is not None:
                ys, xs = np.nonzero(visib)
                want = bbox_xywh(xs, ys) if len(xs) else NO_BOX
                if list(entry.bbox_visib) != want:
                    report.errors.append(f"{here}: bbox_visib {list(entry.bbox_visib)} but mask_visib's box is {want}")
            margin = hits.margin_of(slot)
            all_u = np.concatenate([u, hits.margin_u[margin]])
            all_v = np.concatenate([v, hits.margin_v[margin]])
            if all_ > 0 and abs(len(all_u) - all_) > max(10, 0.05 * all_):
                report.errors.append(f"{here}: px_count_all {all_} but the cast silhouette has {len(all_u)} pixels")
            # As bop_toolkit: no box for an instance with no visible pixel.
            want = bbox_xywh(all_u, all_v) if vis > 0 and len(all_u) else NO_BOX
            if np.abs(np.subtract(entry.bbox_obj, want)).max() > (BOX_TOLERANCE_PX if want != NO_BOX else 0):
                report.errors.append(f"{here}: bbox_obj {list(entry.bbox_obj)} but the cast silhouette's box is {want}")
        pickles = paths.target_paths(scene.path.parent, scene.scene_id, im_id, ins.gt_id, paths.LAYOUT_SOPOSE)
        path = paths.target_exr_path(scene.path, im_id, ins.gt_id)
        with_pickles = any(p.exists() for p in pickles)
        if with_pickles or path.exists():  # an instance counts once, whichever layouts it has
            report.targets += 1
        elif len(u):
            report.targets_missing += 1
        else:
            report.no_pixels += 1
        for pkl in pickles if with_pickles else ():
            try:
                read_pickle(pkl)
            except SogtError as exc:
                report.errors.append(f"{here}: {exc}")
        if path.exists():
            try:
                target = read_target_exr(path)
            except SogtError as exc:
                report.errors.append(f"{here}: {exc}")
                continue
            obj = objset[ins.obj_id]
            if target.obj_id != ins.obj_id:
                report.errors.append(f"{here}: target EXR is for obj {target.obj_id}")
                continue
            for problem in check_target(target, ins.R, ins.t, obj.box_min, obj.box_max, obj.diameter):
                report.errors.append(f"{here}: target {path.name}: {problem}")
