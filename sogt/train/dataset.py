"""torch datasets over BOP scene-wise folders and sogt's webdataset shards.

Both yield, per image, the samples of its object instances (visib_fract above a threshold), zoomed in and
augmented by `sample.make_sample`. Randomness comes from numpy Generators seeded with
(seed, epoch, scene_id, im_id, gt_id), so a sample is the same whichever worker builds it and
however many workers there are.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..bop.scenewise import SceneReader, list_scene_dirs, split_dir
from ..bop.sopose import MM_TO_M, q0_pkl_path, read_pickle, xyz_pkl_path
from ..bop.targets_exr import read_target_exr, target_exr_path
from ..camera import check_intrinsics, check_pose
from ..catalog.objectset import load_models_dir
from ..errors import SogtError
from .sample import InstanceTarget, SampleConfig, make_sample, region_centers

VISIB_FRACT_MIN = 0.1  # BOP's threshold for a GT instance to count
N_REGIONS = 64
N_MODEL_POINTS = 1024


@dataclass
class ObjectTable:
    """Per-object constants the trainer needs, in a fixed order (index = position in obj_ids).

    box_min, box_size (O, 3) mm; points (O, P, 3) mm (vertices sampled for point matching);
    regions (O, R, 3) mm: surface-region centres.
    """

    obj_ids: list[int]
    box_min: np.ndarray
    box_size: np.ndarray
    points: np.ndarray
    regions: np.ndarray

    def index(self, obj_id: int) -> int:
        try:
            return self.obj_ids.index(int(obj_id))
        except ValueError:
            raise SogtError(f"unknown obj_id {obj_id} (objects: {', '.join(map(str, self.obj_ids))})") from None

    @classmethod
    def from_models(cls, models_dir, obj_ids=None, n_regions: int = N_REGIONS, seed: int = 0) -> "ObjectTable":
        objset = load_models_dir(models_dir, obj_ids)
        ids = objset.obj_ids
        rng = np.random.default_rng([seed, 7])
        pts, regions = [], []
        for i in ids:
            v = objset[i].vertices
            pts.append(v[rng.choice(len(v), N_MODEL_POINTS, replace=len(v) < N_MODEL_POINTS)])
            centers = region_centers(v, n_regions)
            # A mesh with fewer vertices than regions repeats its last centre (never nearest).
            regions.append(np.concatenate([centers, np.repeat(centers[-1:], n_regions - len(centers), 0)]))
        return cls(
            obj_ids=ids,
            box_min=np.array([objset[i].box_min for i in ids]),
            box_size=np.array([objset[i].box_max - objset[i].box_min for i in ids]),
            points=np.stack(pts),
            regions=np.stack(regions),
        )

    def sample(self, rgb, K, R, t, bbox, target: "InstanceTarget", ids: tuple, seed: int, epoch: int,
               cfg: SampleConfig) -> dict:
        """make_sample for one instance, with its own generator from (seed, epoch, scene_id,
        im_id, gt_id), plus obj_index, its box and ids (scene_id, im_id, gt_id, obj_id)."""
        scene_id, im_id, gt_id, obj_id = ids
        k = self.index(obj_id)
        rng = np.random.default_rng([seed, epoch, scene_id, im_id, gt_id])
        out = make_sample(rgb, K, R, t, bbox, target, self.box_min[k], self.box_min[k] + self.box_size[k],
                          self.regions[k], rng, cfg)
        out["obj_index"] = np.int64(k)
        out["box_min"] = self.box_min[k].astype(np.float32)
        out["box_size"] = self.box_size[k].astype(np.float32)
        out["ids"] = np.array(ids, np.int64)
        return out


def rgb_path(scene_dir: Path, im_id: int) -> Path:
    for ext in (".jpg", ".png"):
        path = scene_dir / "rgb" / f"{im_id:06d}{ext}"
        if path.exists():
            return path
    raise SogtError(f"no RGB image for image {im_id} in {scene_dir / 'rgb'}")


def read_rgb(path_or_bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB image from a JPEG/PNG path or its bytes."""
    src = io.BytesIO(path_or_bytes) if isinstance(path_or_bytes, bytes) else path_or_bytes
    with Image.open(src) as im:
        return np.array(im if im.mode == "RGB" else im.convert("RGB"))


def exr_target(path: Path, with_q: bool = False) -> InstanceTarget:
    """Targets from a sogt EXR; Q0 and its validity only when with_q (they are otherwise
    recomputed from P0, and not reading them saves a fifth of the read)."""
    parts = ("p0", "mask_full", "mask_visib") + (("q6", "valid") if with_q else ())
    d = read_target_exr(path, parts)
    return InstanceTarget(d["xyxy"], d["p0"], d["mask_full"], d["mask_visib"], d.get("q6"), d.get("valid"))


def sopose_target(split_path: Path, scene: SceneReader, im_id: int, gt_id: int) -> InstanceTarget:
    """Targets from SO-Pose/GDR-Net pickles; the visible mask from the dataset's mask_visib."""
    xyz = read_pickle(xyz_pkl_path(split_path, scene.scene_id, im_id, gt_id))
    occ = read_pickle(q0_pkl_path(split_path, scene.scene_id, im_id, gt_id))
    x1, y1, x2, y2 = xyz["xyxy"]
    p0 = np.asarray(xyz["xyz_crop"], np.float64) / MM_TO_M
    full = np.any(p0 != 0, axis=-1)
    visib = scene.mask(im_id, gt_id, "mask_visib")[y1:y2 + 1, x1:x2 + 1] & full
    q6 = np.asarray(occ["occ_crop"], np.float64) / MM_TO_M
    return InstanceTarget([x1, y1, x2, y2], p0, full, visib, q6, (q6 != 0).reshape(q6.shape[:2] + (3, 2)).any(-1))


