"""Score pose estimates against a BOP split: the paper's metrics and BOP19's average recalls,
computed as bop_toolkit's official scripts/eval_bop19_pose.py computes them.

GT instances count when their visib_fract is at least 0.1 (BOP). Within an image, the
estimates of an object are matched to its GT instances as bop_toolkit does: in decreasing
score, each estimate takes the not-yet-matched GT instance with the lowest error among those
it gets right, separately for each metric and threshold. The models are DATASET/models_eval
where BOP ships it (as for bop_toolkit), else DATASET/models; MSSD, MSPD and ADD use every
vertex. VSD renders the model's depth where bop_toolkit's renderer samples each pixel, at
(u + 0.5, v + 0.5) of K's frame (`pixel_centres="bop"`, the default, so that scores equal the
published ones); "opencv" samples at (u, v), the convention of the images themselves.
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bop import paths
from ..bop.scenewise import SceneReader, image_size, scene_dirs, split_dir
from ..catalog.objectset import load_models_dir
from ..errors import SogtError, SogtWarning
from ..camera import project, transform
from ..linalg import matvec
from . import metrics as M
from .results import Estimate

KEYS = ["ADD(-S)_0.02d", "ADD(-S)_0.05d", "ADD(-S)_0.1d", "2deg2cm", "5deg5cm", "AUC_ADD-S", "AUC_ADD(-S)",
        "AR_VSD", "AR_MSSD", "AR_MSPD", "AR"]
PIXEL_CENTRES = {"bop": 0.5, "opencv": 0.0}  # where VSD's depth renders sample pixel (u, v), + (u, v)
# OpenGL rasterizers (bop_toolkit renders with one) snap projected vertices to a grid of
# 1/2^8 pixel before they test pixel centres: emulated in the "bop" convention.
SUBPIXEL_BITS = 8


@dataclass
class GroundTruth:
    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray


def greedy_match(errors: np.ndarray, correct: np.ndarray) -> np.ndarray:
    """(E, G) errors and correctness of score-sorted estimates against GT instances ->
    (G,) bool: each GT instance matched by an estimate that gets it right."""
    matched = np.zeros(errors.shape[1], bool)
    for e in range(errors.shape[0]):
        ok = correct[e] & ~matched
        if ok.any():
            matched[np.flatnonzero(ok)[np.argmin(errors[e, ok])]] = True
    return matched


def matched_estimates(errors: np.ndarray) -> np.ndarray:
    """(E, G) errors of score-sorted estimates -> (G,) the estimate each GT instance is matched
    to, greedily by the least error (-1 if none)."""
    out = np.full(errors.shape[1], -1)
    for e in range(errors.shape[0]):
        free = out < 0
        if free.any():
            out[np.flatnonzero(free)[np.argmin(errors[e, free])]] = e
    return out


def matched_errors(errors: np.ndarray, match: np.ndarray | None = None) -> np.ndarray:
    """(E, G) -> (G,) the error of the estimate each GT instance is matched to (`match`, from
    matched_estimates; default: matched by these errors), inf if none."""
    match = matched_estimates(errors) if match is None else match
    out = np.full(errors.shape[1], np.inf)
    hit = match >= 0
    out[hit] = errors[match[hit], np.flatnonzero(hit)]
    return out


class Scorer:
    """Per-object constants and a depth renderer (sogt's ray caster) for VSD."""

    def __init__(self, objset, use_vsd: bool = True, pixel_centres: str = "bop"):
        if pixel_centres not in PIXEL_CENTRES:
            raise SogtError(f"unknown pixel centres '{pixel_centres}' (choose from {', '.join(PIXEL_CENTRES)})")
        self.objset, self.offset = objset, PIXEL_CENTRES[pixel_centres]
        self.points, self.syms, self.symmetric = {}, {}, {}
        for obj_id in objset.obj_ids:
            obj = objset[obj_id]
            self.points[obj_id] = obj.vertices
            self.syms[obj_id] = M.symmetry_transformations(obj.info)
            self.symmetric[obj_id] = M.is_symmetric(obj.info)
        self.caster = None
        if use_vsd:
            from ..render.raycast import RayCaster

            self.caster = RayCaster(objset.objects)

    def depth(self, obj_id, K, R, t, width, height) -> np.ndarray:
        """(H, W) float32 depth (mm) of the object alone at (R, t), pixel (u, v) sampled at
        (u + offset, v + offset): a ray through K⁻¹ [u + o, v + o, 1] is one through K'⁻¹ [u, v, 1]
        for K' with its principal point moved by -o. In the "bop" convention the projected
        vertices are first snapped to the rasterizer's subpixel grid (`snapped_model`)."""
        out = np.zeros((height, width), np.float32)
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64).ravel()
        if t[2] <= 0:
            return out
        shifted = np.array(K, np.float64)
        shifted[:2, 2] -= self.offset
        caster = self.caster
        if self.offset:
            from ..render.raycast import RayCaster

            caster = RayCaster({obj_id: snapped_model(self.objset[obj_id], K, R, t)}, self.caster.variant)
        hits = caster.cast_frame(shifted, [(R, t)], [obj_id], width, height)
        out[hits.v, hits.u] = hits.z
        return out

    def image_errors(self, ests: list[Estimate], gts: list[GroundTruth], K, depth_test, width) -> dict:
        """Error matrices (E, G[, τ]) of one object's estimates against its GT instances."""
        obj_id = gts[0].obj_id
        pts, syms = self.points[obj_id], self.syms[obj_id]
        shape = (len(ests), len(gts))
        err = {k: np.zeros(shape) for k in ("add", "adi", "re", "te", "mssd", "mspd")}
        err["vsd"] = np.ones(shape + (len(M.BOP_FRACTIONS),))
        height = depth_test.shape[0] if depth_test is not None else None
        gt_depth = {}
        for i, e in enumerate(ests):
            est_depth = None
            for j, g in enumerate(gts):
                err["add"][i, j] = M.add(e.R, e.t, g.R, g.t, pts)
                err["adi"][i, j] = M.adi(e.R, e.t, g.R, g.t, pts)
                err["re"][i, j] = M.rotation_error_deg(e.R, g.R)
                err["te"][i, j] = M.translation_error_mm(e.t, g.t)
                err["mssd"][i, j] = M.mssd(e.R, e.t, g.R, g.t, pts, syms)
                err["mspd"][i, j] = M.mspd(e.R, e.t, g.R, g.t, K, pts, syms) * 640.0 / width
                if self.caster is not None and depth_test is not None:
                    if est_depth is None:
                        est_depth = self.depth(obj_id, K, e.R, e.t, width, height)
                    if j not in gt_depth:
                        gt_depth[j] = self.depth(obj_id, K, g.R, g.t, width, height)
                    err["vsd"][i, j] = M.vsd(est_depth, gt_depth[j], depth_test, K, self.objset[obj_id].diameter)
        return err


