"""Reader for BOP scene-wise datasets (train, train_pbr, val, test splits).

Layout (see `paths`): DATASET/SPLIT/{scene:06d}/{scene_gt.json, scene_camera.json,
scene_gt_info.json, rgb/, depth/, mask/, mask_visib/}; depth_png × depth_scale = mm.

A scene's JSON files are checked whole when the scene is opened (the types and ranges that
`records` declares, one camera per image, rotations), so that a job refuses bad input before it
writes anything.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image

from ..camera import check_intrinsics, check_pose, check_poses
from ..errors import SogtError, SogtWarning
from ..fileio import MAX_IMAGE_BYTES, read_bytes, regular_file
from . import paths, records
from .records import GtInfo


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


def image_frame(scene_id: int, im_id: int, camera: records.SceneCamera, instances: list[records.GtInstance]) -> Frame:
    """One image's Frame from its decoded scene_camera entry and scene_gt instances, each
    checked (a shard's KEY.camera.json and KEY.gt.json; SceneReader checks whole scenes)."""
    K = check_intrinsics(camera.cam_K)
    return Frame(int(scene_id), int(im_id), K, float(camera.depth_scale),
                 [Instance(gt_id, gt.obj_id, *check_pose(gt.cam_R_m2c, gt.cam_t_m2c)) for gt_id, gt in enumerate(instances)])


def existing_dataset(path: str | Path) -> Path:
    """`path` if something is there (a dataset folder, or shards), else SogtError."""
    path = Path(path)
    if not path.exists():
        raise SogtError(f"dataset folder not found: {path}")
    return path


def split_dir(dataset_dir: str | Path, split: str) -> Path:
    """DATASET/SPLIT, or SogtError naming the splits that do exist."""
    dataset_dir = existing_dataset(dataset_dir)
    if not dataset_dir.is_dir():
        raise SogtError(f"{dataset_dir} is a file, not a dataset folder")
    if not paths.is_split_name(split):
        raise SogtError(f"--split '{split}' must be a plain folder name (train_pbr, test, ...), not a path")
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


def scene_dirs(split_path: str | Path, wanted: list[int] | None = None, option: str = "--scenes") -> list[Path]:
    """The scene folders a job reads: `list_scene_dirs`, only those whose ids are in `wanted`
    (None: all). SogtError, naming `option`, for a wanted scene the split lacks; a SogtWarning
    names the folders that look like scenes but are not read (a name of other than six digits,
    or no scene_gt.json), which a job would otherwise leave out without a word; when they are
    all there is, that is the SogtError."""
    split_path = Path(split_path)
    found = list_scene_dirs(split_path)
    read = set(found)
    skipped = sorted(p.name + (" (no scene_gt.json)" if paths.is_scene_name(p.name) else " (not six digits)")
                     for p in split_path.iterdir()
                     if p.is_dir() and p not in read and (p.name.isdigit() or (p / paths.SCENE_GT).exists()))
    if skipped:
        more = f" and {len(skipped) - 3} more" if len(skipped) > 3 else ""
        if not found:  # the one line of the error its callers raise says it all
            raise SogtError(f"split {split_path} holds no scene folders with {paths.SCENE_GT} "
                            f"(not read: {', '.join(skipped[:3])}{more})")
        warnings.warn(f"{split_path}: not read as scene folders: {', '.join(skipped[:3])}{more}", SogtWarning,
                      stacklevel=2)
    if wanted is None:
        return found
    ids = [int(p.name) for p in found]
    missing = sorted(set(wanted) - set(ids))
    if missing:
        shown = ", ".join(map(str, ids[:8])) + (", ..." if len(ids) > 8 else "")
        raise SogtError(f"{option} {missing[0]}: no scene {missing[0]:06d} in {split_path} (found: {shown or 'none'})")
    return [p for p, i in zip(found, ids) if i in set(wanted)]


def image_size(dataset_dir: str | Path, scene: "SceneReader | None" = None) -> tuple[int, int]:
    """(width, height) from DATASET/camera.json, else from the first image of `scene`."""
    cam = Path(dataset_dir) / paths.CAMERA
    if cam.exists():
        info = records.CAMERA.read(cam)
        if (info.width is None) != (info.height is None):
            raise SogtError(f"{cam}: gives one of width and height, not both")
        if info.width is not None:
            return info.width, info.height
    if scene is not None and scene.im_ids:
        # The first image's own files by their BOP names: a folder's first file may be a
        # stray one (.DS_Store, a macOS ._ copy, a note).
        im_id = scene.im_ids[0]
        files = [paths.find_rgb(scene.path, im_id), paths.depth_path(scene.path, im_id)] + [
            paths.mask_path(scene.path, im_id, ins.gt_id, kind)
            for kind in paths.MASK_KINDS for ins in scene.frame(im_id).instances]
        for path in (f for f in files if f is not None and f.is_file()):
            try:
                props = iio.improps(regular_file(path, "image", MAX_IMAGE_BYTES))
            except SogtError:
                raise
            except Exception:
                raise SogtError(f"cannot read image {path}") from None
            return tuple(records.IMAGE_SIZE.convert([int(props.shape[1]), int(props.shape[0])], str(path)))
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
        scene_gt = records.SCENE_GT.read(gt_path)
        cameras = records.SCENE_CAMERA.read(cam_path)
        self.im_ids = sorted(scene_gt)
        self._K, self._depth_scale = {}, {}
        for im_id in self.im_ids:
            if im_id not in cameras:
                raise SogtError(f"{cam_path} has no camera for image {im_id}")
            try:
                self._K[im_id] = check_intrinsics(cameras[im_id].cam_K)
            except SogtError as exc:
                raise SogtError(f"{cam_path} image {im_id}: {exc}") from None
            self._depth_scale[im_id] = cameras[im_id].depth_scale
        self._start, rows = {}, []
        for im_id in self.im_ids:
            self._start[im_id] = len(rows)
            rows += scene_gt[im_id]
        self._end = {im_id: self._start[im_id] + len(scene_gt[im_id]) for im_id in self.im_ids}
        self._obj_ids = [r.obj_id for r in rows]
        Rs = np.array([r.cam_R_m2c for r in rows], np.float64).reshape(-1, 3, 3)
        ts = np.array([r.cam_t_m2c for r in rows], np.float64).reshape(-1, 3)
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
            try:
                self.scene_gt_info = records.SCENE_GT_INFO.read(info_path)
            except SogtError as exc:
                self.scene_gt_info, self.gt_info_problem = {}, str(exc)
            else:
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
            if entries is None or len(entries) != self.n_instances(im_id):
                return f"{info_path} image {im_id}: does not list one entry per GT instance of scene_gt.json"
        return None

    def gt_info(self, im_id: int) -> list[GtInfo]:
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

    def mask_path(self, im_id: int, gt_id: int, kind: str = paths.MASK_VISIB) -> Path:
        return paths.mask_path(self.path, im_id, gt_id, kind)

    def has_masks(self, kind: str = paths.MASK_VISIB) -> bool:
        return (self.path / kind).is_dir()

    def mask(self, im_id: int, gt_id: int, kind: str = paths.MASK_VISIB, size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W) bool mask of one instance; SogtError if it is missing, unreadable or (with
        size = (width, height)) of another size."""
        return read_mask(self.mask_path(im_id, gt_id, kind), size)

    def depth(self, im_id: int, dtype=np.float64, size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W) depth in mm (0 where invalid), computed in `dtype` (bop_toolkit's scorer
        reads it as float32 times the float32 depth_scale); with size = (width, height), a
        depth image of another size raises SogtError."""
        path = paths.depth_path(self.path, im_id)
        data = read_bytes(path, "depth image", MAX_IMAGE_BYTES)
        try:
            raw = iio.imread(data)
        except Exception:
            raise SogtError(f"cannot read depth image {path}") from None
        if raw.ndim != 2:
            raise SogtError(f"depth image {path} must have one channel")
        if size is not None and raw.shape != (size[1], size[0]):
            raise SogtError(f"depth image {path} is {raw.shape[1]}x{raw.shape[0]}, the images are {size[0]}x{size[1]}")
        return raw.astype(dtype) * np.dtype(dtype).type(self._depth_scale[int(im_id)])


def _first_bad_pose(Rs: np.ndarray, ts: np.ndarray) -> int:
    for k in range(len(Rs)):
        try:
            check_poses(Rs[k:k + 1], ts[k:k + 1])
        except SogtError:
            return k
    return 0


def read_mask(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) bool mask from a BOP mask PNG (any non-zero value is inside); with size =
    (width, height), a mask of another size raises SogtError."""
    data = read_bytes(path, "mask", MAX_IMAGE_BYTES)
    try:
        # Pillow directly: imageio's plugin layer costs more than the decode of a mask.
        with Image.open(io.BytesIO(data)) as im:
            image = np.asarray(im)
    except Exception:
        raise SogtError(f"cannot read mask {path}") from None
    if size is not None and image.shape[:2] != (size[1], size[0]):
        raise SogtError(f"mask {path} is {image.shape[1]}x{image.shape[0]}, the images are {size[0]}x{size[1]}")
    if image.ndim == 3:  # colour: a pixel is inside when any colour channel is (alpha aside)
        return (image[..., :3 if image.shape[2] >= 3 else 1] > 0).any(axis=2)
    return image > 0


_PNG_HEAD = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"


def mask_size(path: Path) -> tuple[int, int]:
    """(width, height) of a mask image from its header alone; SogtError if unreadable.

    A PNG's size sits at a fixed place in its first 24 bytes: reading them is 4x faster than
    Pillow's open, which matters when a job checks a million masks before it starts.
    """
    head = read_bytes(path, "mask", MAX_IMAGE_BYTES, head=24)
    if len(head) == 24 and head[:16] == _PNG_HEAD:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    try:
        with Image.open(io.BytesIO(read_bytes(path, "mask", MAX_IMAGE_BYTES))) as im:
            return im.size
    except Exception:
        raise SogtError(f"cannot read mask {path}") from None


def rgb_file(scene_dir: str | Path, im_id: int) -> Path:
    """Image im_id's file in the scene's rgb/ or gray/ (jpg or png); SogtError if none."""
    path = paths.find_rgb(scene_dir, im_id)
    if path is None:
        raise SogtError(f"no RGB image for image {im_id} in {Path(scene_dir) / paths.RGB_DIRS[0]}")
    return path


def read_rgb(path_or_bytes: str | Path | bytes, name: str = "") -> np.ndarray:
    """(H, W, 3) uint8 RGB from a JPEG/PNG path or its bytes (named `name` in errors): grey
    images repeated, alpha dropped, 16-bit ones scaled to 8."""
    data = path_or_bytes if isinstance(path_or_bytes, bytes) else read_bytes(path_or_bytes, "image", MAX_IMAGE_BYTES)
    try:
        rgb = np.atleast_3d(iio.imread(data))[..., :3]
    except Exception:
        raise SogtError(f"cannot read image {name or path_or_bytes}") from None
    if rgb.dtype != np.uint8:
        rgb = (rgb.astype(np.float64) * (255.0 / np.iinfo(rgb.dtype).max)).astype(np.uint8)
    return np.repeat(rgb, 3, axis=2) if rgb.shape[2] == 1 else np.ascontiguousarray(rgb)
