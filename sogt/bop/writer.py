"""Writers for BOP scene-wise output: models, images, masks, per-drop fragments and the
scene JSON files merged from them (scene_gt, scene_camera, scene_gt_info, scene_gt_coco).

A scene folder being rendered holds one fragment per finished drop in `.parts/`. It is
complete once its four JSON files are written (scene_gt.json last) and `.parts/` has been
retired by one rename, so a kill at any point leaves either a complete scene or one whose
fragments are all still there to merge again.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ..errors import SogtError
from ..fileio import remove_stale_temporaries, write_bytes
from . import paths, records
from .rle import binary_mask_to_rle

IMAGES_PER_SCENE = 1000
DEPTH_SCALES = (0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
RETIRED_PARTS = paths.PARTS + ".merged"


def write_models(models_dir: Path, objects: dict) -> None:
    """BOP models/: obj_XXXXXX.ply (mm, with vertex colours when the object has them) and
    models_info.json."""
    import trimesh

    models_dir = Path(models_dir)
    for obj_id, obj in sorted(objects.items()):
        mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
        if obj.vertex_colors is not None:
            mesh.visual = trimesh.visual.ColorVisuals(
                mesh, vertex_colors=np.round(obj.vertex_colors * 255).astype(np.uint8))
        data = mesh.export(file_type="ply", encoding="binary")  # as BOP ships them; 10x faster to load
        write_bytes(paths.mesh_path(models_dir, obj_id), data.encode() if isinstance(data, str) else data)
    records.MODELS_INFO.write(models_dir / paths.MODELS_INFO, {str(i): objects[i].info for i in sorted(objects)})


def depth_scale_for(max_depth_mm: float) -> float:
    """The finest BOP depth_scale (mm per unit) at which uint16 holds `max_depth_mm` unclipped."""
    for scale in DEPTH_SCALES:
        if max_depth_mm / scale <= 65535:
            return scale
    raise SogtError(f"depth {max_depth_mm:.0f} mm does not fit a uint16 image at any depth_scale")


def encode_png(image: np.ndarray) -> bytes:
    return iio.imwrite("<bytes>", image, extension=".png")


def encode_rgb(image: np.ndarray, fmt: str) -> bytes:
    if fmt == "png":
        return encode_png(image)
    return iio.imwrite("<bytes>", image, extension=".jpg", quality=95)


def write_rgb(scene_dir: Path, im_id: int, rgb: np.ndarray, rgb_format: str) -> None:
    """rgb/ file of one image, written atomically."""
    write_bytes(paths.rgb_path(scene_dir, im_id, rgb_format), encode_rgb(rgb, rgb_format))


def write_gt_images(scene_dir: Path, im_id: int, depth_mm: np.ndarray, depth_scale: float, masks_full: list,
                    masks_visib: list) -> None:
    """depth/, mask/ and mask_visib/ files of one image, each written atomically."""
    depth = np.round(depth_mm / depth_scale).astype(np.uint16)
    write_bytes(paths.depth_path(scene_dir, im_id), encode_png(depth))
    for gt_id, (full, visib) in enumerate(zip(masks_full, masks_visib)):
        write_bytes(paths.mask_path(scene_dir, im_id, gt_id, paths.MASK_FULL), encode_png(full.astype(np.uint8) * 255))
        write_bytes(paths.mask_path(scene_dir, im_id, gt_id, paths.MASK_VISIB),
                    encode_png(visib.astype(np.uint8) * 255))


def coco_entries(im_id: int, obj_ids: list, masks_visib: list, infos: list, width: int, height: int,
                 rgb_name: str, first_ann_id: int) -> tuple[dict, list]:
    """The COCO image and annotations of one image, as bop_toolkit's calc_gt_coco.py makes them
    (segmentation: the visible mask as uncompressed RLE, bbox: bbox_visib)."""
    image = {"id": im_id, "file_name": rgb_name, "width": width, "height": height}
    anns = []
    for k, (obj_id, visib, info) in enumerate(zip(obj_ids, masks_visib, infos)):
        if info["px_count_visib"] == 0:
            continue
        anns.append({
            "id": first_ann_id + k, "image_id": im_id, "category_id": int(obj_id), "iscrowd": 0,
            "area": int(info["px_count_visib"]), "bbox": info["bbox_visib"],
            "segmentation": binary_mask_to_rle(visib), "width": width, "height": height,
            "ignore": bool(info["visib_fract"] < 0.1),
        })
    return image, anns


def write_fragment(scene_dir: Path, drop_in_scene: int, fragment: dict) -> None:
    """One drop's share of the scene JSON files; written last, so it marks the drop done."""
    records.FRAGMENT.write(paths.fragment_path(scene_dir, drop_in_scene), fragment, indent=None)


def scene_complete(scene_dir: Path) -> bool:
    """Whether a rendered scene folder holds all of its files (see the module's docstring)."""
    scene_dir = Path(scene_dir)
    return all((scene_dir / name).is_file() for name in paths.SCENE_FILES) and not (scene_dir / paths.PARTS).exists()


def missing_drops(scene_dir: Path, n_drops: int) -> list[int]:
    """The drops (indices inside the scene) of an incomplete scene folder with no fragment."""
    return [d for d in range(n_drops) if not paths.fragment_path(scene_dir, d).is_file()]


def clear_killed_writes(scene_dir: Path) -> None:
    """Remove what a killed run leaves of a scene: temporaries (in the scene folder and in its
    target folders of either layout) and retired fragments."""
    scene_dir = Path(scene_dir)
    for folder in paths.scene_subdirs(scene_dir) + paths.target_dirs(scene_dir.parent, int(scene_dir.name), paths.BOTH):
        if folder.is_dir():
            remove_stale_temporaries(folder)
    shutil.rmtree(scene_dir / RETIRED_PARTS, ignore_errors=True)


def merge_scene(scene_dir: Path, n_drops: int, object_names: dict) -> None:
    """Write the scene's JSON files from the drops' fragments (scene_gt.json last); the
    fragments stay until `retire_fragments`."""
    scene_dir = Path(scene_dir)
    merged = records.merge_fragments([records.FRAGMENT.read(paths.fragment_path(scene_dir, d), plain=True)
                                      for d in range(n_drops)])
    coco = {
        "info": {"description": "sogt render", "version": "1.0"}, "licenses": [],
        "categories": [{"id": i, "name": str(name), "supercategory": "object"} for i, name in sorted(object_names.items())],
        "images": merged.coco_images, "annotations": merged.coco_annotations,
    }
    records.SCENE_GT_COCO.write(scene_dir / paths.SCENE_GT_COCO, coco, indent=None)
    records.SCENE_CAMERA.write(scene_dir / paths.SCENE_CAMERA, merged.scene_camera)
    records.SCENE_GT_INFO.write(scene_dir / paths.SCENE_GT_INFO, merged.scene_gt_info)
    records.SCENE_GT.write(scene_dir / paths.SCENE_GT, merged.scene_gt)


def retire_fragments(scene_dir: Path) -> None:
    """Mark a merged scene complete: move `.parts/` aside in one rename, then delete it."""
    scene_dir = Path(scene_dir)
    retired = scene_dir / RETIRED_PARTS
    shutil.rmtree(retired, ignore_errors=True)
    with contextlib.suppress(FileNotFoundError):
        os.rename(scene_dir / paths.PARTS, retired)
    shutil.rmtree(retired, ignore_errors=True)
