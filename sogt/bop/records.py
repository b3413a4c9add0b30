"""The JSON records of a BOP dataset, declared once: what sogt writes and what it reads.

BOP's files are open formats: keys sogt does not use (scene_camera's cam_R_w2c, elev, mode...)
are allowed. sogt's own files inside a dataset (a render's per-drop fragments, the targets
report) refuse unknown keys. Units: millimetres, pixels; rotations row-major.
Checks that need the values together (a rotation being one, a camera per image, one gt_info
entry per instance) belong to the readers; these declarations hold each value's type and range.
"""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
import numpy as np

from ..schema import (Count, Finite, Fraction, Id, NonNegative, OpenRecord, Positive, Record, Schema,
                      Whole, numbers)
from . import paths

# A whole-pixel box [x, y, w, h] (BOP: x, y of the top-left corner; w, h >= 0; -1s when empty).
Box = Annotated[list[Whole], msgspec.Meta(min_length=4, max_length=4)]
MAX_IMAGE_SIDE = 1 << 16
Side = Annotated[int, msgspec.Meta(ge=1, le=MAX_IMAGE_SIDE)]


class GtInstance(OpenRecord):
    """scene_gt.json, one instance: the model-to-camera pose (R row-major, t in mm)."""

    cam_R_m2c: numbers(9)
    cam_t_m2c: numbers(3)
    obj_id: Id


class SceneCamera(OpenRecord):
    """scene_camera.json, one image: the intrinsics K (row-major, pixels) and mm per depth unit."""

    cam_K: numbers(9)
    depth_scale: Positive = 1.0


class GtInfo(OpenRecord):
    """scene_gt_info.json, one instance: boxes and pixel counts (bop_toolkit's calc_gt_info.py)."""

    bbox_obj: Box
    bbox_visib: Box
    px_count_all: Count
    px_count_valid: Count
    px_count_visib: Count
    visib_fract: Fraction


class CameraFile(OpenRecord):
    """DATASET/camera.json: the dataset's intrinsics and image size (all optional in sogt's reading)."""

    width: Side | None = None
    height: Side | None = None
    fx: Positive | None = None
    fy: Positive | None = None
    cx: Finite | None = None
    cy: Finite | None = None
    depth_scale: Positive | None = None


class ContinuousSymmetry(OpenRecord):
    """A rotation symmetry about `axis` (not all zero) through `offset` (mm)."""

    axis: numbers(3)
    offset: numbers(3)

    def __post_init__(self):
        if not any(self.axis):
            raise ValueError("axis must not be all zero")


class ModelInfo(OpenRecord):
    """models_info.json, one object: the cuboid Ω (min_*, size_*, mm), the diameter (mm) and
    the symmetries (4x4 row-major rigid motions, mm; continuous axes)."""

    diameter: Positive
    min_x: Finite
    min_y: Finite
    min_z: Finite
    size_x: NonNegative
    size_y: NonNegative
    size_z: NonNegative
    symmetries_discrete: list[numbers(16)] = []
    symmetries_continuous: list[ContinuousSymmetry] = []

    def __post_init__(self):
        for k, m in enumerate(self.symmetries_discrete):
            problem = rigid_motion_problem(np.array(m, np.float64).reshape(4, 4))
            if problem:
                raise ValueError(f"symmetries_discrete[{k}] {problem}")


# BOP's files give symmetries to 6 decimals: their rotations are orthonormal to about 1e-5.
RIGID_TOLERANCE = 1e-3


