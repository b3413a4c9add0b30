"""Every name in a dataset that sogt writes or reads, in one place (as bop_toolkit's
dataset_params.py): folders, scene files, image files, the target files of both layouts,
webdataset shards and their member names. Writers and readers both take them from here.

DATASET/
  camera.json, models/obj_{obj:06d}.ply, models/models_info.json
  SPLIT/{scene:06d}/scene_gt.json, scene_camera.json, scene_gt_info.json, scene_gt_coco.json,
      rgb/{im:06d}.jpg|png (or gray/), depth/{im:06d}.png,
      mask/{im:06d}_{gt:06d}.png, mask_visib/{im:06d}_{gt:06d}.png,
      targets/{im:06d}_{gt:06d}.exr                     (layout sogt)
  SPLIT/xyz_crop/{scene:06d}/{im:06d}_{gt:06d}-xyz.pkl   (layout sopose)
  SPLIT/Q0/{scene:06d}/{im:06d}_{gt:06d}-Q0.pkl
  wds/shard-{scene:06d}.tar, wds/key_to_shard.json
"""

from __future__ import annotations

from pathlib import Path

CAMERA = "camera.json"
MODELS = "models"
MODELS_EVAL = "models_eval"  # BOP's models for evaluation (bop_toolkit scores with these)
MODELS_INFO = "models_info.json"
MESH_SUFFIXES = (".ply", ".obj")

SCENE_GT = "scene_gt.json"
SCENE_CAMERA = "scene_camera.json"
SCENE_GT_INFO = "scene_gt_info.json"
SCENE_GT_COCO = "scene_gt_coco.json"
# A render's scene is complete when all of these are in place (written last: scene_gt).
SCENE_FILES = (SCENE_CAMERA, SCENE_GT_INFO, SCENE_GT_COCO, SCENE_GT)

RGB_DIRS = ("rgb", "gray")
RGB_FORMATS = ("jpg", "png")
DEPTH_DIR = "depth"
# BOP's two kinds of instance mask: the whole silhouette, and its visible part.
MASK_FULL, MASK_VISIB = "mask", "mask_visib"
MASK_KINDS = (MASK_FULL, MASK_VISIB)
TARGETS_DIR = "targets"
XYZ_DIR = "xyz_crop"
Q0_DIR = "Q0"
TARGETS_REPORT = "targets_report.json"
# Per-drop fragments of a scene's JSON files while it renders.
PARTS = ".parts"

WDS_DIR = "wds"
KEY_TO_SHARD = "key_to_shard.json"
SHARDS_INFO = "shards.json"  # wds/'s owner: the split its shards copy, and their targets' layout
SHARDS_LOCK = ".sogt-shards.lock"  # in wds/, held by whatever writes or removes shards
# OUT/sogt_render.json: the settings that decide a render's bytes (docs/reliability.md).
RENDER_MANIFEST = "sogt_render.json"
_RENDER_LOCK = ".sogt-render-{k}-of-{n}.lock"
# Held by a shard while it writes OUT's shared files (the manifest, models/, camera.json,
# key_to_shard.json), which every shard writes alike.
SHARED_LOCK = ".sogt-render-shared.lock"
TARGETS_LOCK = ".sogt-targets.lock"

# BOP's split folders; a render writes (and the other commands read) DEFAULT_SPLIT.
SPLITS = ("train", "train_pbr", "val", "test")
DEFAULT_SPLIT = "train_pbr"

# Target layouts: sogt's EXRs, SO-Pose's/GDR-Net's pickles, or both (a trainer reads one).
LAYOUT_SOGT, LAYOUT_SOPOSE, BOTH = "sogt", "sopose", "both"
TRAIN_LAYOUTS = (LAYOUT_SOGT, LAYOUT_SOPOSE)
LAYOUTS = (*TRAIN_LAYOUTS, BOTH)
# What a render writes: BOP scene folders, webdataset shards, or both.
FORMAT_BOP, FORMAT_WDS = "bop", "wds"
OUTPUT_FORMATS = (FORMAT_BOP, FORMAT_WDS, BOTH)