class SceneDataset(torch.utils.data.Dataset):
    """Images of a BOP scene-wise split; item i is the list of samples of image i's instances
    (visib_fract >= visib_min), so each RGB image is decoded once for all its objects.

    Targets come from `sogt targets` or `sogt render`: layout 'sogt' (SCENE/targets/*.exr) or
    'sopose' (xyz_crop/ and Q0/ pickles). scenes: restrict to these scene ids.
    """

    def __init__(self, data_dir, split: str, table: ObjectTable, cfg: SampleConfig = SampleConfig(),
                 layout: str = "sogt", visib_min: float = VISIB_FRACT_MIN, seed: int = 0,
                 scenes: list[int] | None = None):
        self.split_path = split_dir(data_dir, split)
        self.table, self.cfg, self.layout, self.seed = table, cfg, layout, seed
        self.epoch = 0
        self.images = []  # (scene_dir, im_id, [(gt_id, obj_id, bbox_visib), ...])
        for scene_dir in list_scene_dirs(self.split_path):
            if scenes is not None and int(scene_dir.name) not in scenes:
                continue
            scene = SceneReader(scene_dir)
            if scene.scene_gt_info is None:
                raise SogtError(f"{scene_dir} has no scene_gt_info.json (run `sogt check` or re-render)")
            for im_id in scene.im_ids:
                chosen = [(gt_id, int(gt["obj_id"]), info["bbox_visib"])
                          for gt_id, (gt, info) in enumerate(zip(scene.scene_gt[str(im_id)], scene.scene_gt_info[str(im_id)]))
                          if int(gt["obj_id"]) in table.obj_ids and info["visib_fract"] >= visib_min]
                if chosen:
                    self.images.append((str(scene_dir), im_id, chosen))
        if not self.images:
            raise SogtError(f"no instance of objects {table.obj_ids} with visib_fract >= {visib_min} in {self.split_path}")
        self._scenes: dict = {}

    def __len__(self) -> int:
        return len(self.images)

    @property
    def n_instances(self) -> int:
        return sum(len(chosen) for _, _, chosen in self.images)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _scene(self, scene_dir: str) -> SceneReader:
        if scene_dir not in self._scenes:
            self._scenes[scene_dir] = SceneReader(scene_dir)
        return self._scenes[scene_dir]

    def target(self, scene_dir: str, im_id: int, gt_id: int) -> InstanceTarget:
        if self.layout == "sopose":
            return sopose_target(self.split_path, self._scene(scene_dir), im_id, gt_id)
        path = target_exr_path(Path(scene_dir), im_id, gt_id)
        try:
            return exr_target(path, self.cfg.stored_q)
        except SogtError:
            if not path.exists():
                raise SogtError(f"missing target {path}: run `sogt targets` on this split first") from None
            raise

    def __getitem__(self, index: int) -> list[dict]:
        scene_dir, im_id, chosen = self.images[index]
        frame = self._scene(scene_dir).frame(im_id)
        rgb = read_rgb(rgb_path(Path(scene_dir), im_id))
        return [self.table.sample(rgb, frame.K, frame.instances[gt_id].R, frame.instances[gt_id].t, bbox,
                                  self.target(scene_dir, im_id, gt_id), (frame.scene_id, im_id, gt_id, obj_id),
                                  self.seed, self.epoch, self.cfg)
                for gt_id, obj_id, bbox in chosen]


class ShardDataset(torch.utils.data.IterableDataset):
    """Images from sogt's webdataset shards (`shard-%06d.tar`, sogt target layout); each item
    is the list of samples of one image's instances, as in SceneDataset.

    Shards are split across DDP ranks and DataLoader workers by webdataset; within a shard
    the order is the shard's, so a run is reproducible for a given world size and worker count.
    """

    def __init__(self, shards: list[str], table: ObjectTable, cfg: SampleConfig = SampleConfig(),
                 visib_min: float = VISIB_FRACT_MIN, seed: int = 0):
        self.shards = [str(s) for s in shards]
        if not self.shards:
            raise SogtError("no shards given")
        self.table, self.cfg, self.visib_min, self.seed = table, cfg, visib_min, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self):
        import webdataset as wds

        pipeline = wds.WebDataset(self.shards, shardshuffle=False, nodesplitter=wds.split_by_node,
                                  workersplitter=wds.split_by_worker, empty_check=False)
        with tempfile.TemporaryDirectory(prefix="sogt-exr-") as tmp:
            for record in pipeline:
                samples = list(self._instances(record, Path(tmp)))
                if samples:
                    yield samples

    def _instances(self, record: dict, tmp: Path):
        scene_id, im_id = (int(a) for a in record["__key__"].split("_"))
        rgb_key = next(k for k in record if k.startswith("rgb."))
        cam = json.loads(record["camera.json"])
        gts = json.loads(record["gt.json"])
        infos = json.loads(record["gt_info.json"])
        K = check_intrinsics(cam["cam_K"])
        rgb = None
        for gt_id, (gt, info) in enumerate(zip(gts, infos)):
            obj_id = int(gt["obj_id"])
            member = f"target_{gt_id:06d}.exr"
            if obj_id not in self.table.obj_ids or info["visib_fract"] < self.visib_min or member not in record:
                continue
            if rgb is None:
                rgb = read_rgb(record[rgb_key])
            # OpenEXR reads from files only.
            path = tmp / f"{os.getpid()}.exr"
            path.write_bytes(record[member])
            R, t = check_pose(gt["cam_R_m2c"], gt["cam_t_m2c"])
            yield self.table.sample(rgb, K, R, t, info["bbox_visib"], exr_target(path, self.cfg.stored_q),
                                    (scene_id, im_id, gt_id, obj_id), self.seed, self.epoch, self.cfg)