def snapped_model(obj, K, R, t, bits: int = SUBPIXEL_BITS):
    """The object with its vertices moved so that, at pose (R, t), each projects (with K) onto
    the nearest point of a 1/2^bits-pixel grid, at its own depth: what an OpenGL rasterizer
    sees. Vertices behind the camera stay as they are."""
    from dataclasses import replace

    cam = transform(R, t, obj.vertices)
    ahead = cam[:, 2] > 0
    uv = project(K, cam[ahead])
    grid = float(2 ** bits)
    uv1 = np.c_[np.round(uv * grid) / grid, np.ones(len(uv))]
    cam[ahead] = matvec(np.linalg.inv(K), uv1) * cam[ahead, 2:3]
    return replace(obj, vertices=matvec(R.T, cam - t), _hull=None, _bound=None)  # both of the moved vertices


def add_s(err: dict, symmetric: bool) -> np.ndarray:
    """ADD(-S): ADD-S for objects with symmetries, ADD otherwise."""
    return err["adi"] if symmetric else err["add"]


def criteria(err: dict, diameter: float, symmetric: bool):
    """(name, errors (E, G), correct (E, G)) for every metric and threshold."""
    adds = add_s(err, symmetric)
    for k in (0.02, 0.05, 0.1):
        yield f"ADD(-S)_{k}d", adds, adds < k * diameter
    for deg, cm in ((2, 2), (5, 5)):
        combined = np.maximum(err["re"] / deg, err["te"] / (10.0 * cm))
        yield f"{deg}deg{cm}cm", combined, (err["re"] < deg) & (err["te"] < 10.0 * cm)
    for th in M.BOP_FRACTIONS:
        yield f"mssd@{th:.2f}", err["mssd"], err["mssd"] < th * diameter
    for th in M.MSPD_PX:
        yield f"mspd@{th}", err["mspd"], err["mspd"] < th
    for a, tau in enumerate(M.BOP_FRACTIONS):
        for th in M.BOP_FRACTIONS:
            yield f"vsd@{tau:.2f}@{th:.2f}", err["vsd"][..., a], err["vsd"][..., a] < th