def has_shards(fmt: str) -> bool:
    """Whether a render of OUTPUT_FORMATS `fmt` writes webdataset shards."""
    return fmt in (FORMAT_WDS, BOTH)


def has_exr(layout: str) -> bool:
    return layout in (LAYOUT_SOGT, BOTH)


def has_pickles(layout: str) -> bool:
    return layout in (LAYOUT_SOPOSE, BOTH)


def render_lock(k: int, n: int) -> str:
    """The lock file name of shard k/N of a render (in OUT)."""
    return _RENDER_LOCK.format(k=int(k), n=int(n))


def render_lock_glob() -> str:
    return _RENDER_LOCK.format(k="*", n="*")


def parse_render_lock(name: str) -> tuple[int, int] | None:
    """(k, N) of a render lock file name, or None."""
    head, tail = _RENDER_LOCK.split("{k}")[0], _RENDER_LOCK.split("{n}")[1]
    if not (name.startswith(head) and name.endswith(tail)):
        return None
    k, sep, n = name[len(head):len(name) - len(tail)].partition("-of-")
    if not (sep and _ascii_digits(k) and _ascii_digits(n)) or render_lock(int(k), int(n)) != name:
        return None  # only the names render_lock writes
    return int(k), int(n)


def _ascii_digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def is_split_name(name: str) -> bool:
    """Whether a split name is one folder name (train_pbr, test, ...), not a path."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name


def scene_name(scene_id: int) -> str:
    return f"{int(scene_id):06d}"


def scene_dir(split_path: str | Path, scene_id: int) -> Path:
    return Path(split_path) / scene_name(scene_id)


MAX_SCENE_ID = 999999  # scene folders have six digits


def is_scene_name(name: str) -> bool:
    return len(name) == 6 and _ascii_digits(name)


def eval_models_dir(dataset_dir: str | Path) -> Path:
    """The models a dataset's scores are computed with: models_eval/ where BOP ships it, else models/."""
    evaluation = Path(dataset_dir) / MODELS_EVAL
    return evaluation if evaluation.is_dir() else Path(dataset_dir) / MODELS


def mesh_path(models_dir: str | Path, obj_id: int, suffix: str = ".ply") -> Path:
    return Path(models_dir) / f"obj_{int(obj_id):06d}{suffix}"


def mesh_obj_id(path: Path) -> int | None:
    """The obj_id of a models/ file named obj_XXXXXX.ply|obj, else None."""
    stem = path.stem
    if path.suffix.lower() in MESH_SUFFIXES and stem.startswith("obj_") and _ascii_digits(stem[4:]):
        return int(stem[4:])
    return None


def rgb_path(scene: str | Path, im_id: int, fmt: str) -> Path:
    return Path(scene) / "rgb" / f"{int(im_id):06d}.{fmt}"


def find_rgb(scene: str | Path, im_id: int) -> Path | None:
    """The image file of im_id (rgb/ or gray/, .jpg or .png), or None."""
    for folder in RGB_DIRS:
        for fmt in RGB_FORMATS:
            path = Path(scene) / folder / f"{int(im_id):06d}.{fmt}"
            if path.is_file():
                return path
    return None


def depth_path(scene: str | Path, im_id: int) -> Path:
    return Path(scene) / DEPTH_DIR / f"{int(im_id):06d}.png"


def instance_name(im_id: int, gt_id: int) -> str:
    return f"{int(im_id):06d}_{int(gt_id):06d}"


def mask_name(im_id: int, gt_id: int) -> str:
    return f"{instance_name(im_id, gt_id)}.png"


def mask_path(scene: str | Path, im_id: int, gt_id: int, kind: str = "mask_visib") -> Path:
    return Path(scene) / kind / mask_name(im_id, gt_id)


def target_exr_path(scene: str | Path, im_id: int, gt_id: int) -> Path:
    return Path(scene) / TARGETS_DIR / f"{instance_name(im_id, gt_id)}.exr"


