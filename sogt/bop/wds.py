"""Webdataset shards of BOP scenes: `shard-%06d.tar`, one per scene folder, with members named
as in BOP-imagewise (KEY.rgb.jpg, KEY.depth.png, KEY.camera.json, KEY.gt.json,
KEY.gt_info.json, KEY.mask.json, KEY.mask_visib.json) and the targets as extra members
(KEY.target_GGGGGG.exr, or KEY.xyz_GGGGGG.pkl and KEY.q0_GGGGGG.pkl). KEY = SSSSSS_IIIIII."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

from ..fileio import atomic_path, read_json, write_json
from .rle import binary_mask_to_rle
from .scenewise import read_mask
from .sopose import q0_pkl_path, xyz_pkl_path
from .targets_exr import target_exr_path


def shard_name(index: int) -> str:
    return f"shard-{index:06d}.tar"


def image_key(scene_id: int, im_id: int) -> str:
    return f"{scene_id:06d}_{im_id:06d}"


def _json(obj) -> bytes:
    return json.dumps(obj, sort_keys=True).encode()


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    # Fixed metadata, so the same content always gives the same bytes.
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))


def write_scene_shard(split_path: Path, scene_dir: Path, shard_path: Path, layout: str) -> list[str]:
    """Write one scene folder as a shard, atomically; returns the keys it holds."""
    scene_id = int(scene_dir.name)
    gt, cam = read_json(scene_dir / "scene_gt.json"), read_json(scene_dir / "scene_camera.json")
    info = read_json(scene_dir / "scene_gt_info.json")
    keys = []
    with atomic_path(shard_path) as tmp:
        with tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tar:
            for im in sorted(gt, key=int):
                im_id = int(im)
                key = image_key(scene_id, im_id)
                keys.append(key)
                rgb = next(p for p in sorted((scene_dir / "rgb").glob(f"{im_id:06d}.*")))
                _add(tar, f"{key}.rgb{rgb.suffix}", rgb.read_bytes())
                _add(tar, f"{key}.depth.png", (scene_dir / "depth" / f"{im_id:06d}.png").read_bytes())
                _add(tar, f"{key}.camera.json", _json(cam[im]))
                _add(tar, f"{key}.gt.json", _json(gt[im]))
                _add(tar, f"{key}.gt_info.json", _json(info[im]))
                for kind in ("mask", "mask_visib"):
                    rles = {str(g): binary_mask_to_rle(read_mask(scene_dir / kind / f"{im_id:06d}_{g:06d}.png"))
                            for g in range(len(gt[im]))}
                    _add(tar, f"{key}.{kind}.json", _json(rles))
                for g in range(len(gt[im])):
                    extra = []
                    if layout in ("sogt", "both"):
                        extra.append((f"target_{g:06d}.exr", target_exr_path(scene_dir, im_id, g)))
                    if layout in ("sopose", "both"):
                        extra += [(f"xyz_{g:06d}.pkl", xyz_pkl_path(split_path, scene_id, im_id, g)),
                                  (f"q0_{g:06d}.pkl", q0_pkl_path(split_path, scene_id, im_id, g))]
                    for suffix, path in extra:
                        if path.exists():
                            _add(tar, f"{key}.{suffix}", path.read_bytes())
    return keys


def write_key_to_shard(path: Path, keys_per_shard: dict[int, list[str]]) -> None:
    """key_to_shard.json: {KEY: shard index}, the same whichever machine writes it."""
    write_json(path, {k: s for s, keys in sorted(keys_per_shard.items()) for k in keys})