def summarise(flags: dict, add_s: list, add_ms: list, has_vsd: bool, re_deg: list, te_mm: list) -> dict:
    """Recalls in [0, 1] from per-instance correctness flags {criterion: [bool]}; the median
    rotation (degrees) and translation (mm) errors of the estimates matched to the GT
    instances by ADD(-S) (an instance without one counts as infinite)."""
    def mean(prefix):
        vals = [np.mean(v) for k, v in flags.items() if k.startswith(prefix)]
        return float(np.mean(vals)) if vals else float("nan")

    out = {k: float(np.mean(flags[k])) for k in KEYS[:5]}
    out["AUC_ADD-S"] = M.auc(add_s)
    out["AUC_ADD(-S)"] = M.auc(add_ms)
    out["AR_VSD"] = mean("vsd@") if has_vsd else float("nan")
    out["AR_MSSD"] = mean("mssd@")
    out["AR_MSPD"] = mean("mspd@")
    # BOP's AR is the mean of all three: without VSD there is none to compare with.
    out["AR"] = float(np.mean([out["AR_VSD"], out["AR_MSSD"], out["AR_MSPD"]])) if has_vsd else float("nan")
    out["instances"] = len(add_s)
    out["estimated"] = int(np.isfinite(add_ms).sum())
    out["median_re_deg"] = float(np.median(re_deg)) if re_deg else float("nan")
    out["median_te_mm"] = float(np.median(te_mm)) if te_mm else float("nan")
    return out


@dataclass(frozen=True)
class ScoreOptions:
    """What `score_results` scores: obj_ids and scenes (None: all); models_dir (default: the
    dataset's eval models); the GT instances visible by at least visib_min; VSD or not, with
    its depth renders' pixel_centres (module docstring)."""

    obj_ids: list[int] | None = None
    models_dir: str | Path | None = None
    visib_min: float = 0.1
    use_vsd: bool = True
    scenes: list[int] | None = None
    pixel_centres: str = "bop"


def score_results(estimates: list[Estimate], data_dir, split: str, **options) -> dict:
    """{"overall": {key: recall}, "per_object": {"OBJ_ID": {...}}} for a split's GT;
    options: `ScoreOptions` fields."""
    opts = ScoreOptions(**options)
    obj_ids, models_dir, visib_min, scenes = opts.obj_ids, opts.models_dir, opts.visib_min, opts.scenes
    data_dir = Path(data_dir)
    split_path = split_dir(data_dir, split)
    by_image = defaultdict(list)
    for e in estimates:
        by_image[(e.scene_id, e.im_id, e.obj_id)].append(e)
    gts_by_image = defaultdict(list)
    present = set()  # (scene_id, im_id, obj_id) of every GT instance, however little seen
    cameras = {}  # (scene_id, im_id) -> K
    wanted_scenes, scenes = scenes, {}
    for scene_dir in scene_dirs(split_path, wanted_scenes):
        scene = SceneReader(scene_dir)
        if scene.scene_gt_info is None:
            raise SogtError(f"{scene_dir} has no scene_gt_info.json: cannot tell visible instances")
        scenes[scene.scene_id] = scene
        for im_id in scene.im_ids:
            frame = scene.frame(im_id)
            cameras[(scene.scene_id, im_id)] = frame.K
            for ins, info in zip(frame.instances, scene.gt_info(im_id)):
                present.add((scene.scene_id, im_id, ins.obj_id))
                if (obj_ids is None or ins.obj_id in obj_ids) and info.visib_fract >= visib_min:
                    gts_by_image[(scene.scene_id, im_id, ins.obj_id)].append(
                        GroundTruth(scene.scene_id, im_id, ins.gt_id, ins.obj_id, ins.R, ins.t))
    if not gts_by_image:
        of = f" of obj_id {', '.join(map(str, sorted(obj_ids)))}" if obj_ids is not None else ""
        where = f" scenes {', '.join(map(str, wanted_scenes))} of" if wanted_scenes is not None else ""
        raise SogtError(f"no GT instance{of} with visib_fract >= {visib_min} in{where} {split_path}")
    unmatched = [e for e in estimates if (e.scene_id, e.im_id, e.obj_id) not in present
                 and (obj_ids is None or e.obj_id in obj_ids) and (wanted_scenes is None or e.scene_id in wanted_scenes)]
    if unmatched:  # BOP ignores them; so many at once is a wrong split or id mapping
        e = unmatched[0]
        warnings.warn(f"{len(unmatched)} of {len(estimates)} estimates name an object that is not in their image "
                      f"of {split_path} (first: scene {e.scene_id} image {e.im_id} obj_id {e.obj_id}); "
                      f"wrong split, ids or scenes?", SogtWarning, stacklevel=2)
    used = sorted({k[2] for k in gts_by_image})
    models_dir = Path(models_dir) if models_dir else paths.eval_models_dir(data_dir)
    scorer = Scorer(load_models_dir(models_dir, used), opts.use_vsd, opts.pixel_centres)
    image_wh = image_size(data_dir, next(iter(scenes.values())))
    width = image_wh[0]

    flags = defaultdict(lambda: defaultdict(list))
    aucs = defaultdict(lambda: ([], [], [], []))  # ADD-S, ADD(-S), rotation and translation errors
    has_vsd = opts.use_vsd and all((s.path / paths.DEPTH_DIR).is_dir() for s in scenes.values())
    depth_of = {}  # the test depth of the current image, read once for all its objects
    for (scene_id, im_id, obj_id), gts in sorted(gts_by_image.items()):
        scene = scenes[scene_id]
        ests = sorted(by_image.get((scene_id, im_id, obj_id), []), key=lambda e: -e.score)[:len(gts)]
        depth = None
        if has_vsd and ests:
            if (scene_id, im_id) not in depth_of:
                depth_of = {(scene_id, im_id): scene.depth(im_id, np.float32, size=image_wh)}
            depth = depth_of[(scene_id, im_id)]
        err = scorer.image_errors(ests, gts, cameras[(scene_id, im_id)], depth, width)
        diameter = scorer.objset[obj_id].diameter
        for name, e, ok in criteria(err, diameter, scorer.symmetric[obj_id]):
            flags[obj_id][name] += greedy_match(e, ok).tolist()
        adds = add_s(err, scorer.symmetric[obj_id])
        match = matched_estimates(adds)  # the rotation and translation medians are of these pairs
        aucs[obj_id][0].extend(matched_errors(err["adi"]).tolist())
        for k, errors in ((1, adds), (2, err["re"]), (3, err["te"])):
            aucs[obj_id][k].extend(matched_errors(errors, match).tolist())

    per_object = {str(o): summarise(flags[o], *aucs[o][:2], has_vsd, *aucs[o][2:]) for o in sorted(flags)}
    merged = defaultdict(list)
    for o in flags:
        for k, v in flags[o].items():
            merged[k] += v
    overall = summarise(merged, *(sum((aucs[o][k] for o in aucs), []) for k in (0, 1)), has_vsd,
                        *(sum((aucs[o][k] for o in aucs), []) for k in (2, 3)))
    return {"overall": overall, "per_object": per_object}


