"""Run a trained SO-Pose network over a split and return BOP estimates.

Boxes come from a detections file (BOP's JSON: scene_id, image_id, category_id, bbox
[x, y, w, h], score) or, without one, from the GT visible boxes with noise (shift and scale
jitter of BOX_NOISE, a stand-in for a detector). A GT box's score is its instance's
visib_fract, so that the scorer, which keeps an object's best-scored estimates up to the
count of its instances with visib_fract >= 0.1 (BOP), keeps those of exactly these.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..bop.scenewise import SceneReader, scene_dirs, read_rgb, rgb_file, split_dir
from ..errors import SogtError
from ..schema import Finite, Id, OpenRecord, Schema, numbers
from ..gt.dzi import zoom_box
from ..progress import progress
from ..train.loop import load_network
from ..train.objective import crop_coords, decode_pose
from ..train.zoom import crop_image, nearest_pixels
from .results import Estimate

BOX_NOISE = 0.1


class Detection(OpenRecord):
    """One entry of a BOP detections JSON (the challenge's 2D detection format; its other
    keys, such as time and segmentation, are not used)."""

    scene_id: Id
    image_id: Id
    category_id: Id
    bbox: numbers(4)
    score: Finite = 1.0

    def __post_init__(self):
        if not (self.bbox[2] > 0 and self.bbox[3] > 0):
            raise ValueError("bbox [x, y, w, h] needs w, h > 0")


DETECTIONS = Schema("detections file", list[Detection], ("detection",))


def read_detections(path) -> list[tuple[tuple[int, int], int, list, float]]:
    """((scene_id, im_id), obj_id, bbox xywh, score) of each detection of a BOP detections
    JSON, every entry checked."""
    return [((d.scene_id, d.image_id), d.category_id, d.bbox, d.score) for d in DETECTIONS.read(path)]


def detection_boxes(scenes: dict, obj_ids: list[int], detections, seed: int):
    """{(scene_id, im_id): [(obj_id, bbox_xywh, score), ...]} from read_detections' list, or
    when it is None from the GT visible boxes with noise, in instance order, scored by their
    visib_fract."""
    boxes: dict = {}
    if detections is not None:
        for key, obj_id, box, score in detections:
            if obj_id in obj_ids and key[0] in scenes:
                boxes.setdefault(key, []).append((obj_id, box, score))
        return boxes
    for scene_id, scene in scenes.items():
        if scene.scene_gt_info is None:
            raise SogtError(f"{scene.path} has no scene_gt_info.json; pass --detections")
        for im_id in scene.im_ids:
            for ins, info in zip(scene.frame(im_id).instances, scene.gt_info(im_id)):
                if ins.obj_id in obj_ids and info.px_count_visib > 0:
                    x, y, w, h = info.bbox_visib
                    rng = np.random.default_rng([seed, scene_id, im_id, ins.obj_id, x, y])
                    s = 1.0 + BOX_NOISE * (2 * rng.random() - 1)
                    dx, dy = BOX_NOISE * (2 * rng.random(2) - 1) * np.array([w, h])
                    box = [x + dx + w * (1 - s) / 2, y + dy + h * (1 - s) / 2, w * s, h * s]
                    boxes.setdefault((scene_id, im_id), []).append((ins.obj_id, box, float(info.visib_fract)))
    return boxes


def predictor(checkpoint, device=None) -> tuple[torch.nn.Module, list[int]]:
    """A checkpoint's network, in eval mode on `device` (default: cuda if there is one), and
    its obj_ids in its order: predict_net's first two arguments."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    net, state = load_network(checkpoint, device)
    return net, [int(i) for i in state["obj_ids"]]


def predict(checkpoint, data_dir, split: str, detections=None, seed: int = 0, device=None,
            scenes: list[int] | None = None, show_progress: bool = True) -> list[Estimate]:
    """Estimates of a checkpoint's network for every box of the split (one per box); scenes:
    only these scene ids."""
    listed = read_detections(detections) if detections is not None else None
    return predict_net(*predictor(checkpoint, device), data_dir, split, listed, seed, scenes, show_progress)


def held_out_scores(data_dir, split: str, scenes: list[int], seed: int = 0):
    """A function (net, obj_ids) -> the overall scores (`score_results`, without VSD) of the
    network on the held-out scenes' GT boxes with noise, as `sogt eval --checkpoint` scores a
    checkpoint: what `sogt train --val-scenes` logs at each checkpoint."""
    from .score import score_results

    def scores(net, obj_ids) -> dict:
        estimates = predict_net(net, obj_ids, data_dir, split, None, seed, scenes, show_progress=False)
        return score_results(estimates, data_dir, split, use_vsd=False, scenes=scenes)["overall"]
    return scores


@torch.no_grad()
def predict_net(net, obj_ids: list[int], data_dir, split: str, listed=None, seed: int = 0,
                scenes: list[int] | None = None, show_progress: bool = True) -> list[Estimate]:
    """Estimates of `net` (obj_ids: its objects, in its order) for every box of the split:
    those of read_detections' `listed`, else the GT boxes with noise."""
    device = next(net.parameters()).device
    training = net.training
    net.eval()
    split_path = split_dir(data_dir, split)
    scenes = {int(p.name): SceneReader(p) for p in scene_dirs(split_path, scenes)}
    boxes = detection_boxes(scenes, obj_ids, listed, seed)
    res_in, res_out = net.cfg.in_res, net.cfg.out_res
    out: list[Estimate] = []
    bar = progress(len(boxes), f"predict {split}", show_progress)
    for (scene_id, im_id), items in sorted(boxes.items()):
        scene = scenes[scene_id]
        rgb = read_rgb(rgb_file(scene.path, im_id))
        K = scene.frame(im_id).K
        height, width = rgb.shape[:2]
        start = time.perf_counter()
        crops, centers, scales, uvs, idx = [], [], [], [], []
        for obj_id, box, _ in items:
            center, scale = zoom_box(box, None, (width, height))
            crops.append(crop_image(rgb, center, scale, res_in))
            uu, vv = nearest_pixels(center, scale, res_out)
            uvs.append(np.stack([uu, vv]))
            centers.append(center)
            scales.append(scale)
            idx.append(obj_ids.index(obj_id))
        b = {
            "rgb": torch.as_tensor(np.stack(crops), device=device),
            "uv": torch.as_tensor(np.stack(uvs), dtype=torch.float32, device=device),
            "center": torch.as_tensor(np.stack(centers), dtype=torch.float32, device=device),
            "scale": torch.as_tensor(scales, dtype=torch.float32, device=device),
            "K": torch.as_tensor(np.repeat(K[None], len(items), 0), dtype=torch.float32, device=device),
        }
        outputs = net(b["rgb"], torch.as_tensor(idx, device=device), crop_coords(b))
        R, t = decode_pose(outputs, b, net.cfg.site_res)
        elapsed = (time.perf_counter() - start) / len(items)
        for k, (obj_id, _, score) in enumerate(items):
            out.append(Estimate(scene_id, im_id, obj_id, score, R[k].double().cpu().numpy(),
                                t[k].double().cpu().numpy() * 1000.0, elapsed))
        bar.update(1)
    bar.close()
    net.train(training)
    return out
