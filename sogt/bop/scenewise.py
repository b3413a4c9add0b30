"""Reader for BOP scene-wise datasets (train, train_pbr, val, test splits).

Layout: DATASET/SPLIT/{scene:06d}/{scene_gt.json, scene_camera.json, scene_gt_info.json,
rgb/, depth/, mask/, mask_visib/}; masks are {im:06d}_{gt:06d}.png; depth_png × depth_scale = mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image

from ..camera import check_intrinsics, check_pose
from ..errors import SogtError
from ..fileio import read_json

SPLITS = ("train", "train_pbr", "val", "test")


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
        if p.is_dir() and p.name.isdigit() and (p / "scene_gt.json").exists()
    )


def image_size(dataset_dir: str | Path, scene: "SceneReader | None" = None) -> tuple[int, int]:
    """(width, height) from DATASET/camera.json, else from the first image of `scene`."""
    cam = Path(dataset_dir) / "camera.json"
    if cam.exists():
        info = read_json(cam)
        if "width" in info and "height" in info:
            return int(info["width"]), int(info["height"])
    if scene is not None:
        for sub in ("rgb", "gray", "depth", "mask_visib", "mask"):
            files = sorted((scene.path / sub).glob("*.*")) if (scene.path / sub).is_dir() else []
            if files:
                props = iio.improps(files[0])
                return int(props.shape[1]), int(props.shape[0])
    raise SogtError(f"cannot tell the image size: no {cam} with width/height and no images")


class SceneReader:
    """One scene folder: its GT, cameras, gt_info and per-image files."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.scene_id = int(self.path.name)
        self.scene_gt = read_json(self.path / "scene_gt.json")
        cam_path = self.path / "scene_camera.json"
        self.scene_camera = read_json(cam_path)
        info_path = self.path / "scene_gt_info.json"
        self.scene_gt_info = read_json(info_path) if info_path.exists() else None
        missing = sorted(set(self.scene_gt) - set(self.scene_camera), key=int)
        if missing:
            raise SogtError(f"{cam_path} has no camera for image {missing[0]}")

    @property
    def im_ids(self) -> list[int]:
        return sorted(int(k) for k in self.scene_gt)

    def frame(self, im_id: int) -> Frame:
        """The image's camera and instances; malformed entries raise SogtError."""
        key = str(im_id)
        cam = self.scene_camera[key]
        where = f"scene {self.scene_id} image {im_id}"
        try:
            K = check_intrinsics(cam["cam_K"])
        except KeyError:
            raise SogtError(f"{where}: scene_camera entry lacks cam_K") from None
        except SogtError as exc:
            raise SogtError(f"{where}: {exc}") from None
        instances = []
        for gt_id, gt in enumerate(self.scene_gt[key]):
            try:
                R, t = check_pose(gt["cam_R_m2c"], gt["cam_t_m2c"])
                obj_id = int(gt["obj_id"])
            except KeyError as exc:
                raise SogtError(f"{where}, gt {gt_id}: scene_gt entry lacks {exc}") from None
            except (ValueError, TypeError):
                raise SogtError(f"{where}, gt {gt_id}: malformed pose in scene_gt") from None
            except SogtError as exc:
                raise SogtError(f"{where}, gt {gt_id}: {exc}") from None
            instances.append(Instance(gt_id, obj_id, R, t))
        return Frame(self.scene_id, int(im_id), K, float(cam.get("depth_scale", 1.0)), instances)

    def mask_path(self, im_id: int, gt_id: int, kind: str = "mask_visib") -> Path:
        return self.path / kind / f"{im_id:06d}_{gt_id:06d}.png"

    def has_masks(self, kind: str = "mask_visib") -> bool:
        return (self.path / kind).is_dir()

    def mask(self, im_id: int, gt_id: int, kind: str = "mask_visib") -> np.ndarray:
        """(H, W) bool mask of one instance, or SogtError if missing or unreadable."""
        return read_mask(self.mask_path(im_id, gt_id, kind))

    def depth(self, im_id: int) -> np.ndarray:
        """(H, W) float64 depth in mm (0 where invalid)."""
        path = self.path / "depth" / f"{im_id:06d}.png"
        try:
            raw = iio.imread(path)
        except Exception:
            raise SogtError(f"cannot read depth image {path}") from None
        return raw.astype(np.float64) * float(self.scene_camera[str(im_id)].get("depth_scale", 1.0))


def read_mask(path: Path) -> np.ndarray:
    """(H, W) bool mask from a BOP mask PNG (any non-zero value is inside)."""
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
    return image > 0