def json_scores(scores: dict) -> dict:
    """The scores with every NaN (a recall with nothing to score, or VSD skipped) as None:
    strict JSON has no NaN."""
    if isinstance(scores, dict):
        return {k: json_scores(v) for k, v in scores.items()}
    if isinstance(scores, float) and not np.isfinite(scores):  # inf: a median with most instances unmatched
        return None
    return scores


TABLE_LEGEND = f"""\
n: the GT instances scored (visib_fract >= 0.1, as BOP scores them); est: how many of them an
  estimate was matched to (an object's estimates beyond its n in an image are not scored).
ADD(-S) 0.02d 0.05d 0.1d: % of instances within that fraction of the object's diameter (ADD-S
  for objects with symmetries); 2°2cm, 5°5cm: % within both the angle and the distance.
AUC-S, AUC: area under the accuracy curve of ADD-S and ADD(-S) from 0 to 10 cm, in %.
VSD, MSSD, MSPD: the BOP challenge's average recalls of each error, in %; AR: their mean, the
  BOP challenge's score (VSD and AR - when VSD is skipped).
rot °, trans mm: median rotation and translation errors of the matched estimates (inf when
  most instances have none); chance is {M.RANDOM_ROTATION_MEDIAN_DEG:.0f}°, the median angle of a random rotation."""


def format_table(scores: dict) -> str:
    """A text table like the paper's: one row per object and the overall row, recalls in
    percent, median errors in degrees and mm; then TABLE_LEGEND."""
    cols = ["ADD(-S)_0.02d", "ADD(-S)_0.05d", "ADD(-S)_0.1d", "2deg2cm", "5deg5cm", "AUC_ADD-S", "AUC_ADD(-S)",
            "AR_VSD", "AR_MSSD", "AR_MSPD", "AR"]
    heads = ["0.02d", "0.05d", "0.1d", "2°2cm", "5°5cm", "AUC-S", "AUC", "VSD", "MSSD", "MSPD", "AR"]
    groups = [("ADD(-S) %", 3), ("n°n cm %", 2), ("AUC %", 2), ("BOP recall %", 4)]
    top = " " * 16 + "".join(f" {name:^{7 * n - 1}}" for name, n in groups) + f" {'median error':^16}"
    lines = [top.rstrip(), "obj_id    n  est " + " ".join(f"{h:>6}" for h in heads) + "  rot °  trans mm"]
    rows = [(k, v) for k, v in scores["per_object"].items()] + [("all", scores["overall"])]
    cell = lambda x, w: f"{x:{w}.1f}" if x == x else f"{'-':>{w}}"  # noqa: E731 (NaN: not scored)
    for name, v in rows:
        lines.append(f"{name:>6} {v['instances']:>4} {v['estimated']:>4} " + " ".join(cell(100 * v[c], 6) for c in cols)
                     + f" {cell(v['median_re_deg'], 6)} {cell(v['median_te_mm'], 9)}")
    return "\n".join(lines + ["", TABLE_LEGEND])
