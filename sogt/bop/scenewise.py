"""Reader for BOP scene-wise datasets (train, train_pbr, val, test splits).

Layout (see `paths`): DATASET/SPLIT/{scene:06d}/{scene_gt.json, scene_camera.json,
scene_gt_info.json, rgb/, depth/, mask/, mask_visib/}; depth_png × depth_scale = mm.

A scene's JSON files are checked whole when the scene is opened (types, finiteness, ranges,
one camera per image, rotations), so that a job refuses bad input before it writes anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image

from ..camera import check_intrinsics, check_poses
from ..errors import SogtError
from ..fileio import are_numbers, is_count, is_number, object_problem, read_id_keyed_json, read_json
from . import paths

SPLITS = ("train", "train_pbr", "val", "test")
GT_INFO_KEYS = ("bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract")
MAX_IMAGE_SIDE = 1 << 16


@dataclass
class Instance:
    """One GT instance: gt_id indexes scene_gt's list for the image; R (3, 3), t (3,) mm."""

    gt_id: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray


@dataclass
class Frame:
    """One image: K (3, 3) pixels, depth_scale (mm per depth unit), its GT instances."""

    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float
    instances: list[Instance]


def split_dir(dataset_dir: str | Path, split: str) -> Path:
    """DATASET/SPLIT, or SogtError naming the splits that do exist."""
    dataset_dir = Path(dataset_dir)
    if not dataset_dir.is_dir():
        raise SogtError(f"dataset folder not found: {dataset_dir}")
    path = dataset_dir / split
    if not path.is_dir():
        found = sorted(p.name for p in dataset_dir.iterdir() if p.is_dir() and list_scene_dirs(p))
        raise SogtError(f"split '{split}' not found in {dataset_dir} (found: {', '.join(found) or 'none'})")
    return path


def list_scene_dirs(split_path: str | Path) -> list[Path]:
    """Scene folders (six-digit names holding scene_gt.json) of a split, sorted."""
    split_path = Path(split_path)
    return sorted(
        p for p in split_path.iterdir()
        if p.is_dir() and paths.is_scene_name(p.name) and (p / paths.SCENE_GT).exists()
    )


def check_image_size(width, height, where: str) -> tuple[int, int]:
    """(width, height) as ints, or SogtError unless both are whole numbers in 1..65536."""
    if not all(type(x) is int and 0 < x <= MAX_IMAGE_SIDE for x in (width, height)):
        raise SogtError(f"{where}: width and height must be whole numbers from 1 to {MAX_IMAGE_SIDE}, "
                        f"not {width!r} and {height!r}")
    return width, height


def image_size(dataset_dir: str | Path, scene: "SceneReader | None" = None) -> tuple[int, int]:
    """(width, height) from DATASET/camera.json, else from the first image of `scene`."""
    cam = Path(dataset_dir) / paths.CAMERA
    if cam.exists():
        info = read_json(cam)
        if not isinstance(info, dict):
            raise SogtError(f"{cam} must hold a JSON object")
        if "width" in info or "height" in info:
            return check_image_size(info.get("width"), info.get("height"), str(cam))
    if scene is not None:
        for sub in (*paths.RGB_DIRS, paths.DEPTH_DIR, *paths.MASK_KINDS):
            files = sorted((scene.path / sub).glob("*.*")) if (scene.path / sub).is_dir() else []
            if files:
                try:
                    props = iio.improps(files[0])
                except Exception:
                    raise SogtError(f"cannot read image {files[0]}") from None
                return check_image_size(int(props.shape[1]), int(props.shape[0]), str(files[0]))
    raise SogtError(f"cannot tell the image size: no {cam} with width/height and no images")