def xyz_pkl_path(split_path: str | Path, scene_id: int, im_id: int, gt_id: int) -> Path:
    return Path(split_path) / XYZ_DIR / scene_name(scene_id) / f"{instance_name(im_id, gt_id)}-xyz.pkl"


def q0_pkl_path(split_path: str | Path, scene_id: int, im_id: int, gt_id: int) -> Path:
    return Path(split_path) / Q0_DIR / scene_name(scene_id) / f"{instance_name(im_id, gt_id)}-Q0.pkl"


def target_paths(split_path: str | Path, scene_id: int, im_id: int, gt_id: int, layout: str) -> list[Path]:
    """The files one instance's targets occupy in `layout`."""
    paths = []
    if has_exr(layout):
        paths.append(target_exr_path(scene_dir(split_path, scene_id), im_id, gt_id))
    if has_pickles(layout):
        paths += [xyz_pkl_path(split_path, scene_id, im_id, gt_id), q0_pkl_path(split_path, scene_id, im_id, gt_id)]
    return paths


def target_dirs(split_path: str | Path, scene_id: int, layout: str) -> list[Path]:
    """The folders a scene's targets go to in `layout`."""
    dirs = []
    if has_exr(layout):
        dirs.append(scene_dir(split_path, scene_id) / TARGETS_DIR)
    if has_pickles(layout):
        dirs += [Path(split_path) / XYZ_DIR / scene_name(scene_id), Path(split_path) / Q0_DIR / scene_name(scene_id)]
    return dirs


def scene_subdirs(scene: str | Path) -> list[Path]:
    """The folders inside a rendered scene folder (for clearing a killed run's temporaries)."""
    scene = Path(scene)
    return [scene] + [scene / d for d in ("rgb", DEPTH_DIR, *MASK_KINDS, TARGETS_DIR, PARTS)]


def fragment_path(scene: str | Path, drop_in_scene: int) -> Path:
    return Path(scene) / PARTS / f"{int(drop_in_scene):04d}.json"


# Webdataset shards: one per scene folder, members KEY.EXT as in BOP-imagewise.
SHARD_SUFFIX = ".tar"


def shard_name(scene_id: int) -> str:
    return f"shard-{int(scene_id):06d}{SHARD_SUFFIX}"


SHARD_GLOB = f"shard-*{SHARD_SUFFIX}"  # matches every shard_name


def image_key(scene_id: int, im_id: int) -> str:
    return f"{int(scene_id):06d}_{int(im_id):06d}"


def parse_key(key: str) -> tuple[int, int] | None:
    """(scene_id, im_id) of a KEY, or None if it is not one."""
    scene, sep, im = key.partition("_")
    if sep and is_scene_name(scene) and len(im) == 6 and _ascii_digits(im):
        return int(scene), int(im)
    return None


# Member suffixes (after "KEY."): the image's files and JSON entries, then per instance.
RGB_MEMBER = "rgb"  # + "." + the image's suffix: rgb.jpg or rgb.png
DEPTH_MEMBER = "depth.png"
CAMERA_MEMBER = "camera.json"
GT_MEMBER = "gt.json"
GT_INFO_MEMBER = "gt_info.json"
MASK_MEMBERS = {kind: f"{kind}.json" for kind in MASK_KINDS}


def target_member(gt_id: int) -> str:
    return f"target_{int(gt_id):06d}.exr"


def xyz_member(gt_id: int) -> str:
    return f"xyz_{int(gt_id):06d}.pkl"


def q0_member(gt_id: int) -> str:
    return f"q0_{int(gt_id):06d}.pkl"


def is_target_member(suffix: str) -> bool:
    """Whether a member suffix is one of an instance's targets (either layout)."""
    digits = suffix.partition(".")[0].partition("_")[2]
    return _ascii_digits(digits) and suffix in (target_member(int(digits)), xyz_member(int(digits)), q0_member(int(digits)))


def member_name(key: str, suffix: str) -> str:
    return f"{key}.{suffix}"


def split_member(name: str) -> tuple[str, str]:
    """(KEY, suffix) of a member name: the key ends at the first dot, as in webdataset."""
    key, _, suffix = name.partition(".")
    return key, suffix
