"""torch datasets over BOP scene-wise folders and sogt's webdataset shards.

Both yield, per image, the samples of its object instances (visib_fract above a threshold), zoomed in and
augmented by `sample.make_sample`. Randomness comes from numpy Generators seeded with
(seed, epoch, scene_id, im_id, gt_id), so a sample is the same whichever worker builds it and
however many workers there are.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..bop import paths, records
from ..bop.scenewise import SceneReader, image_frame, scene_dirs, read_rgb, rgb_file, split_dir
from ..bop.sopose import pickle_targets, sopose_target
from ..bop.targets_exr import read_target_exr
from ..bop.wds import check_shard, read_shard
from ..catalog.objectset import load_models_dir
from ..errors import SogtError
from ..gt.targets import InstanceTargets
from .sample import SampleConfig, SampleObject, make_sample, region_centers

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

    def sample(self, rgb, K, pose: tuple, bbox, target: InstanceTargets, ids: tuple, draw: tuple[int, int],
               cfg: SampleConfig) -> dict:
        """make_sample for one instance, with its own generator from draw = (seed, epoch) and
        its ids (scene_id, im_id, gt_id, obj_id), plus obj_index, its box and ids."""
        scene_id, im_id, gt_id, obj_id = ids
        k = self.index(obj_id)
        rng = np.random.default_rng([*draw, scene_id, im_id, gt_id])
        obj = SampleObject(self.box_min[k], self.box_min[k] + self.box_size[k], self.regions[k])
        out = make_sample(rgb, K, pose, bbox, target, obj, rng, cfg)
        out["obj_index"] = np.int64(k)
        out["box_min"] = self.box_min[k].astype(np.float32)
        out["box_size"] = self.box_size[k].astype(np.float32)
        out["ids"] = np.array(ids, np.int64)
        return out


def exr_target(path: Path, with_q: bool = False) -> InstanceTargets:
    """Targets from a sogt EXR; Q0 and its validity only when with_q (they are otherwise
    recomputed from P0, and not reading them saves a fifth of the read)."""
    return read_target_exr(path, ("p0", "mask_full", "mask_visib") + (("q6", "valid") if with_q else ()))


class SceneDataset(torch.utils.data.Dataset):
    """Images of a BOP scene-wise split; item i is the list of samples of image i's instances
    (visib_fract >= visib_min), so each RGB image is decoded once for all its objects.

    Targets come from `sogt targets` or `sogt render`: layout 'sogt' (SCENE/targets/*.exr) or
    'sopose' (xyz_crop/ and Q0/ pickles). scenes: restrict to these scene ids.
    """

    def __init__(self, data_dir, split: str, table: ObjectTable, cfg: SampleConfig = SampleConfig(),
                 layout: str = paths.LAYOUT_SOGT, visib_min: float = VISIB_FRACT_MIN, seed: int = 0,
                 scenes: list[int] | None = None):
        self.split_path = split_dir(data_dir, split)
        self.table, self.cfg, self.layout, self.seed = table, cfg, layout, seed
        self.epoch = 0
        self.images = []  # (scene_dir, im_id, [(gt_id, obj_id, bbox_visib), ...])
        for scene_dir in scene_dirs(self.split_path, scenes):
            scene = SceneReader(scene_dir)
            for im_id in scene.im_ids:
                chosen = [(ins.gt_id, ins.obj_id, info.bbox_visib)
                          for ins, info in zip(scene.frame(im_id).instances, scene.gt_info(im_id))
                          if ins.obj_id in table.obj_ids and info.visib_fract >= visib_min]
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

    def target(self, scene_dir: str, im_id: int, gt_id: int, obj_id: int) -> InstanceTargets:
        if self.layout == paths.LAYOUT_SOPOSE:
            return sopose_target(self.split_path, self._scene(scene_dir), im_id, gt_id, obj_id)
        path = paths.target_exr_path(scene_dir, im_id, gt_id)
        try:
            return exr_target(path, self.cfg.stored_q)
        except SogtError:
            if not path.exists():
                raise SogtError(f"missing target {path}: run `sogt targets` on this split first") from None
            raise

    def __getitem__(self, index: int) -> list[dict]:
        scene_dir, im_id, chosen = self.images[index]
        frame = self._scene(scene_dir).frame(im_id)
        rgb = read_rgb(rgb_file(scene_dir, im_id))
        return [self.table.sample(rgb, frame.K, (frame.instances[gt_id].R, frame.instances[gt_id].t), bbox,
                                  self.target(scene_dir, im_id, gt_id, obj_id), (frame.scene_id, im_id, gt_id, obj_id),
                                  (self.seed, self.epoch), self.cfg)
                for gt_id, obj_id, bbox in chosen]


class ShardDataset(torch.utils.data.IterableDataset):
    """Images from sogt's webdataset shards (`shard-%06d.tar`, sogt target layout); each item
    is the list of samples of one image's instances, as in SceneDataset.

    Shards are dealt out to DDP ranks, then to DataLoader workers, as webdataset's
    split_by_node and split_by_worker do; within a shard the order is the shard's, so a run is
    reproducible for a given world size and worker count. Shards are read by `bop.wds`, which
    refuses members that are links or paths.
    """

    def __init__(self, shards: list[str], table: ObjectTable, cfg: SampleConfig = SampleConfig(),
                 visib_min: float = VISIB_FRACT_MIN, seed: int = 0):
        self.shards = [str(s) for s in shards]
        if not self.shards:
            raise SogtError("no shards given")
        for shard in self.shards:  # names, links and truncation, before a run starts
            check_shard(shard)
        self.table, self.cfg, self.visib_min, self.seed = table, cfg, visib_min, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def mine(self) -> list[str]:
        """This rank's and this worker's shards."""
        rank, world = 0, 1
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
        info = torch.utils.data.get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        return self.shards[rank::world][worker::workers]

    def __iter__(self):
        with tempfile.TemporaryDirectory(prefix="sogt-exr-") as tmp:
            for shard in self.mine():
                for key, record in read_shard(shard):
                    samples = list(self._instances(shard, key, record, Path(tmp)))
                    if samples:
                        yield samples

    def _instances(self, shard: str, key: str, record: dict, tmp: Path):
        scene_id, im_id = paths.parse_key(key)
        where = f"{shard} {key}"
        rgb_member = next((k for k in record if k.startswith(paths.RGB_MEMBER + ".")), None)
        needed = (paths.CAMERA_MEMBER, paths.GT_MEMBER, paths.GT_INFO_MEMBER)
        if rgb_member is None or any(m not in record for m in needed):
            raise SogtError(f"{where}: the image lacks one of rgb.*, {', '.join(needed)}")
        cam = records.IMAGE_CAMERA.decode(record[paths.CAMERA_MEMBER], f"{where} {paths.CAMERA_MEMBER}")
        gts = records.IMAGE_GT.decode(record[paths.GT_MEMBER], f"{where} {paths.GT_MEMBER}")
        infos = records.IMAGE_GT_INFO.decode(record[paths.GT_INFO_MEMBER], f"{where} {paths.GT_INFO_MEMBER}")
        try:
            frame = image_frame(scene_id, im_id, cam, gts)
        except SogtError as exc:
            raise SogtError(f"{where}: {exc}") from None
        if len(gts) != len(infos):
            raise SogtError(f"{where}: gt and gt_info list different numbers of instances")
        rgb, visible = None, None
        for ins, info in zip(frame.instances, infos):
            gt_id, obj_id = ins.gt_id, ins.obj_id
            if obj_id not in self.table.obj_ids or info.visib_fract < self.visib_min:
                continue
            exr, xyz, q0 = (paths.target_member(gt_id), paths.xyz_member(gt_id), paths.q0_member(gt_id))
            if exr in record:
                # OpenEXR reads from files only.
                path = tmp / f"{os.getpid()}.exr"
                path.write_bytes(record[exr])
                target = exr_target(path, self.cfg.stored_q)
            elif xyz in record and q0 in record:  # a shard of --layout sopose
                if visible is None:
                    visible = _rle_masks(record.get(paths.MASK_MEMBERS[paths.MASK_VISIB]), f"{where} {paths.MASK_VISIB}")
                if str(gt_id) not in visible:
                    raise SogtError(f"{where}: mask_visib has no mask of gt {gt_id}")
                target = pickle_targets(record[xyz], record[q0], visible[str(gt_id)], gt_id, obj_id,
                                        (f"{where} {xyz}", f"{where} {q0}"))
            else:
                continue
            if rgb is None:
                rgb = read_rgb(record[rgb_member], f"{where} {rgb_member}")
            yield self.table.sample(rgb, frame.K, (ins.R, ins.t), info.bbox_visib, target, (scene_id, im_id, gt_id, obj_id),
                                    (self.seed, self.epoch), self.cfg)


def _rle_masks(data: bytes | None, where: str) -> dict[str, np.ndarray]:
    """{gt_id: (H, W) bool} of a shard's KEY.mask_visib.json (COCO RLE per instance)."""
    from ..bop.rle import rle_to_binary_mask

    return {str(g): rle_to_binary_mask({"counts": r.counts, "size": r.size})
            for g, r in records.IMAGE_MASKS.decode(data or b"{}", where).items()}