class SceneReader:
    """One scene folder: its GT, cameras, gt_info and per-image files, checked on opening.

    scene_gt_info is optional; when present but inconsistent with scene_gt, the problem is
    kept in `gt_info_problem` (jobs that need gt_info raise it, `sogt check` reports it).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.scene_id = int(self.path.name)
        gt_path, cam_path = self.path / paths.SCENE_GT, self.path / paths.SCENE_CAMERA
        scene_gt = read_id_keyed_json(gt_path, "image id")
        cameras = read_id_keyed_json(cam_path, "image id")
        self.im_ids = sorted(scene_gt)
        self._K, self._depth_scale = {}, {}
        for im_id in self.im_ids:
            if im_id not in cameras:
                raise SogtError(f"{cam_path} has no camera for image {im_id}")
            self._K[im_id], self._depth_scale[im_id] = _camera(cameras[im_id], f"{cam_path} image {im_id}")
        self._start, rows = {}, []
        for im_id in self.im_ids:
            entries = scene_gt[im_id]
            if not isinstance(entries, list):
                raise SogtError(f"{gt_path} image {im_id}: must be a list of instances")
            self._start[im_id] = len(rows)
            rows += [_gt_row(e, f"{gt_path} image {im_id} gt {k}") for k, e in enumerate(entries)]
        self._end = {im_id: self._start[im_id] + len(scene_gt[im_id]) for im_id in self.im_ids}
        self._obj_ids = [r[0] for r in rows]
        Rs = np.array([r[1] for r in rows], np.float64).reshape(-1, 3, 3)
        ts = np.array([r[2] for r in rows], np.float64).reshape(-1, 3)
        try:
            self._R, self._t = check_poses(Rs, ts)
        except SogtError as exc:
            bad = _first_bad_pose(Rs, ts)
            im_id = next(i for i in self.im_ids if self._start[i] <= bad < self._end[i])
            raise SogtError(f"{gt_path} image {im_id} gt {bad - self._start[im_id]}: {exc}") from None
        self.gt_info_problem = None
        self.scene_gt_info = None
        info_path = self.path / paths.SCENE_GT_INFO
        if info_path.exists():
            self.scene_gt_info = read_id_keyed_json(info_path, "image id")
            self.gt_info_problem = self._gt_info_problem(info_path)

    @property
    def obj_ids(self) -> set[int]:
        """Every obj_id the scene's GT names."""
        return set(self._obj_ids)

    def n_instances(self, im_id: int) -> int:
        return self._end[im_id] - self._start[im_id]

    def _gt_info_problem(self, info_path: Path) -> str | None:
        for im_id in self.im_ids:
            entries = self.scene_gt_info.get(im_id)
            where = f"{info_path} image {im_id}"
            if not isinstance(entries, list) or len(entries) != self.n_instances(im_id):
                return f"{where}: does not list one entry per GT instance of scene_gt.json"
            for k, entry in enumerate(entries):
                problem = _gt_info_entry_problem(entry)
                if problem:
                    return f"{where} gt {k}: {problem}"
        return None

    def gt_info(self, im_id: int) -> list[dict]:
        """The image's checked scene_gt_info entries; SogtError if the scene has none or they
        do not match scene_gt."""
        if self.scene_gt_info is None:
            raise SogtError(f"{self.path} has no {paths.SCENE_GT_INFO} (run `sogt check`, or re-render)")
        if self.gt_info_problem:
            raise SogtError(self.gt_info_problem)
        return self.scene_gt_info[im_id]

    def frame(self, im_id: int) -> Frame:
        """The image's camera and instances."""
        im_id = int(im_id)
        lo, hi = self._start[im_id], self._end[im_id]
        instances = [Instance(k - lo, self._obj_ids[k], self._R[k], self._t[k]) for k in range(lo, hi)]
        return Frame(self.scene_id, im_id, self._K[im_id], self._depth_scale[im_id], instances)

    def mask_path(self, im_id: int, gt_id: int, kind: str = "mask_visib") -> Path:
        return paths.mask_path(self.path, im_id, gt_id, kind)

    def has_masks(self, kind: str = "mask_visib") -> bool:
        return (self.path / kind).is_dir()

    def mask(self, im_id: int, gt_id: int, kind: str = "mask_visib", size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W) bool mask of one instance; SogtError if it is missing, unreadable or (with
        size = (width, height)) of another size."""
        return read_mask(self.mask_path(im_id, gt_id, kind), size)

    def depth(self, im_id: int, dtype=np.float64) -> np.ndarray:
        """(H, W) depth in mm (0 where invalid), computed in `dtype` (bop_toolkit's scorer
        reads it as float32 times the float32 depth_scale)."""
        path = paths.depth_path(self.path, im_id)
        try:
            raw = iio.imread(path)
        except Exception:
            raise SogtError(f"cannot read depth image {path}") from None
        if raw.ndim != 2:
            raise SogtError(f"depth image {path} must have one channel")
        return raw.astype(dtype) * np.dtype(dtype).type(self._depth_scale[int(im_id)])


def _camera(entry, where: str) -> tuple[np.ndarray, float]:
    if object_problem(entry, ("cam_K",)):
        raise SogtError(f"{where}: the entry {object_problem(entry, ('cam_K',))}")
    values = entry["cam_K"]
    if not are_numbers(values, 9):
        raise SogtError(f"{where}: cam_K must be 9 finite numbers, not {values!r}"[:300])
    try:
        K = check_intrinsics(values)
    except SogtError as exc:
        raise SogtError(f"{where}: {exc}") from None
    scale = entry.get("depth_scale", 1.0)
    if not (is_number(scale) and scale > 0):
        raise SogtError(f"{where}: depth_scale must be a number > 0, not {scale!r}")
    return K, float(scale)


def _gt_row(entry, where: str) -> tuple[int, list, list]:
    if not isinstance(entry, dict):
        raise SogtError(f"{where}: each instance must be a JSON object, not {entry!r}"[:300])
    problem = object_problem(entry, ("cam_R_m2c", "cam_t_m2c", "obj_id"))
    if problem:
        raise SogtError(f"{where}: the instance {problem}")
    R, t, obj_id = entry["cam_R_m2c"], entry["cam_t_m2c"], entry["obj_id"]
    if not are_numbers(R, 9):
        raise SogtError(f"{where}: cam_R_m2c must be 9 finite numbers, not {R!r}"[:300])
    if not are_numbers(t, 3):
        raise SogtError(f"{where}: cam_t_m2c must be 3 finite numbers (mm), not {t!r}"[:300])
    if not is_count(obj_id):
        raise SogtError(f"{where}: obj_id must be a whole number >= 0, not {obj_id!r}")
    return obj_id, R, t


def _first_bad_pose(Rs: np.ndarray, ts: np.ndarray) -> int:
    for k in range(len(Rs)):
        try:
            check_poses(Rs[k:k + 1], ts[k:k + 1])
        except SogtError:
            return k
    return 0


def _gt_info_entry_problem(entry) -> str | None:
    problem = object_problem(entry, GT_INFO_KEYS)
    if problem:
        return problem
    for key in ("bbox_obj", "bbox_visib"):
        box = entry[key]
        if not (isinstance(box, list) and len(box) == 4 and all(type(x) is int for x in box)):
            return f"{key} must be 4 whole numbers [x, y, w, h], not {box!r}"
    for key in ("px_count_all", "px_count_valid", "px_count_visib"):
        if not is_count(entry[key]):
            return f"{key} must be a whole number >= 0, not {entry[key]!r}"
    fract = entry["visib_fract"]
    if not (is_number(fract) and 0.0 <= fract <= 1.0):
        return f"visib_fract must be a number from 0 to 1, not {fract!r}"
    return None


def read_mask(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) bool mask from a BOP mask PNG (any non-zero value is inside); with size =
    (width, height), a mask of another size raises SogtError."""
    try:
        # Pillow directly: imageio's plugin layer costs more than the decode of a mask.
        with Image.open(path) as im:
            image = np.asarray(im)
    except FileNotFoundError:
        raise SogtError(f"missing mask {path}") from None
    except Exception:
        raise SogtError(f"cannot read mask {path}") from None
    if image.ndim == 3:
        image = image[..., 0]
    if size is not None and image.shape != (size[1], size[0]):
        raise SogtError(f"mask {path} is {image.shape[1]}x{image.shape[0]}, the images are {size[0]}x{size[1]}")
    return image > 0


_PNG_HEAD = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"


def mask_size(path: Path) -> tuple[int, int]:
    """(width, height) of a mask image from its header alone; SogtError if unreadable.

    A PNG's size sits at a fixed place in its first 24 bytes: reading them is 4x faster than
    Pillow's open, which matters when a job checks a million masks before it starts.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except FileNotFoundError:
        raise SogtError(f"missing mask {path}") from None
    except OSError:
        raise SogtError(f"cannot read mask {path}") from None
    if len(head) == 24 and head[:16] == _PNG_HEAD:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    try:
        with Image.open(path) as im:
            return im.size
    except Exception:
        raise SogtError(f"cannot read mask {path}") from None