def rigid_motion_problem(m: np.ndarray) -> str | None:
    """Why a 4x4 matrix is not a rigid motion [R t; 0 0 0 1] with R a rotation (None if it is)."""
    if np.abs(m[3] - (0, 0, 0, 1)).max() > 1e-9:
        return "must end with the row 0 0 0 1"
    R = m[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > RIGID_TOLERANCE or abs(np.linalg.det(R) - 1) > RIGID_TOLERANCE:
        return "is not a rigid motion: its 3x3 part must be a rotation (orthonormal, determinant +1)"
    return None


SCENE_GT = Schema(paths.SCENE_GT, dict[Id, list[GtInstance]], ("image", "gt"))
SCENE_CAMERA = Schema(paths.SCENE_CAMERA, dict[Id, SceneCamera], ("image",))
SCENE_GT_INFO = Schema(paths.SCENE_GT_INFO, dict[Id, list[GtInfo]], ("image", "gt"))
MODELS_INFO = Schema(paths.MODELS_INFO, dict[Id, ModelInfo], ("obj",))
CAMERA = Schema(paths.CAMERA, CameraFile)
IMAGE_SIZE = Schema("image size", tuple[Side, Side])  # (width, height)
# One image's share of each, as a webdataset shard's KEY.camera.json, KEY.gt.json, KEY.gt_info.json.
IMAGE_CAMERA = Schema("camera member", SceneCamera)
IMAGE_GT = Schema("gt member", list[GtInstance], ("gt",))
IMAGE_GT_INFO = Schema("gt_info member", list[GtInfo], ("gt",))


class Rle(OpenRecord):
    """An uncompressed COCO run-length mask (bop_toolkit's pycoco_utils): runs alternating
    from 0 over the column-major pixels of a size [h, w] image."""

    counts: list[Count]
    size: Annotated[list[Side], msgspec.Meta(min_length=2, max_length=2)]

    def __post_init__(self):
        if sum(self.counts) != self.size[0] * self.size[1]:
            raise ValueError(f"counts cover {sum(self.counts)} pixels, not the {self.size[0]} x {self.size[1]} of size")


# A shard's KEY.mask.json and KEY.mask_visib.json: {gt_id: RLE}.
IMAGE_MASKS = Schema("mask member", dict[Id, Rle], ("gt",))


class CocoImage(Record):
    id: Id
    file_name: str
    width: Side
    height: Side


class CocoAnnotation(Record):
    """One visible instance of scene_gt_coco.json (bop_toolkit's calc_gt_coco.py)."""

    id: Id
    image_id: Id
    category_id: Id
    iscrowd: Annotated[int, msgspec.Meta(ge=0, le=1)]
    area: Count
    bbox: Box
    segmentation: Rle
    width: Side
    height: Side
    ignore: bool


class CocoCategory(Record):
    id: Id
    name: str
    supercategory: str


class CocoFile(OpenRecord):
    """scene_gt_coco.json: the scene's visible instances in COCO's format."""

    info: dict[str, Any]
    licenses: list[Any]
    categories: list[CocoCategory]
    images: list[CocoImage]
    annotations: list[CocoAnnotation]


SCENE_GT_COCO = Schema(paths.SCENE_GT_COCO, CocoFile)


class Fragment(Record):
    """A render's share of one drop in a scene's .parts/ (sogt's; merged into the scene files)."""

    scene_gt: dict[Id, list[GtInstance]]
    scene_camera: dict[Id, SceneCamera]
    scene_gt_info: dict[Id, list[GtInfo]]
    coco_images: list[CocoImage]
    coco_annotations: list[CocoAnnotation]


FRAGMENT = Schema("render fragment", Fragment)


class TargetEntry(Record):
    """One instance in targets_report.json's lists: which, and the outcome's figures."""

    scene_id: Id
    im_id: Id
    gt_id: Id
    obj_id: Id
    iou: Fraction | None = None
    problem: str | None = None


class TargetsReport(Record):
    """SPLIT/targets_report.json (sogt's): the settings that decide the targets' bytes, the
    run's figures, its findings (ENTRY_KINDS) and the images whose outcome it holds."""

    settings: dict[str, Any]
    done: dict[Id, list[Id]]
    errors: list[TargetEntry]
    low_iou: list[TargetEntry]
    no_pixels: list[TargetEntry]
    images: Count = 0
    skipped_done: Count = 0
    instances: Count = 0
    seconds: NonNegative = 0.0
    images_per_s: NonNegative = 0.0
    first_image_s: NonNegative = 0.0
    steady_images_per_s: NonNegative = 0.0
    visibility: str = ""
    silhouette_iou_min: Fraction = 0.0
    silhouettes_checked: Count = 0


TARGETS_REPORT = Schema(paths.TARGETS_REPORT, TargetsReport)
RENDER_MANIFEST = Schema(paths.RENDER_MANIFEST, dict[str, Any])
KEY_TO_SHARD = Schema(paths.KEY_TO_SHARD, dict[str, Id])  # {KEY: the scene id of its shard}


class ShardsInfo(Record):
    """DATASET/wds/shards.json (sogt's): the split whose scene folders the shards are copies
    of, and the layout of the targets they hold."""

    split: str
    layout: str


SHARDS_INFO = Schema(paths.SHARDS_INFO, ShardsInfo)



# The builders of the entries above, for every writer (the renderer, the test-data builder).

def gt_entry(R: np.ndarray, t: np.ndarray, obj_id: int) -> dict:
    """A scene_gt.json instance: R (3, 3) and t (3,) mm model-to-camera."""
    return {"cam_R_m2c": np.asarray(R, float).ravel().tolist(), "cam_t_m2c": np.asarray(t, float).tolist(),
            "obj_id": int(obj_id)}


def camera_entry(K: np.ndarray, depth_scale: float, R_w2c: np.ndarray | None = None,
                 t_w2c: np.ndarray | None = None) -> dict:
    """A scene_camera.json image: K (3, 3) pixels, mm per depth unit, and the world-to-camera
    pose (R, t mm) where there is a world."""
    entry = {"cam_K": np.asarray(K, float).ravel().tolist(), "depth_scale": float(depth_scale)}
    if R_w2c is not None:
        entry.update(cam_R_w2c=np.asarray(R_w2c, float).ravel().tolist(), cam_t_w2c=np.asarray(t_w2c, float).tolist())
    return entry


def camera_file(K: np.ndarray, width: int, height: int, depth_scale: float) -> dict:
    """DATASET/camera.json from K (3, 3) and the image size."""
    return {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "fx": float(K[0, 0]), "fy": float(K[1, 1]),
            "width": int(width), "height": int(height), "depth_scale": float(depth_scale)}


def empty_fragment() -> dict:
    """A drop's fragment (`Fragment`, plain) before its images are added."""
    return {name: ([] if name.startswith("coco_") else {}) for name in Fragment.__struct_fields__}


def add_frame(fragment: dict, im_id: int, scene_gt: list, scene_camera: dict, scene_gt_info: list,
              coco_image: dict, coco_annotations: list) -> None:
    """Add one image's entries (gt_entry list, camera_entry, GtInfo list, COCO image and
    annotations) to a drop's plain fragment."""
    key = str(int(im_id))
    fragment["scene_gt"][key] = scene_gt
    fragment["scene_camera"][key] = scene_camera
    fragment["scene_gt_info"][key] = scene_gt_info
    fragment["coco_images"].append(coco_image)
    fragment["coco_annotations"] += coco_annotations


def merge_fragments(fragments: list[dict]) -> Fragment:
    """A scene's drops' plain fragments as one Fragment of plain entries, in drop order."""
    merged = empty_fragment()
    for fragment in fragments:
        for name, entries in fragment.items():
            if isinstance(entries, list):
                merged[name] += entries
            else:
                merged[name].update(entries)
    return Fragment(**merged)
