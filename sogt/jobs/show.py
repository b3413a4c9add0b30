"""`sogt show`: PNG contact sheets of a BOP split, to look at the data before training on it.

Each sheet shows, per image: the RGB, the visible masks over it with the projected cuboids Ω,
the depth, P0 as colour (x, y, z normalised to Ω) and Q0 of the x and z planes as colour.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..bop import paths
from ..bop.scenewise import SceneReader, list_scene_dirs, read_rgb, rgb_file, split_dir
from ..bop.targets_exr import read_target_exr
from ..camera import project, transform
from ..catalog.objectset import load_models_dir
from ..errors import SogtError, check_at_least
from ..fileio import write_bytes

_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]
_PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                     [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212],
                     [0, 128, 128], [220, 190, 255], [170, 110, 40], [255, 250, 200], [128, 0, 0]], np.uint8)


def depth_colors(depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: near is bright, far is dark, no depth is black."""
    valid = depth > 0
    out = np.zeros(depth.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [1, 99])
        t = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
        ramp = np.stack([255 * (1 - t) ** 0.8, 200 * (1 - t), 90 + 120 * t], axis=-1)
        out[valid] = ramp[valid].astype(np.uint8)
    return out


def cuboid_corners(box_min: np.ndarray, box_max: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box, in the order _EDGES expects."""
    return np.array([[(box_min, box_max)[i >> 2 & 1][0], (box_min, box_max)[i >> 1 & 1][1],
                      (box_min, box_max)[i & 1][2]] for i in range(8)])


def sheet(scene: SceneReader, im_id: int, objset) -> Image.Image:
    """The contact sheet of one image: 3 x 2 panels at the image's size."""
    rgb = read_rgb(rgb_file(scene.path, im_id))
    H, W = rgb.shape[:2]
    frame = scene.frame(im_id)
    overlay = rgb.astype(np.float32)
    p_img = np.zeros((H, W, 3), np.uint8)
    qx_img = np.zeros((H, W, 3), np.uint8)
    qz_img = np.zeros((H, W, 3), np.uint8)
    boxes, drawn = [], 0
    for ins in frame.instances:
        color = _PALETTE[ins.gt_id % len(_PALETTE)]
        if scene.has_masks(paths.MASK_VISIB):
            visib = scene.mask(im_id, ins.gt_id, paths.MASK_VISIB, (W, H))
            overlay[visib] = 0.45 * overlay[visib] + 0.55 * color
        if ins.obj_id in objset.objects:
            obj = objset[ins.obj_id]
            cam = transform(ins.R, ins.t, cuboid_corners(obj.box_min, obj.box_max))
            if (cam[:, 2] > 0).all():
                boxes.append((project(frame.K, cam), tuple(int(c) for c in color)))
        path = paths.target_exr_path(scene.path, im_id, ins.gt_id)
        if path.exists() and ins.obj_id in objset.objects:
            tg = read_target_exr(path)
            drawn += 1
            if tg.image_size != (W, H):
                raise SogtError(f"target {path} is for {tg.image_size[0]}x{tg.image_size[1]} images, not {W}x{H}")
            obj = objset[ins.obj_id]
            x1, y1, x2, y2 = tg.xyxy
            size = obj.box_max - obj.box_min
            vis = tg.mask_visib
            p = np.clip((tg.p0 - obj.box_min) / size, 0, 1)
            p_img[y1:y2 + 1, x1:x2 + 1][vis] = (p[vis] * 255).astype(np.uint8)
            for img, a, (b, c) in ((qx_img, 0, (1, 2)), (qz_img, 2, (0, 1))):
                ok = vis & tg.valid[..., a]
                q = np.stack([(tg.q6[..., 2 * a] - obj.box_min[b]) / size[b],
                              (tg.q6[..., 2 * a + 1] - obj.box_min[c]) / size[c],
                              np.full(vis.shape, 0.35)], axis=-1)
                img[y1:y2 + 1, x1:x2 + 1][ok] = (np.clip(q[ok], 0, 1) * 255).astype(np.uint8)
    has_depth = (scene.path / paths.DEPTH_DIR).is_dir()
    depth = scene.depth(im_id, size=(W, H)) if has_depth else np.zeros((H, W))
    panels = [rgb, overlay.astype(np.uint8), depth_colors(depth), p_img, qx_img, qz_img]
    titles = ["RGB", "mask_visib + cuboids", "depth", "P0 (xyz in the cuboid)", "Q0 plane x (y, z)", "Q0 plane z (x, y)"]
    # An empty panel says why: a blank one reads as broken targets.
    if not has_depth:
        titles[2] += ": no depth/"
    if not drawn:
        titles[3:] = [t + ": no sogt-layout targets" for t in titles[3:]]
    canvas = Image.new("RGB", (3 * W, 2 * H))
    for k, (panel, title) in enumerate(zip(panels, titles)):
        tile = Image.fromarray(panel)
        draw = ImageDraw.Draw(tile)
        if k == 1:
            for uv, color in boxes:
                for i, j in _EDGES:
                    draw.line([tuple(uv[i]), tuple(uv[j])], fill=color, width=2)
        draw.rectangle([0, 0, 8 * len(title) + 10, 16], fill=(0, 0, 0))
        draw.text((5, 3), title, fill=(255, 255, 255))
        canvas.paste(tile, ((k % 3) * W, (k // 3) * H))
    return canvas


def run_show(dataset_dir: str | Path, split: str = paths.DEFAULT_SPLIT, n: int = 4, out: str | Path | None = None,
             models_dir: str | Path | None = None) -> list[Path]:
    """Write contact sheets of the first n images of the split; returns their paths. Every
    sheet is made before the first is written, so bad input writes none."""
    check_at_least(n=(n, 1))
    dataset_dir = Path(dataset_dir)
    split_path = split_dir(dataset_dir, split)
    out = Path(out) if out else dataset_dir / "sheets"
    if out.exists() and not out.is_dir():
        raise SogtError(f"{out} is a file, not a folder")
    objset = load_models_dir(models_dir or dataset_dir / paths.MODELS)
    sheets = []
    for scene_dir in list_scene_dirs(split_path):
        scene = SceneReader(scene_dir)
        for im_id in scene.im_ids[:n - len(sheets)]:
            buf = io.BytesIO()
            sheet(scene, im_id, objset).save(buf, format="PNG")
            sheets.append((out / f"{paths.image_key(scene.scene_id, im_id)}.png", buf.getvalue()))
        if len(sheets) >= n:
            break
    if not sheets:
        raise SogtError(f"no image in {split_path}")
    for path, data in sheets:
        write_bytes(path, data)
    return [path for path, _ in sheets]
